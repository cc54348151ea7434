"""The gripper-pusher as a gymnasium env (``hirl/GripperPusher-v0``), with its scripted experts.

Wraps :class:`hirl.envs.gripper_pusher.GripperPusher` and fixes robosuite 1.5's ``GymWrapper`` traps:
the horizon is a *truncation* (``truncated=True``, never ``terminated``), and ``reset(seed=...)`` reseeds
the block and goal placement, the arm's joint noise and its start drift.

Skills (ground truth in ``info``, for scoring only): ``grasp`` (from the table start: grasp the block and
hold it lifted) and ``push`` (from the in-hand start: bring the held block into the goal region).
``reset(options={"start": "table" | "in_hand"})`` picks a start for one episode; the env's ``start``
kwarg sets the default (``"mixed"``: either, 50/50). The full task is ``start="table"`` with success
*block in goal* (``info["is_success"]``, reward 1 per step in the goal; ``info["shaped_reward"]`` is a dense
version); ``terminate_on_success`` ends such episodes early.

Observation (18 floats): end-effector position and velocity, finger joint positions, block position,
block minus end effector, goal xy, goal minus block xy. Action: ``[dx, dy, dz, gripper]`` in ``[-1, 1]``
(OSC_POSITION deltas of up to 5 cm per step; gripper > 0 closes).
"""

from __future__ import annotations

import copy
import json
import os
from typing import Any

import gymnasium as gym
import numpy as np

from hirl.envs.base import Expert, check_skill
from hirl.envs.gripper_pusher_spec import START_MODES, TASK_KWARGS
from hirl.envs.start_cache import SEEDED_STARTS, shared_start_cache

SKILLS = ("grasp", "push")
SKILL_START = {0: "table", 1: "in_hand"}
def from_robosuite_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    """The gym env kwargs for a robosuite ``env_kwargs`` dict (as robomimic stores it), or ``ValueError``
    saying which setting this env cannot reproduce."""
    robots = kwargs.get("robots", "Panda")
    robots = [robots] if isinstance(robots, str) else list(robots)
    if robots != ["Panda"]:
        raise ValueError(f"robots={robots}: hirl's gripper-pusher is built for one Panda")
    ctrl = kwargs.get("controller_configs")
    if ctrl is not None:
        parts = ctrl.get("body_parts", {}) if isinstance(ctrl, dict) else {}
        arm = parts.get("right", parts.get("arms", {}).get("right", ctrl)) if isinstance(ctrl, dict) else {}
        if arm.get("type") != "OSC_POSITION":
            raise ValueError(f"arm controller {arm.get('type')!r}: the demos' 4-D actions need OSC_POSITION")
    if kwargs.get("control_freq", 20) != 20:
        raise ValueError(f"control_freq={kwargs['control_freq']}: hirl's gripper-pusher runs at 20 Hz")
    return {k: kwargs[k] for k in TASK_KWARGS if k in kwargs}


