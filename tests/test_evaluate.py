"""Batched rollouts for scoring."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from hirl.evaluate import run_policy_batch, skill_starts


def test_rollout_waves_equal_one_batch():
    codes = [np.eye(2, dtype=np.float32)[i] for i in range(2)]

    def make():
        return gym.make("hirl/PointMass-v0")

    def policy(obs, code):
        return np.tanh(obs[:, 4:6] - obs[:, 0:2] + code[:, :1]).astype(np.float32)

    one = run_policy_batch(make, policy, codes, 7, 3)
    waves = run_policy_batch(make, policy, codes, 7, 3, max_envs=4)
    np.testing.assert_array_equal(one.success, waves.success)
    np.testing.assert_allclose(one.returns, waves.returns)
    np.testing.assert_allclose(one.effector, waves.effector)
    assert one.scenes == waves.scenes and len(one.scenes) == 7


def test_skill_starts_only_where_skills_start_differently():
    assert skill_starts(gym.make("hirl/PointMass-v0")) is None
    assert skill_starts(gym.make("hirl/GripperPusher-v0")) == [{"start": "table"}, {"start": "in_hand"}]
