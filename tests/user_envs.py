"""Envs a user might bring, for the tests that use ``module:EnvId`` (a helper module, not a test file)."""

from __future__ import annotations

import gymnasium as gym
from slider_env import SliderEnv

from hirl.envs.pointmass import PointMassEnv


class TruthlessSlider(SliderEnv):
    """The example slider with no ground truth at all: nothing in ``info`` to score against."""

    def step(self, action):
        obs, reward, terminated, truncated, _ = super().step(action)
        return obs, reward, terminated, truncated, {}


if "usertest/TruthlessSlider-v0" not in gym.registry:
    gym.register(id="usertest/TruthlessSlider-v0", entry_point=TruthlessSlider)


class FlakyPointMass(PointMassEnv):
    """The point mass failing on its ``FAIL_AT``-th step in this process, as ``FAIL_HOW`` says: ``raise``, ``nan``
    (a NaN in the observation) or ``shape`` (an observation one number short); ``FAIL_AT`` None: never."""

    FAIL_AT: int | None = None
    FAIL_HOW = "raise"
    steps = 0

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        FlakyPointMass.steps += 1
        if FlakyPointMass.FAIL_AT is not None and FlakyPointMass.steps >= FlakyPointMass.FAIL_AT:
            if self.FAIL_HOW == "raise":
                raise RuntimeError("the simulator lost its connection")
            obs = obs.copy()
            if self.FAIL_HOW == "nan":
                obs[0] = float("nan")
            else:
                obs = obs[:-1]
        return obs, reward, terminated, truncated, info


if "usertest/FlakyPointMass-v0" not in gym.registry:
    gym.register(id="usertest/FlakyPointMass-v0", entry_point=FlakyPointMass)


class HangingPointMass(PointMassEnv):
    """The point mass whose ``hang_at``-th step (in this process) never returns, as a simulator that hangs."""

    steps = 0

    def __init__(self, hang_at: int = 1, **kw):
        super().__init__(**kw)
        self.hang_at = hang_at

    def step(self, action):
        HangingPointMass.steps += 1
        if HangingPointMass.steps >= self.hang_at:
            import time

            time.sleep(3600)
        return super().step(action)


if "usertest/HangingPointMass-v0" not in gym.registry:
    gym.register(id="usertest/HangingPointMass-v0", entry_point=HangingPointMass)
