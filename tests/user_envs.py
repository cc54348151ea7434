"""Envs a user might bring, for the tests that use ``module:EnvId`` (a helper module, not a test file)."""

from __future__ import annotations

import gymnasium as gym
from slider_env import SliderEnv


class TruthlessSlider(SliderEnv):
    """The example slider with no ground truth at all: nothing in ``info`` to score against."""

    def step(self, action):
        obs, reward, terminated, truncated, _ = super().step(action)
        return obs, reward, terminated, truncated, {}


if "usertest/TruthlessSlider-v0" not in gym.registry:
    gym.register(id="usertest/TruthlessSlider-v0", entry_point=TruthlessSlider)
