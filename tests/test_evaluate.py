"""Scoring: matching intentions to skills, normalised returns, behaviour labels (hirl.evaluate)."""

from __future__ import annotations

import numpy as np
from discover_configs import default_config

from hirl.demos import load_demos
from hirl.evaluate import rollout_options, score
from hirl.options.trainer import IntentionGAN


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


def test_evaluation_is_deterministic_and_seeds_matter(tmp_path, pm_demos):
    lib = IntentionGAN(config=default_config(tmp_path, pm_demos), demos=load_demos(pm_demos)).learn().to_library()
    a = score(lib, episodes=4, seed=5)
    assert a == score(lib, episodes=4, seed=5)
    r5, r6 = rollout_options(lib, episodes=4, seed=5), rollout_options(lib, episodes=4, seed=6)
    np.testing.assert_array_equal(r5.effector, rollout_options(lib, episodes=4, seed=5).effector)
    assert not np.allclose(r5.effector, r6.effector, equal_nan=True)