class GripperPusherEnv(gym.Env):
    """Gymnasium face of the robosuite gripper-pusher (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}  # noqa: RUF012
    skill_names = SKILLS
    FULL_TASK = {"start": "table", "horizon": 160}  # noqa: RUF012
    """The chained task (grasp, then push, from the table), for the manual switch and composition."""

    def __init__(self, *, start: str = "mixed", horizon: int = 80, fast_control: bool = True,
                 terminate_on_success: bool = False, render_mode: str | None = None,
                 render_size: tuple[int, int] = (256, 256), camera: str = "agentview", **robosuite_kwargs: Any):
        from hirl.envs.gripper_pusher import GripperPusher

        if start not in START_MODES:
            raise ValueError(f"start must be one of {START_MODES}, got {start!r}")
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.start, self.horizon = start, int(horizon)
        self.terminate_on_success = bool(terminate_on_success)
        self.render_mode, self.render_size, self.camera = render_mode, tuple(render_size), camera
        if render_mode is not None:
            os.environ.setdefault("MUJOCO_GL", "egl")
        self.sim_env = GripperPusher(
            robots="Panda", start=start, fast_control=fast_control, direct_obs=True, use_camera_obs=False,
            has_renderer=False, has_offscreen_renderer=render_mode is not None, hard_reset=False,
            ignore_done=True, horizon=10**9, **robosuite_kwargs)
        n = self.sim_env.OBS_DIM
        self.observation_space = gym.spaces.Box(-10.0, 10.0, shape=(n,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._t = 0
        self._seeded = False
        self._start_key = json.dumps({"fast_control": fast_control, **robosuite_kwargs}, sort_keys=True, default=str)
        """The settings that shape a settled start (what a start cache is shared over)."""

    # -- gymnasium API --------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None or not self._seeded:
            # robosuite draws from its own rng: reseed it from gymnasium's so reset(seed) fixes everything
            self.sim_env.reseed(int(self.np_random.integers(2**63 - 1)))
            self._seeded = True
        start = (options or {}).get("start")
        if start is not None:
            if start not in ("table", "in_hand", "mixed"):
                raise ValueError(f"options['start'] must be 'table', 'in_hand' or 'mixed', got {start!r}")
            self.sim_env.next_start = start
        # a seeded reset this process has set up before restores that settled start (hirl.envs.start_cache)
        key = None if seed is None or self.sim_env.start_cache is not None else (
            self._start_key, self.start, start, int(seed))
        snap = SEEDED_STARTS.get(key) if key is not None else None
        self._t = 0
        if snap is not None:
            # the observation and info are the set-up's own: read after its last step, before MuJoCo's next
            # forward pass, they differ from a fresh forward pass over the restored state by up to ~0.4 mm
            self.sim_env.reset(snapshot=snap["sim"])
            return snap["obs"].copy(), copy.deepcopy(snap["info"])
        self.sim_env.reset()
        obs, info = self.sim_env.flat_observation(), self._info()
        if key is not None:
            SEEDED_STARTS.put(key, {"sim": self.sim_env.seeded_snapshot(), "obs": obs.copy(),
                                    "info": copy.deepcopy(info)})
        return obs, info

    def step(self, action: np.ndarray):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(4), -1.0, 1.0)
        self.sim_env.step(a)
        self._t += 1
        obs = self.sim_env.flat_observation()
        info = self._info()
        success = bool(info["is_success"])
        terminated = self.terminate_on_success and success
        truncated = self._t >= self.horizon and not terminated
        return obs, float(success), terminated, truncated, info

    def _info(self) -> dict[str, Any]:
        e = self.sim_env
        t = e.task_terms()
        return {
            "skill_rewards": e.skill_rewards(t),
            "skill_success": np.array([e.grasped(), t.in_goal]),
            "effector": t.eef[:2],
            "is_success": t.in_goal,
            "shaped_reward": e.shaped_task_reward(t),
            "start": e.current_start,
            "block": t.block,
        }

    def get_rng_state(self) -> dict[str, Any]:
        """The random state a reset draws from (gymnasium's stream, robosuite's, and whether robosuite's was
        seeded from gymnasium's yet): what rebuilds an episode (hirl.envs.episode_record)."""
        e = self.sim_env
        return {"np_random": self.np_random.bit_generator.state, "sim": e.rng.bit_generator.state,
                "seeded": self._seeded, "next_start": e.next_start}

    def set_rng_state(self, state: dict[str, Any]) -> None:
        e = self.sim_env
        self.np_random.bit_generator.state = state["np_random"]
        e.rng.bit_generator.state = state["sim"]
        self._seeded, e.next_start = bool(state["seeded"]), state["next_start"]

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        w, h = self.render_size
        frame = self.sim_env.sim.render(camera_name=self.camera, width=w, height=h)
        return np.ascontiguousarray(frame[::-1])

    def close(self) -> None:
        self.sim_env.close()

    # -- hirl multi-skill protocol ----------------------------------------------------------------------
    def skill_reset_options(self, skill: int) -> dict[str, Any]:
        """Each skill's start: grasp from the table, push from the block in hand."""
        return {"start": SKILL_START[check_skill(skill, SKILLS)]}

    def use_start_cache(self, slots: int, seed: int) -> None:
        """Training envs: reset from ``slots`` settled starts per start mode (:mod:`hirl.envs.start_cache`),
        shared with this process's other envs of the same settings and ``seed``."""
        self.sim_env.use_start_cache(shared_start_cache(self._start_key, slots, seed))

    def start_cache_counts(self) -> tuple[tuple[int, int], int, int, int] | None:
        """``(the cache's identity in its process, slots per mode, starts set up, starts restored)``, or None
        without a cache: what the training envs' resets did (envs sharing a cache report it once)."""
        c = self.sim_env.start_cache
        return None if c is None else ((os.getpid(), id(c)), c.slots, c.filled, c.restored)

    def make_expert(self, skill: int, rng: np.random.Generator) -> Expert:
        check_skill(skill, SKILLS)
        table = self.sim_env.table_height
        half = self.sim_env.block_half
        return GraspExpert(table, half, rng) if skill == 0 else PushExpert(table, half, rng)


def _toward(delta: np.ndarray, gain: float) -> np.ndarray:
    """OSC action towards a target ``delta`` (m) away: proportional, direction kept, norm at most 1."""
    v = delta * (gain / 0.05)
    n = float(np.linalg.norm(v))
    return v / n if n > 1.0 else v


class GraspExpert:
    """Scripted grasp from the observation alone (no hidden phase): approach above the block, descend,
    close, lift. Every phase is decided by the state, so the skill is a Markov policy an imitator can copy."""

    def __init__(self, table: float, half: float, rng: np.random.Generator, *, noise: float = 0.05,
                 gain: float = 0.6):
        self.table, self.half, self.rng, self.noise, self.gain = table, half, rng, noise, gain

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        eef, block, rel = obs[0:3], obs[8:11], obs[11:14]
        width = float(obs[6] - obs[7])
        near = float(np.linalg.norm(rel))
        if near < 0.02 and width < 0.045:  # closed on the block: lift
            target = np.array([block[0], block[1], self.table + 0.12])
            xyz, grip = _toward(target - eef, self.gain), 1.0
            if block[2] < self.table + self.half + 0.005:  # not yet off the table: squeeze, do not move
                xyz = np.zeros(3) if width > 0.041 else xyz
        elif np.linalg.norm(rel[:2]) > 0.012:  # align above the block, gripper open
            target = np.array([block[0], block[1], max(eef[2], block[2] + 0.03)])
            if np.linalg.norm(rel[:2]) > 0.04:
                target[2] = block[2] + 0.06
            xyz, grip = _toward(target - eef, self.gain), -1.0
        elif rel[2] < -0.008:  # above it: descend, open
            xyz, grip = _toward(block - np.array([0, 0, 0.003]) - eef, self.gain), -1.0
        else:  # around it: close
            xyz, grip = np.zeros(3), 1.0
        xyz = xyz + self.noise * self.rng.standard_normal(3)
        return np.clip(np.concatenate([xyz, [grip]]), -1.0, 1.0).astype(np.float32)


class PushExpert:
    """Scripted push-when-grasped: keep the gripper closed, lower the held block to just above the table
    and bring it over the goal."""

    def __init__(self, table: float, half: float, rng: np.random.Generator, *, noise: float = 0.05,
                 gain: float = 0.6):
        self.table, self.half, self.rng, self.noise, self.gain = table, half, rng, noise, gain

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        block, goal = obs[8:11], obs[14:16]
        to_goal = goal - block[:2]
        carry = self.table + self.half + 0.015
        # stay high enough to clear while far, come down as the goal nears
        z = carry if np.linalg.norm(to_goal) < 0.08 else max(carry, min(block[2], carry + 0.05))
        delta = np.array([to_goal[0], to_goal[1], z - block[2]])
        xyz = _toward(delta, self.gain) + self.noise * self.rng.standard_normal(3)
        return np.clip(np.concatenate([xyz, [1.0]]), -1.0, 1.0).astype(np.float32)
