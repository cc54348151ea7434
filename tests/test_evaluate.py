"""Scoring: matching intentions to skills, normalised returns, behaviour labels (hirl.evaluate)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from discover_configs import default_config

import hirl.envs  # noqa: F401  (registers the envs)
from hirl.demos import load_demos
from hirl.evaluate import Rollouts, read_reference_returns, rollout_options, score, write_reference_returns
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


def test_evaluation_is_deterministic_and_seeds_matter(tmp_path, pm_demos, pm_estep):
    cfg = default_config(pm_estep(tmp_path), pm_demos)
    lib = IntentionGAN(config=cfg, demos=load_demos(pm_demos)).learn().to_library()
    a = score(lib, episodes=4, seed=5)
    assert a == score(lib, episodes=4, seed=5)
    r5, r6 = rollout_options(lib, episodes=4, seed=5), rollout_options(lib, episodes=4, seed=6)
    np.testing.assert_array_equal(r5.effector, rollout_options(lib, episodes=4, seed=5).effector)
    assert not np.allclose(r5.effector, r6.effector, equal_nan=True)
    # the reference returns measured apart (as `hirl run` does, once for its two runs) score the same
    path = tmp_path / "reference_returns.json"
    write_reference_returns(path, lib.env_id, lib.env_kwargs, eval_episodes=4, seed=5)
    ref = read_reference_returns(path, lib.env_id, lib.env_kwargs, eval_episodes=4, seed=5)
    assert ref is not None and score(lib, episodes=4, seed=5, reference=ref) == a
    assert read_reference_returns(path, lib.env_id, lib.env_kwargs, eval_episodes=4, seed=6) is None
    assert read_reference_returns(path, lib.env_id, {**lib.env_kwargs, "horizon": 7}, eval_episodes=4, seed=5) is None
    assert read_reference_returns(tmp_path / "none.json", lib.env_id, lib.env_kwargs, eval_episodes=4, seed=5) is None


def test_a_skill_done_by_two_intentions_is_scored_with_gs_pick_at_the_start():
    """Two intentions reach goal 0 from different halves of the starts (one style each) and g(i|s_0) says
    which half: the matched intention alone succeeds on its half only, g's pick on every start. Where every
    skill has one intention there is nothing to add (None)."""
    from types import SimpleNamespace

    from hirl.evaluate import success_by_prior
    from hirl.options.intention import IntentionSpace

    episodes, seed = 20, 100
    env = gym.make("hirl/PointMass-v0")
    right = np.array([env.reset(seed=seed + e)[0][0] > 0 for e in range(episodes)])
    env.close()
    assert 0 < right.sum() < episodes
    success = np.zeros((3, episodes, 2), bool)
    success[0, :, 1] = True  # intention 0: goal 1 everywhere
    success[1, right, 0] = True  # intention 1: goal 0 from the right-hand starts
    success[2, ~right, 0] = True  # intention 2: goal 0 from the others
    r = Rollouts(codes=np.eye(3), success=success, returns=success.astype(float),
                 effector=np.zeros((3, episodes, 1, 2)), scenes=[{}] * episodes)

    def prior_probs(obs):
        p = np.full((len(obs), 3), 0.1)
        p[obs[:, 0] > 0, 1] = 0.8
        p[obs[:, 0] <= 0, 2] = 0.8
        return p

    lib = SimpleNamespace(prior=object(), intention=IntentionSpace(num_intentions=3), prior_probs=prior_probs,
                          make_env=lambda: gym.make("hirl/PointMass-v0"))
    matched = {0: 1 if right.mean() >= 0.5 else 2, 1: 0}
    assert success_by_prior(lib, r, matched, seed) == [1.0, 1.0]
    flipped = SimpleNamespace(**{**vars(lib), "prior_probs": lambda obs: prior_probs(-obs)})
    assert success_by_prior(flipped, r, matched, seed) == [0.0, 1.0]  # g picks the wrong style every time
    one_each = Rollouts(codes=np.eye(3), success=success[[0, 1]], returns=success[[0, 1]].astype(float),
                        effector=np.zeros((2, episodes, 1, 2)), scenes=[{}] * episodes)
    assert success_by_prior(lib, one_each, {0: 1, 1: 0}, seed) is None

def test_a_continuous_library_is_scored_on_the_grid_of_codes_asked_for(tmp_path, pm_demos, capsys):
    """``hirl evaluate --codes N``: N codes evenly over [-1, 1] (21 holds the BC term's -0.5 and 0.5); each code's
    rollouts are its own, so a code shared by two grids scores the same in both."""
    import json

    from hirl.cli import main

    out = tmp_path / "cont"
    assert main(["discover", "--demos", str(pm_demos), "--out", str(out), "--continuous", "--steps", "256",
                 "--n-steps", "128", "--batch-size", "64", "--eval-episodes", "0", "--no-progress",
                 "--bc-steps", "0"]) == 0
    capsys.readouterr()
    grids = {}
    for n in (3, 5):
        assert main(["evaluate", str(out), "--codes", str(n), "--episodes", "2", "--json"]) == 0
        m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        grids[n] = {round(c[0], 3): row for c, row in zip(m["intentions"], m["return_matrix"], strict=True)}
    assert sorted(grids[3]) == [-1.0, 0.0, 1.0] and sorted(grids[5]) == [-1.0, -0.5, 0.0, 0.5, 1.0]
    for c in (-1.0, 0.0, 1.0):
        assert grids[3][c] == grids[5][c]


def test_the_table_names_continuous_codes_as_finely_as_they_are_scored():
    """``hirl evaluate --codes 41`` scores codes 0.05 apart: each row, and each skill's matched intention, is
    named by its own code (at one decimal -0.95, -0.9 and -0.85 would print alike)."""
    from hirl.evaluate import format_table

    codes = [[round(-1 + 0.05 * j, 2)] for j in range(41)]
    m = {"env_id": "e", "env_kwargs": {}, "generator": "ppo", "lambda_i": 0.2, "episodes": 2, "seed": 0,
         "skills": ["a", "b"], "intentions": codes, "success_matrix": [[0.0, 0.0]] * 41,
         "matched_intention": [1, None], "per_skill_success": [0.5, 0.0], "normalized_return": [0.5, 0.0],
         "coverage": 1, "num_skills": 2, "min_normalized_return": 0.0, "generation_nmi": 0.0, "behaviour_nmi": 0.0}
    lines = format_table(m).splitlines()
    names = [ln.split()[0] for ln in lines[4:45]]
    assert len(set(names)) == 41 and names[1] == "-0.95" and names[20] == "+0.00"
    assert lines[47].split()[:2] == ["a", "-0.95"] and lines[48].split()[:2] == ["b", "-"]
