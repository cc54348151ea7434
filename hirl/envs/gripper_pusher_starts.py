"""The gripper-pusher's starts, as a mixin over its robosuite env: each start mode's set-up, the settled
starts a training env's start cache keeps, and the seeded snapshots that restore a reset exactly.

A reset runs robosuite's reset and then one of three: the start mode's set-up (:meth:`SettledStarts._set_up`:
``table``, a short random drift of the hand; ``in_hand``, the block put between the fingers and carried to a
random point over the table), a settled start from the start cache (:mod:`hirl.envs.start_cache`) with a fresh
goal, or a snapshot's settled start, goal and random stream. The host env
(:class:`hirl.envs.gripper_pusher.GripperPusher`) sets the attributes declared below in its constructor and
references (``block``, ``block_body_id``, ``grip_site_id``, ``finger_qpos_index``, ``goal_body_id``).
"""

from __future__ import annotations

from collections import OrderedDict
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np
import robosuite.utils.transform_utils as T

from hirl.envs.gripper_pusher_spec import START_MODES
from hirl.envs.start_cache import StartCache

_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
"""What a settled start keeps of MuJoCo's state (``mj_getState``)."""

if TYPE_CHECKING:  # a mixin: type-checked as the robosuite env it extends, an object at run time
    from robosuite.environments.manipulation.manipulation_env import ManipulationEnv as _Base
else:
    _Base = object


