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


def test_matching_is_by_success_then_by_normalised_return():
    from hirl.evaluate import match_intentions, normalized_returns

    # every intention fails every test: normalised return decides (intention 2 does skill 0 best, ...)
    fail = np.zeros((3, 3))
    nr = np.array([[0.1, 0.2, 0.9], [0.0, 0.6, 0.1], [0.8, 0.3, 0.0]])
    assert match_intentions(fail, nr, episodes=50) == {0: 2, 1: 1, 2: 0}
    # one episode of success outweighs any return: intention 0 succeeded once at skill 0
    once = fail.copy()
    once[0, 0] = 1 / 50
    assert match_intentions(once, nr, episodes=50)[0] == 0
    # a return beyond the expert's counts as the expert's: 0.9 + 0.95 beats min(3, 1) + 0
    assert match_intentions(np.zeros((2, 2)), np.array([[3.0, 0.9], [0.95, 0.0]]), episodes=10) == {0: 1, 1: 0}
    np.testing.assert_allclose(normalized_returns(np.array([[5.0, 0.0]]), [10.0, 3.0], [0.0, 3.0]), [[0.5, 0.0]])


def test_behaviour_labels_need_no_success():
    from hirl.evaluate import Rollouts, behaviour_labels

    # 2 intentions x 1 episode x 2 skills, nobody passes; intention 0 resembles skill 1, intention 1 skill 0
    returns = np.array([[[50.0, 900.0]], [[700.0, 100.0]]])
    r = Rollouts(codes=np.eye(2), success=np.zeros_like(returns, dtype=bool), returns=returns,
                 effector=np.zeros((2, 1, 1, 2)), scenes=[])
    ref = {"expert": [1000.0, 1000.0], "random": [0.0, 0.0]}
    np.testing.assert_array_equal(behaviour_labels(r, ref), [[1], [0]])
    # on scale: skill 1's expert earns 20x skill 0's, so 900 on it is less than 50 on skill 0
    np.testing.assert_array_equal(behaviour_labels(r, {"expert": [1000.0, 20000.0], "random": [0.0, 0.0]}),
                                  [[0], [0]])


def test_a_shared_env_pool_gives_the_rollouts_of_fresh_envs_and_builds_each_env_once():
    from hirl.evaluate import EnvPool, run_per_skill_start

    made = []

    def make():
        made.append(1)
        return gym.make("hirl/GripperPusher-v0", horizon=15)

    codes = [np.eye(2, dtype=np.float32)[i] for i in range(2)]

    def policy(obs, code):  # depends on the state and the code, so a stale env state would show
        return np.tanh(np.concatenate([obs[:, :3] * 3.0, code[:, :1] - 0.5], 1)).astype(np.float32)

    fresh = [run_per_skill_start(make, policy, codes, 2, 5) for _ in range(2)]
    n_fresh = len(made)
    made.clear()
    with EnvPool(make) as pool:
        shared = [run_per_skill_start(pool, policy, codes, 2, 5) for _ in range(2)]
        assert len(made) == len(pool.envs) == 4 < n_fresh  # 2 codes x 2 episodes, made once for both calls
    for a, b in zip(fresh, shared, strict=True):
        np.testing.assert_array_equal(a.success, b.success)
        np.testing.assert_array_equal(a.returns, b.returns)
        np.testing.assert_array_equal(a.effector, b.effector)
