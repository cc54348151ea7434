"""The paper's multi-task locomotion (Sec. 6.3): Walker-2D and Humanoid with one reward per behaviour.

``hirl/MultiWalker-v0`` is gymnasium's Walker2d-v5 and ``hirl/MultiHumanoid-v0`` its Humanoid-v5 (same
model, observation (the humanoid's: its state only by default, see ``MultiTaskHumanoidEnv.STATE_ONLY``),
action, termination when unhealthy, 1,000-step limit), with the env's own reward replaced by 0 and the
ground truth of each behaviour in ``info`` (for training experts and for scoring only, never for
discovery):

===========  =============================================  ===================================================
skill        reward per step (healthy bonus h, control cost c)  success (episode so far: >= 200 steps, no fall)
===========  =============================================  ===================================================
forward      h + w x velocity - c                           mean x velocity >= ``speed`` (1 m/s)
backward     h - w x velocity - c                           mean x velocity <= -``speed``
jump         h + 10 max(z - z_hop, 0) + max(z vel, 0)       (walker) >= 20 % of the steps with the torso
             - 0.5 |x vel| - c, z_hop = z_stand + jump_height  above z_hop, |mean x vel| < 0.5
balance      h - |x vel| - |y vel| - c                      (humanoid) alive, |mean velocity| < 0.2 m/s
===========  =============================================  ===================================================

h, c and the velocity weight w are the base env's own (walker h = 1, w = 1; humanoid h = 5, w = 1.25), so
forward is the base env's own reward (the humanoid's without its tiny contact cost). The jump reward pays
height only above ``z_hop`` (15 cm over the standing torso) and upward speed: an earlier version paid
``10 max(z - z_stand, 0)`` and its SAC expert learned to stand still on its toes (torso ~11 cm up, never in
the air), which fails the jump test.

Experts are trained by hirl itself (``hirl experts``: SB3 SAC per behaviour on the labelled task) and
loaded from the ``experts`` directory the env is given (``--env-kwargs '{"experts": "DIR"}'``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium.envs.mujoco.humanoid_v5 import HumanoidEnv, mass_center
from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv

from hirl.envs.base import Expert, check_skill
from hirl.errors import CheckpointError, ConfigError


class _MultiTask:
    """Per-behaviour rewards and episode-level success tests shared by the walker and the humanoid."""

    skill_names: tuple[str, ...]
    z_stand: float

    min_steps = 200
    """Episodes shorter than this succeed at nothing; nor does an episode that ends in a fall."""

    def _init_multitask(self, experts: str | None, speed: float, jump_height: float) -> None:
        self.experts_dir = None if experts is None else str(experts)
        self.speed, self.jump_height = float(speed), float(jump_height)
        self._loaded: dict[int, Any] = {}
        self._reset_stats()

    def _reset_stats(self) -> None:
        self._t, self._vx_sum, self._vy_sum, self._high = 0, 0.0, 0.0, 0

    def _skill_terms(self, vx: float, vy: float, z: float, vz: float, healthy: float,
                     ctrl: float, fell: bool) -> tuple[np.ndarray, np.ndarray]:
        self._t += 1
        self._vx_sum += vx
        self._vy_sum += vy
        z_hop = self.z_stand + self.jump_height
        self._high += int(z > z_hop)
        mean_vx, mean_vy = self._vx_sum / self._t, self._vy_sum / self._t
        lived = self._t >= self.min_steps and not fell  # a fall ends every behaviour
        w = float(self._forward_reward_weight)  # type: ignore[attr-defined]
        rewards, success = [], []
        for name in self.skill_names:
            if name == "forward":
                rewards.append(healthy + w * vx - ctrl)
                success.append(lived and mean_vx >= self.speed)
            elif name == "backward":
                rewards.append(healthy - w * vx - ctrl)
                success.append(lived and mean_vx <= -self.speed)
            elif name == "jump":
                rewards.append(healthy + 10.0 * max(z - z_hop, 0.0) + max(vz, 0.0) - 0.5 * abs(vx) - ctrl)
                success.append(lived and self._high >= 0.2 * self._t and abs(mean_vx) < 0.5)
            elif name == "balance":
                rewards.append(healthy - abs(vx) - abs(vy) - ctrl)
                success.append(lived and bool(healthy > 0) and float(np.hypot(mean_vx, mean_vy)) < 0.2)
        return np.asarray(rewards, np.float64), np.asarray(success, bool)

    def _ground_truth(self, info: dict[str, Any], action: np.ndarray, vy: float, z: float, vz: float,
                      effector: np.ndarray, fell: bool) -> None:
        """Add each behaviour's reward and success for this step to ``info`` (``fell``: the step ended the
        episode because the body is no longer healthy)."""
        ctrl = float(self._ctrl_cost_weight * np.sum(np.square(action)))  # type: ignore[attr-defined]
        healthy = float(self.healthy_reward)  # type: ignore[attr-defined]
        rewards, success = self._skill_terms(float(info["x_velocity"]), vy, z, vz, healthy, ctrl, fell)
        info.update(skill_rewards=rewards, skill_success=success, effector=effector)

    def make_expert(self, skill: int, rng: np.random.Generator, noise: float = 0.05) -> Expert:
        """The SAC expert ``hirl experts`` trained for ``skill`` (deterministic action plus a little noise)."""
        k = check_skill(skill, self.skill_names)
        env_id = type(self).ENV_ID  # type: ignore[attr-defined]
        if self.experts_dir is None:
            raise ConfigError(
                f"{env_id} has no scripted experts: train them with `hirl experts --env {env_id} --out DIR` "
                f"and pass --env-kwargs '{{\"experts\": \"DIR\"}}'")
        if k not in self._loaded:
            from hirl.envs.expert_policy import load_expert

            path = Path(self.experts_dir) / f"{self.skill_names[k]}.pt"
            if not path.exists():
                raise CheckpointError(
                    f"{path}: no {self.skill_names[k]} expert in {self.experts_dir} (demos and scoring need one per "
                    f"skill); train it with `hirl experts --env {env_id} --out {self.experts_dir} --skills {k}`")
            self._loaded[k] = load_expert(path, self.observation_space, self.action_space)  # type: ignore[attr-defined]
        policy = self._loaded[k]
        low, high = self.action_space.low, self.action_space.high  # type: ignore[attr-defined]

        def expert(obs: np.ndarray) -> np.ndarray:
            a, _ = policy.predict(np.asarray(obs, np.float32), deterministic=True)
            a = a + noise * (high - low) / 2 * rng.standard_normal(a.shape)
            return np.clip(a, low, high).astype(np.float32)

        return expert


class MultiTaskWalkerEnv(_MultiTask, Walker2dEnv):
    """Walker2d-v5 with forward / backward / jump ground truth (see the module docstring)."""

    ENV_ID = "hirl/MultiWalker-v0"
    skill_names = ("forward", "backward", "jump")
    z_stand = 1.25

    def __init__(self, *, experts: str | None = None, speed: float = 1.0, jump_height: float = 0.15,
                 **kwargs: Any):
        Walker2dEnv.__init__(self, **kwargs)
        self._init_multitask(experts, speed, jump_height)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._reset_stats()
        return Walker2dEnv.reset(self, seed=seed, options=options)

    def step(self, action):
        obs, _, terminated, truncated, info = Walker2dEnv.step(self, action)
        z = float(self.data.qpos[1])
        self._ground_truth(info, action, 0.0, z, float(self.data.qvel[1]), np.array([self.data.qpos[0], z]),
                           bool(terminated))
        return obs, 0.0, terminated, truncated, info


class MultiTaskHumanoidEnv(_MultiTask, HumanoidEnv):
    """Humanoid-v5 with forward / backward / balance ground truth (see the module docstring)."""

    ENV_ID = "hirl/MultiHumanoid-v0"
    skill_names = ("forward", "backward", "balance")
    z_stand = 1.4

    STATE_ONLY: ClassVar[dict[str, bool]] = {
        "include_cinert_in_observation": False, "include_cvel_in_observation": False,
        "include_qfrc_actuator_in_observation": False, "include_cfrc_ext_in_observation": False}
    """The default observation: the state only (qpos without x, y and qvel; 45 numbers). Humanoid-v5's other
    303 numbers (body inertias and velocities, actuator and contact forces) are functions of that state, and
    dropping them makes SAC's gradient step ~1.4x faster on this project's 2-core machine; pass these four
    kwargs as true for gymnasium's 348-number observation."""

    def __init__(self, *, experts: str | None = None, speed: float = 1.0, **kwargs: Any):
        HumanoidEnv.__init__(self, **{**self.STATE_ONLY, **kwargs})
        self._init_multitask(experts, speed, 0.3)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._reset_stats()
        return HumanoidEnv.reset(self, seed=seed, options=options)

    def step(self, action):
        obs, _, terminated, truncated, info = HumanoidEnv.step(self, action)
        self._ground_truth(info, action, float(info["y_velocity"]), float(self.data.qpos[2]),
                           float(self.data.qvel[2]), np.asarray(mass_center(self.model, self.data), float),
                           bool(terminated))
        return obs, 0.0, terminated, truncated, info