class SettledStarts(_Base):
    """``reset`` with the start modes' set-ups, the start cache and seeded snapshots (module docstring)."""

    start: str
    current_start: str
    next_start: str | None
    start_cache: StartCache | None
    goal_pos: np.ndarray
    table_offset: np.ndarray
    block_half: float
    block_range: float
    goal_range: tuple[float, float]
    goal_min_distance: float
    drift_steps: int
    carry_steps: int
    carry_height: tuple[float, float]
    grasp_count: int
    block: Any
    block_body_id: int
    goal_body_id: int
    grip_site_id: int
    finger_qpos_index: np.ndarray
    _placement_xy: np.ndarray
    _grasping: bool | None
    _held: Any
    _in_reset: bool

    if TYPE_CHECKING:  # the host env's ground truth (hirl.envs.gripper_pusher.GripperPusher)
        @property
        def block_position(self) -> np.ndarray: ...

        @property
        def table_height(self) -> float: ...

    def _draw_goal(self, block_xy: np.ndarray) -> np.ndarray:
        """A goal in the goal region at least ``goal_min_distance`` from where the block was placed."""
        for _ in range(1000):
            g = self.table_offset[:2] + self.rng.uniform(-1, 1, 2) * np.array(self.goal_range)
            if np.linalg.norm(g - block_xy) >= self.goal_min_distance:
                break
        return np.array([g[0], g[1], self.table_offset[2] + 0.001])

    def _set_goal(self, goal: np.ndarray) -> None:
        self.goal_pos = goal
        self.sim.model.body_pos[self.goal_body_id] = goal

    def reset(self, snapshot: dict[str, Any] | None = None) -> OrderedDict:
        """robosuite's reset, then the start mode's set-up (:meth:`_set_up`), or with a start cache
        (:meth:`use_start_cache`) a settled start from the cache and a fresh goal, or with ``snapshot`` (a
        :meth:`seeded_snapshot`) its settled start, goal and random stream instead of the set-up and the draws
        that made them: the state a fresh reset with the snapshot's seed leaves."""
        super().reset()
        self._in_reset = True
        try:
            if snapshot is not None:
                self._restore_start(snapshot["start"])
                self._set_goal(np.array(snapshot["goal"]))
                self.rng.bit_generator.state = snapshot["rng"]
            elif self.start_cache is None:
                self._set_up()
            else:
                self._cached_start(self.start_cache)
        finally:
            self._in_reset = False
        self.timestep = 0
        self.done = False
        self.grasp_count = 0
        self._grasping = None
        return self._get_observations(force_update=True)

    def _set_up(self) -> None:
        """The start mode's set-up: ``table``, a short random drift of the hand; ``in_hand``, the block put
        between the fingers, the gripper closed on it and the hand carried (in ``carry_steps`` control steps)
        to a random point ``carry_height`` (default 5-11 cm) over the block's table region (where a grasp
        ends); then 3 steps to come to rest."""
        robot = self.robots[0]
        if self.current_start == "in_hand":
            self.sim.forward()
            grip = np.array(self.sim.data.site_xpos[self.grip_site_id])
            yaw = T.mat2euler(self.sim.data.site_xmat[self.grip_site_id].reshape(3, 3))[2]
            quat = T.convert_quat(T.axisangle2quat(np.array([0, 0, yaw + np.pi / 2])), to="wxyz")
            self.sim.data.set_joint_qpos(self.block.joints[0], np.concatenate([grip, quat]))
            self.sim.data.qpos[self.finger_qpos_index] = [self.block_half - 0.0005, -self.block_half + 0.0005]
            robot.gripper["right"].current_action = np.array([-1.0, 1.0])
            self.sim.forward()
        grip_action = 1.0 if self.current_start == "in_hand" else -1.0
        if self.current_start == "in_hand":
            # carry the held block to where a grasp leaves it: over the table's block region, lifted by
            # carry_height -- the push skill then starts from the states the grasp skill ends in
            xy = self.table_offset[:2] + self.rng.uniform(-1, 1, 2) * self.block_range
            z = self.table_height + self.block_half + self.rng.uniform(*self.carry_height)
            target = np.array([xy[0], xy[1], z])
            for _ in range(self.carry_steps):
                delta = (target - self.block_position) / 0.05
                n = float(np.linalg.norm(delta))
                self.step(np.concatenate([delta / max(1.0, n), [grip_action]]))
        else:
            drift = self.rng.uniform(-1, 1, 3) * np.array([0.5, 0.5, 0.3])
            for _ in range(self.drift_steps):
                self.step(np.concatenate([drift, [grip_action]]))
        for _ in range(3):  # come to rest
            self.step(np.array([0.0, 0.0, 0.0, grip_action]))

    # -- the start cache (training envs only, see hirl.envs.start_cache) -----------------------------------
    def use_start_cache(self, cache: StartCache | None) -> None:
        """Reset from ``cache``'s settled starts from now on (None: every reset runs its set-up)."""
        self.start_cache = cache

    def _cached_start(self, cache: StartCache) -> None:
        """The settled start of a slot drawn from this env's stream (filled from the slot's own stream when
        empty), then a goal drawn from this env's stream against the start's block placement: the goal is
        the one part of a start no set-up step touches, so it stays a fresh draw at every reset."""
        mode = self.current_start
        slot = cache.draw(self.rng)
        state = cache.get(mode, slot)
        if state is None:
            outer = self.rng
            self._use_rng(cache.slot_rng(START_MODES.index(mode), slot))
            try:
                self.next_start = mode
                super().reset()
                self._set_up()
                state = self._start_state()
            finally:
                self._use_rng(outer)
            cache.put(mode, slot, state)
        self._restore_start(state)
        self._set_goal(self._draw_goal(state["placement_xy"]))

    def seeded_snapshot(self) -> dict[str, Any]:
        """The settled start just reset, its goal and the random stream's state after the reset: what a later
        ``reset(snapshot=...)`` with the same seed restores (hirl.envs.start_cache.SeededStarts)."""
        return {"start": self._start_state(), "goal": np.array(self.goal_pos),
                "rng": self.rng.bit_generator.state}

    def _use_rng(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.placement_initializer.rng = rng

    def _start_state(self) -> dict[str, Any]:
        """Everything a settled start is: MuJoCo's integration state (positions, velocities, actuation, the
        solver's warm start, time), the gripper's command, the controllers' initial joints (the nullspace
        target, set from the episode's noisy initial pose), the start mode and where the block was placed."""
        m, d = self.sim.model._model, self.sim.data._data
        state = np.empty(mujoco.mj_stateSize(m, _STATE))
        mujoco.mj_getState(m, d, state, _STATE)
        parts = self.robots[0].composite_controller.part_controllers
        return {"state": state, "grip": np.array(self.robots[0].gripper["right"].current_action),
                "initial_joint": {k: np.array(c.initial_joint) for k, c in parts.items()},
                "start": self.current_start, "placement_xy": self._placement_xy.copy(),
                "cur_time": self.cur_time}

    def _restore_start(self, s: dict[str, Any]) -> None:
        m, d = self.sim.model._model, self.sim.data._data
        mujoco.mj_setState(m, d, s["state"], _STATE)
        self.robots[0].gripper["right"].current_action = np.array(s["grip"])
        for k, c in self.robots[0].composite_controller.part_controllers.items():
            c.initial_joint = np.array(s["initial_joint"][k])
        self.current_start = s["start"]
        self._placement_xy = np.array(s["placement_xy"])
        self.cur_time = s["cur_time"]
        self._held = None
        mujoco.mj_forward(m, d)
