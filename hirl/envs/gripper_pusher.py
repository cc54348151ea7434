"""The gripper-pusher: a robosuite manipulation env (block, goal region; grasp, then push).

:class:`GripperPusher` is an ordinary robosuite env written on ``ManipulationEnv``'s template hooks
(``_load_model``, ``_setup_references``, ``_setup_observables``, ``_reset_internal``, ``reward``,
``_check_success``). Importing this module registers it with robosuite, so ``robosuite.make("GripperPusher",
robots="Panda", ...)`` and robosuite's own tools (teleoperation, demo collection) work on it.

Scene: a table, a 4 cm block that slides on it, a flat visual goal disc; a Panda arm with its
parallel gripper under robosuite's ``OSC_POSITION`` controller (4-D action: end-effector xyz delta,
gripper), close to the paper's 4-DoF arm. Each reset samples the block, the goal and the arm's start
pose (joint noise plus a short random drift of the hand; in hand: a random point over the table where a
grasp would have lifted the block).

Start modes (``start``): ``"table"`` (block on the table; the grasping start and the full task),
``"in_hand"`` (block already held: the pushing start, "starting from the object already being
inside the hand"), ``"mixed"`` (either, 50/50, per reset).

Ground truth (scoring): *grasped* -- both finger pads touch the block, the block is off the table, for
``grasp_hold`` consecutive steps; *in goal* -- the block's centre is within ``goal_radius`` of the goal's
centre (xy) and the block is on or just above the table. The full task's success is *in goal*.

Fast control (``fast_control``, ``direct_obs``): :mod:`hirl.envs.fast_control`. Resets (the start modes'
set-ups, the start cache, seeded snapshots): :mod:`hirl.envs.gripper_pusher_starts`.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from typing import Any, NamedTuple

import mujoco
import numpy as np
import robosuite.utils.transform_utils as T
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import BoxObject, CylinderObject
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.log_utils import ROBOSUITE_DEFAULT_LOGGER
from robosuite.utils.mjcf_utils import CustomMaterial
from robosuite.utils.observables import Observable, sensor
from robosuite.utils.placement_samplers import UniformRandomSampler

from hirl.envs.fast_control import FastControl
from hirl.envs.gripper_pusher_spec import OBS_KEYS, START_MODES
from hirl.envs.gripper_pusher_starts import SettledStarts
from hirl.envs.held_osc import osc_position_config
from hirl.envs.start_cache import StartCache

# robosuite logs an INFO line for every env it builds ("Loading controller configuration ..."); scoring and
# composition build many, and those lines bury the progress bars. Warnings and errors still show.
ROBOSUITE_DEFAULT_LOGGER.setLevel(max(ROBOSUITE_DEFAULT_LOGGER.level, logging.WARNING))


class TaskTerms(NamedTuple):
    """The ground truth's terms at one state (:meth:`GripperPusher.task_terms`)."""

    block: np.ndarray
    """The block's centre (a copy)."""
    eef: np.ndarray
    """The end effector's position (a copy)."""
    goal_distance: float
    """The block's distance to the goal's centre in the table's plane."""
    in_goal: bool
    reach: float
    """1 - tanh(10 |eef - block|): 1 with the hand at the block."""
    height: float
    """The block's height over its resting height on the table."""


