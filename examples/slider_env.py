"""A complete multi-skill env outside hirl, as a user would write one (docs/envs.md): a slider on a rail
with two skills, *left* and *right* (bring it to rest at that end). Which one a demo does is not in the
observation.

Use it from anywhere this module is importable, with gymnasium's ``module:EnvId`` convention:

    PYTHONPATH=examples hirl demos --env slider_env:slider/Slider-v0 --episodes 40 --out runs/slider.hdf5
    PYTHONPATH=examples hirl discover --demos runs/slider.hdf5 --intentions 2 --steps 20000 --out runs/slider
    PYTHONPATH=examples hirl evaluate runs/slider

The demo file and the library record the id as given; ``hirl`` imports the module again when it loads them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np


class SliderEnv(gym.Env):
    """A unit mass on a rail [-1, 1]: observation (position, velocity), action a force in [-1, 1]."""

    skill_names = ("left", "right")  # required: the skills the demos mix
    TARGETS = (-0.8, 0.8)

    def __init__(self, horizon: int = 40, dt: float = 0.1):
        self.horizon, self.dt = int(horizon), float(dt)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._x = self._v = 0.0
        self._t = 0

    def _obs(self) -> np.ndarray:
        return np.array([self._x, self._v], np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._x, self._v, self._t = float(self.np_random.uniform(-0.2, 0.2)), 0.0, 0
        return self._obs(), {}

    def step(self, action):
        a = float(np.clip(np.asarray(action, np.float64).reshape(-1)[0], -1.0, 1.0))
        self._v = 0.9 * self._v + self.dt * 2.0 * a
        self._x = float(np.clip(self._x + self.dt * self._v, -1.0, 1.0))
        self._t += 1
        dist = np.abs(np.asarray(self.TARGETS) - self._x)
        info = {
            "skill_rewards": -dist,  # for scoring: what each skill's task would pay
            "skill_success": (dist < 0.1) & (abs(self._v) < 0.2),  # for scoring: each skill's test
            "effector": np.array([self._x, 0.0]),
        }
        # no task of its own: reward 0; episodes end at the horizon only (a truncation)
        return self._obs(), 0.0, False, self._t >= self.horizon, info

    def make_expert(self, skill: int, rng: np.random.Generator) -> Callable[[np.ndarray], np.ndarray]:
        """Required: a PD controller to the skill's end, its noise drawn from ``rng``."""
        target = self.TARGETS[int(skill)]

        def expert(obs: np.ndarray) -> np.ndarray:
            a = 1.5 * (target - obs[0]) - 1.0 * obs[1] + 0.05 * rng.standard_normal()
            return np.clip([a], -1.0, 1.0).astype(np.float32)

        return expert


if "slider/Slider-v0" not in gym.registry:
    gym.register(id="slider/Slider-v0", entry_point=SliderEnv)
