"""Batched, seeded rollouts (hirl.rollouts)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from hirl.rollouts import EnvPool, run_per_skill_start, run_policy_batch, skill_starts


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


def test_a_shared_env_pool_gives_the_rollouts_of_fresh_envs_and_builds_each_env_once():
    made = []

    def make():
        made.append(1)
        return gym.make("hirl/GripperPusher-v0", horizon=15)

    codes = [np.eye(2, dtype=np.float32)[i] for i in range(2)]

    def policy(obs, code):  # depends on the state and the code, so a stale env state would show
        return np.tanh(np.concatenate([obs[:, :3] * 3.0, code[:, :1] - 0.5], 1)).astype(np.float32)

    fresh = [run_per_skill_start(make, policy, codes, 1, 5) for _ in range(2)]
    n_fresh = len(made)
    made.clear()
    with EnvPool(make) as pool:
        shared = [run_per_skill_start(pool, policy, codes, 1, 5) for _ in range(2)]
        assert len(made) == len(pool.envs) == 2 < n_fresh  # 2 codes x 1 episode, made once for both calls
    for a, b in zip(fresh, shared, strict=True):
        np.testing.assert_array_equal(a.success, b.success)
        np.testing.assert_array_equal(a.returns, b.returns)
        np.testing.assert_array_equal(a.effector, b.effector)