class GripperPusher(SettledStarts, FastControl, ManipulationEnv):
    """Block, goal region, Panda with OSC_POSITION; grasp then push (see the module docstring).

    Args beyond robosuite's usual ones:
        start: ``"table"``, ``"in_hand"`` or ``"mixed"`` (see the module docstring).
        fast_control: held-matrix OSC at the physics substeps (faithful to ~mm, ~5x fewer controller calls).
        direct_obs: skip robosuite's observable machinery (``step`` and ``reset`` then return an empty
            dict; read :meth:`flat_observation`). For the gymnasium wrapper; off for robosuite users.
        block_range: half-width (m) of the square, centred on the table, where the block is placed.
        goal_range: half-widths (x, y) of the goal's region; goal_min_distance: from the block (xy).
        goal_radius: radius of the goal region. grasp_hold: steps a grasp must hold to count.
        drift_steps: control steps of random hand drift at a table reset (the random start pose).
        carry_steps: control steps that carry the held block to its random start at an in-hand reset.
        carry_height: range (m) of the held block's height over its resting height at an in-hand start
        (low heights need more carry_steps: 12 steps end 5 cm or more above the table).
    """

    def __init__(
        self,
        robots: Any = "Panda",
        env_configuration: str = "default",
        controller_configs: Any = None,
        gripper_types: Any = "default",
        initialization_noise: Any = "default",
        table_full_size: tuple[float, float, float] = (0.8, 0.8, 0.05),
        table_friction: tuple[float, float, float] = (1.0, 5e-3, 1e-4),
        use_camera_obs: bool = False,
        use_object_obs: bool = True,
        reward_scale: float | None = 1.0,
        reward_shaping: bool = False,
        has_renderer: bool = False,
        has_offscreen_renderer: bool = False,
        render_camera: str = "frontview",
        render_collision_mesh: bool = False,
        render_visual_mesh: bool = True,
        render_gpu_device_id: int = -1,
        control_freq: int = 20,
        lite_physics: bool = True,
        horizon: int = 200,
        ignore_done: bool = False,
        hard_reset: bool = True,
        camera_names: Any = "agentview",
        camera_heights: int = 256,
        camera_widths: int = 256,
        camera_depths: bool = False,
        camera_segmentations: Any = None,
        renderer: str = "mjviewer",
        renderer_config: Any = None,
        seed: int | None = None,
        *,
        start: str = "table",
        fast_control: bool = False,
        direct_obs: bool = False,
        block_range: float = 0.08,
        goal_range: tuple[float, float] = (0.12, 0.18),
        goal_min_distance: float = 0.12,
        goal_radius: float = 0.05,
        grasp_hold: int = 5,
        drift_steps: int = 6,
        carry_steps: int = 12,
        carry_height: tuple[float, float] = (0.05, 0.11),
    ):
        if start not in START_MODES:
            raise ValueError(f"start must be one of {START_MODES}, got {start!r}")
        self.table_full_size = table_full_size
        self.table_friction = table_friction
        self.table_offset = np.array((0.0, 0.0, 0.8))
        self.reward_scale = reward_scale
        self.reward_shaping = reward_shaping
        self.use_object_obs = use_object_obs
        self.start = start
        self.fast_control = bool(fast_control)
        self.direct_obs = bool(direct_obs)
        self.block_range = float(block_range)
        self.goal_range = (float(goal_range[0]), float(goal_range[1]))
        self.goal_min_distance = float(goal_min_distance)
        self.goal_radius = float(goal_radius)
        self.grasp_hold = int(grasp_hold)
        self.drift_steps = int(drift_steps)
        self.carry_steps = int(carry_steps)
        self.carry_height = (float(carry_height[0]), float(carry_height[1]))
        if not 0.0 <= self.carry_height[0] <= self.carry_height[1]:
            raise ValueError(f"carry_height must be (low, high) with 0 <= low <= high, got {carry_height}")
        self.block_half = 0.02
        self.goal_pos = np.zeros(3)
        self.current_start = "table" if start == "mixed" else start
        self.next_start: str | None = None
        self.grasp_count = 0
        self._held = None
        self._in_reset = False
        self._vel6 = np.zeros(6)
        self._grasping: bool | None = None
        self._placement_xy = np.zeros(2)
        self.start_cache: StartCache | None = None
        if controller_configs is None:
            controller_configs = osc_position_config(robots if isinstance(robots, str) else "Panda")
        super().__init__(
            robots=robots, env_configuration=env_configuration, controller_configs=controller_configs,
            base_types="default", gripper_types=gripper_types, initialization_noise=initialization_noise,
            use_camera_obs=use_camera_obs, has_renderer=has_renderer,
            has_offscreen_renderer=has_offscreen_renderer, render_camera=render_camera,
            render_collision_mesh=render_collision_mesh, render_visual_mesh=render_visual_mesh,
            render_gpu_device_id=render_gpu_device_id, control_freq=control_freq, lite_physics=lite_physics,
            horizon=horizon, ignore_done=ignore_done, hard_reset=hard_reset, camera_names=camera_names,
            camera_heights=camera_heights, camera_widths=camera_widths, camera_depths=camera_depths,
            camera_segmentations=camera_segmentations, renderer=renderer, renderer_config=renderer_config,
            seed=seed)

    # -- seeding (robosuite draws placement and arm noise from self.rng, fixed at make(seed=...)) ----------
    def reseed(self, seed: int | None) -> None:
        """New random stream for placement, goal, arm noise and drift (robosuite's own reset does not)."""
        self.rng = np.random.default_rng(seed)
        self.placement_initializer.rng = self.rng

    # -- template hooks -------------------------------------------------------------------------------------
    def _load_model(self) -> None:
        super()._load_model()
        xpos = self.robots[0].robot_model.base_xpos_offset["table"](self.table_full_size[0])
        self.robots[0].robot_model.set_base_xpos(xpos)
        arena = TableArena(table_full_size=self.table_full_size, table_friction=self.table_friction,
                           table_offset=self.table_offset)
        arena.set_origin([0, 0, 0])
        wood = CustomMaterial(texture="WoodBlue", tex_name="bluewood", mat_name="bluewood_mat",
                              tex_attrib={"type": "cube"},
                              mat_attrib={"texrepeat": "1 1", "specular": "0.4", "shininess": "0.1"})
        h = self.block_half
        self.block = BoxObject(name="block", size=[h, h, h], rgba=[0.2, 0.3, 0.9, 1], material=wood,
                               friction=[1.0, 5e-3, 1e-4], density=500, rng=self.rng)
        self.goal = CylinderObject(name="goal", size=[self.goal_radius, 0.001], rgba=[0.1, 0.8, 0.2, 0.6],
                                   obj_type="visual", joints=None)
        self.placement_initializer = UniformRandomSampler(
            name="BlockSampler", mujoco_objects=self.block, x_range=[-self.block_range, self.block_range],
            y_range=[-self.block_range, self.block_range], rotation=(-0.15, 0.15), rotation_axis="z",
            ensure_object_boundary_in_range=False, ensure_valid_placement=True,
            reference_pos=self.table_offset, z_offset=0.001, rng=self.rng)
        self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[r.robot_model for r in self.robots],
                                      mujoco_objects=[self.block, self.goal])

    def _setup_references(self) -> None:
        super()._setup_references()
        self.block_body_id = self.sim.model.body_name2id(self.block.root_body)
        self.goal_body_id = self.sim.model.body_name2id(self.goal.root_body)
        robot = self.robots[0]
        self.grip_site_id = self.sim.model.site_name2id(robot.gripper["right"].important_sites["grip_site"])
        self.finger_qpos_index = np.asarray(robot._ref_gripper_joint_pos_indexes["right"])
        gripper, ids = robot.gripper["right"], self.sim.model.geom_name2id
        pads = ("left_fingerpad", "right_fingerpad")
        self._pad_geoms = tuple({ids(g) for g in gripper.important_geoms[k]} for k in pads)
        self._block_geoms = {ids(g) for g in self.block.contact_geoms}
        self._held = None

    def _setup_observables(self) -> OrderedDict:
        observables = super()._setup_observables()
        if self.use_object_obs:
            modality = "object"

            @sensor(modality=modality)
            def block_quat(obs_cache: dict) -> np.ndarray:
                return T.convert_quat(np.array(self.sim.data.body_xquat[self.block_body_id]), to="xyzw")

            @sensor(modality=modality)
            def goal_pos(obs_cache: dict) -> np.ndarray:
                return self.goal_pos.copy()

            sensors = [block_quat, goal_pos, *self._flat_sensors(modality)]
            for s in sensors:
                observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables

    def _flat_sensors(self, modality: str) -> list[Any]:
        """One robosuite sensor per part of :meth:`flat_observation` (names ``OBS_NAMES``)."""
        bounds = np.cumsum([0, 3, 3, 2, 3, 3, 2, 2])
        out = []
        for i, name in enumerate(self.OBS_NAMES):
            lo, hi = int(bounds[i]), int(bounds[i + 1])

            def part(obs_cache: dict, lo: int = lo, hi: int = hi) -> np.ndarray:
                return self.flat_observation()[lo:hi]

            part.__name__ = name
            out.append(sensor(modality=modality)(part))
        return out

    def _reset_internal(self) -> None:
        super()._reset_internal()
        start = self.next_start or self.start
        self.next_start = None
        if start == "mixed":
            start = "table" if self.rng.random() < 0.5 else "in_hand"
        self.current_start = start
        self.grasp_count = 0
        self._grasping = None
        self._held = None
        placement = self.placement_initializer.sample()
        for pos, quat, obj in placement.values():
            self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([np.array(pos), np.array(quat)]))
        self._placement_xy = np.array(placement[self.block.name][0][:2])
        self._set_goal(self._draw_goal(self._placement_xy))

    def _post_action(self, action: np.ndarray) -> tuple[float, bool, dict]:
        self._grasping = None  # the contacts changed: reward() and the grasp test see this step's
        reward, done, info = super()._post_action(action)
        self.grasp_count = self.grasp_count + 1 if self.lifted_grasp() else 0
        return reward, done, info

    OBS_NAMES = OBS_KEYS
    OBS_DIM = 18

    def flat_observation(self) -> np.ndarray:
        """The low-dimensional observation (18 floats; names in ``OBS_NAMES``), read straight from the sim."""
        d = self.sim.data
        eef = d.site_xpos[self.grip_site_id]
        mujoco.mj_objectVelocity(self.sim.model._model, d._data, mujoco.mjtObj.mjOBJ_SITE, self.grip_site_id,
                                 self._vel6, 0)
        vel = self._vel6[3:]
        block = d.body_xpos[self.block_body_id]
        fingers = d.qpos[self.finger_qpos_index]
        goal = self.goal_pos[:2]
        return np.concatenate([eef, vel, fingers, block, block - eef, goal, goal - block[:2]]).astype(np.float32)

    # -- ground truth -----------------------------------------------------------------------------------
    @property
    def block_position(self) -> np.ndarray:
        return np.array(self.sim.data.body_xpos[self.block_body_id])

    @property
    def eef_position(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.grip_site_id])

    @property
    def table_height(self) -> float:
        return float(self.table_offset[2])

    def grasping(self) -> bool:
        """Both finger pads touch the block (robosuite's ``_check_grasp`` test, read from MuJoCo's contact
        list by geom id; cached until the next step)."""
        if self._grasping is None:
            con = self.sim.data._data.contact
            g1, g2 = con.geom1, con.geom2  # the active contacts (ncon of them)
            block, touched = self._block_geoms, set()
            for a, b in zip(g1.tolist(), g2.tolist(), strict=True):
                if a in block:
                    touched.add(b)
                elif b in block:
                    touched.add(a)
            self._grasping = bool(touched & self._pad_geoms[0]) and bool(touched & self._pad_geoms[1])
        return self._grasping

    def lifted_grasp(self) -> bool:
        """Both finger pads on the block and the block at least 1 cm off the table."""
        return self.block_position[2] > self.table_height + self.block_half + 0.01 and self.grasping()

    def grasped(self) -> bool:
        """The grasp test: a lifted grasp held for ``grasp_hold`` consecutive control steps."""
        return self.grasp_count >= self.grasp_hold

    def goal_distance(self) -> float:
        return self._goal_distance(self.block_position)

    def _goal_distance(self, block: np.ndarray) -> float:
        return float(np.linalg.norm(block[:2] - self.goal_pos[:2]))

    def in_goal(self) -> bool:
        """The block's centre within ``goal_radius`` of the goal (xy), the block at most 3 cm above rest."""
        block = self.block_position
        return self._in_goal(block, self._goal_distance(block))

    def _in_goal(self, block: np.ndarray, distance: float) -> bool:
        z = block[2] - (self.table_height + self.block_half)
        return distance < self.goal_radius and z < 0.03

    def _check_success(self) -> bool:
        return self.in_goal()

    def task_terms(self) -> TaskTerms:
        """The ground truth at the current state, each term computed once (what ``info`` reports)."""
        block, eef = self.block_position, self.eef_position
        distance = self._goal_distance(block)
        reach = 1.0 - np.tanh(10.0 * np.linalg.norm(eef - block))
        return TaskTerms(block, eef, distance, self._in_goal(block, distance), reach,
                         block[2] - self.table_height - self.block_half)

    def shaped_task_reward(self, terms: TaskTerms | None = None) -> float:
        """A dense reward of the full task in [0, 1] (for composition with ``reward="shaped"`` and flat RL):
        a quarter for the hand at the block, a quarter for holding it lifted, half for the block's closeness
        to the goal; 1 with the block in the goal. ``terms``: :meth:`task_terms` at this state."""
        t = terms or self.task_terms()
        if t.in_goal:
            return 1.0
        lift = float(np.clip(t.height / 0.02, 0.0, 1.0))
        hold = lift * float(self.grasping())
        return float(0.25 * t.reach + 0.25 * hold + 0.5 * (1.0 - np.tanh(5.0 * t.goal_distance)))

    def reward(self, action: Any = None) -> float:
        """Sparse: 1 when the block is in the goal. Shaped (``reward_shaping``): reach + grasp + carry."""
        if not self.reward_shaping:
            r = 1.0 if self.in_goal() else 0.0
        elif (t := self.task_terms()).in_goal:
            r = 1.0
        else:
            carry = 1.0 - np.tanh(5.0 * t.goal_distance)
            r = 0.25 * t.reach + 0.25 * float(self.grasping()) + 0.5 * carry
        return r * (self.reward_scale if self.reward_scale is not None else 1.0)

    def skill_rewards(self, terms: TaskTerms | None = None) -> np.ndarray:
        """Per-skill dense rewards for scoring: grasp (reach, close on, lift), push (block towards goal).
        ``terms``: :meth:`task_terms` at this state."""
        t = terms or self.task_terms()
        lift = float(np.clip(t.height / 0.05, 0.0, 1.0))
        grasp = t.reach + 0.5 * float(self.grasping()) + lift
        push = 1.0 - np.tanh(5.0 * t.goal_distance)
        return np.array([grasp, push])
