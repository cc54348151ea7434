"""The method's acceptance tests on the toy.

1. The paper's configuration (``prior="uniform"``): the intention cost separates the modes, plain GAIL does not.

Point mass with two goals (left, right), 100 unlabelled expert demos (50 per goal, shuffled pairs).
Same code, same seed, same budget (60k env steps, about 20 s each, one test per core); only λ_I differs.
At this seed and budget λ_I = 0.2 covers 2/2 goals (1.00 each) and λ_I = 0 covers 0/2 (the paper's
collapse). This fails if the intention cost is removed (checked: with the intention cost gone from the
reward, which is then the λ_I = 0 run's, the run covers 0/2).
"""

from __future__ import annotations

import numpy as np
import pytest

from hirl.config import DiscoverConfig
from hirl.demos import load_demos
from hirl.envs.pointmass import PointMassEnv
from hirl.evaluate import score
from hirl.options.trainer import IntentionGAN
from hirl.switching import learned_switch


@pytest.fixture(scope="module")
def demos(demo_file_factory):
    return demo_file_factory("pm100.hdf5", "hirl/PointMass-v0", 100)


def _run(demos, tmp_path, lam):
    # the settings this test was measured with (gamma/normalisation as before the Reacher defaults)
    cfg = DiscoverConfig(demos=demos, out=tmp_path / f"lam{lam}", lambda_i=lam, steps=60_000, seed=2,
                         n_steps=512, gamma=0.99, normalize_obs=False, log_std_init=-0.5, noise_anneal=0.8,
                         noise_end=0.05, disc_hidden=(64, 64), disc_updates=4, bc_coef=0.0, prior="uniform",
                         bc_steps=0, progress=False,
                         eval_episodes=0)
    gan = IntentionGAN(config=cfg, demos=load_demos(demos)).learn()
    return score(gan.to_library(), episodes=20, demos=load_demos(demos)), gan


@pytest.mark.timeout(1800)  # a hang guard only: over 10 min on a slow 2-core machine beside two trainings
@pytest.mark.heavy
def test_intention_cost_separates_the_modes(demos, tmp_path):
    m_info, gan_info = _run(demos, tmp_path, 0.2)
    assert m_info["coverage"] == 2, m_info["success_matrix"]
    assert min(m_info["per_skill_success"]) >= 0.9, m_info["success_matrix"]
    assert m_info["generation_nmi"] > 0.8
    assert m_info["segmentation_nmi"] > 0.8
    # the posterior tells its intentions apart (measured 0.059 at this seed and budget; GAIL's stays at log 2)
    assert gan_info.history.posterior_loss[-1] < 0.1


@pytest.mark.timeout(1800)
@pytest.mark.heavy
def test_gail_collapses_with_the_same_code_and_budget(demos, tmp_path):
    m_gail, gan_gail = _run(demos, tmp_path, 0.0)
    assert m_gail["coverage"] < 2, m_gail["success_matrix"]
    # the paper's collapse sign: the baseline's posterior cannot tell its intentions apart (log 2 = 0.69;
    # measured 0.70 at this seed and budget)
    assert gan_gail.history.posterior_loss[-1] > 0.5


@pytest.fixture(scope="module")
def staged_demos(demo_file_factory):
    # goal-0 demos end 10 steps after arrival, as the main job's grasp demos end 10 steps after the grasp
    # (measured at this seed and budget: ending on arrival, the goal-0 option went on to goal 1 from goal 0 in
    # 0.35 of the episodes; 5 steps after, in all of them; 10 steps after, in none)
    return demo_file_factory("pm_staged100.hdf5", "hirl/PointMass-v0", 100, env_kwargs={"start": "staged"},
                             end_on_success=(0,), after_success=10)


def _run_staged(demos, tmp_path, prior):
    # the E-step from K = 2 (not the default 2K, whose halves of one skill the merge joins back: 8x the E-step's
    # time here, the same partition of these demos; the merge has its own tests)
    cfg = DiscoverConfig(demos=demos, out=tmp_path / prior, lambda_i=0.5, steps=30_000, seed=0, bc_steps=1000,
                         prior=prior, progress=False, eval_episodes=0, estep_clusters=2)
    gan = IntentionGAN(config=cfg, demos=load_demos(demos)).learn()
    lib = gan.to_library()
    return lib, score(lib, episodes=20, demos=load_demos(demos))


@pytest.mark.timeout(900)
@pytest.mark.heavy
def test_state_dependent_intentions_split_skills_the_state_decides(staged_demos, tmp_path):
    """Point mass whose two skills start apart (home -> goal 0, goal 0 -> goal 1), as the gripper-pusher's
    grasp and push do. The E-step on the demo episodes and g(i|s) split them into two options, each of which
    does its own skill only. Fails if the E-step or the prior is broken."""
    lib, m_state = _run_staged(staged_demos, tmp_path, "state")
    S = np.asarray(m_state["success_matrix"])
    p = m_state["matched_intention"]
    assert S[p[0], 0] >= 0.9 and S[p[1], 1] >= 0.9, S
    assert S[p[0], 1] <= 0.1 and S[p[1], 0] <= 0.1, S  # each option does its own skill only
    assert m_state["segmentation_nmi"] >= 0.9
    # chained by g alone on the full task (home -> goal 0 -> goal 1): start where g says, switch where it ends
    lib.save_metrics(m_state)
    chain = learned_switch(lib, episodes=20, env_kwargs={**lib.env_kwargs, **PointMassEnv.FULL_TASK})
    assert chain["learned_switch_success"] >= 0.9 and chain["both_options_in_successes"] == 1.0, chain


@pytest.mark.timeout(900)
@pytest.mark.heavy
def test_the_papers_uniform_intention_does_not_label_skills_the_state_decides(staged_demos, tmp_path):
    """The same demos, seed and budget with the paper's uniform per-episode intention: the posterior does not
    label the demos by skill."""
    _, m_paper = _run_staged(staged_demos, tmp_path, "uniform")
    assert m_paper["segmentation_nmi"] < 0.7, m_paper


@pytest.fixture(scope="module")
def three_goal_demos(demo_file_factory):
    return demo_file_factory("pm3_90.hdf5", "hirl/PointMass-v0", 90, env_kwargs={"num_goals": 3})


@pytest.mark.slow  # 2 minutes; the default suite keeps the two-skill guards and the E-step's merge alone
@pytest.mark.timeout(900)
def test_three_goals_with_the_default_settings(three_goal_demos, tmp_path):
    """A guard beyond the two-skill cases: the point mass with 3 goals, 90 unlabelled demos, every setting at
    its default, 60k env steps. Measured: segmentation NMI 1.00 and 3 intentions (the E-step over 6 merged in
    pairs) on seeds 0-4; coverage 3/3 at 1.00 per goal on seeds 0-3, seed 4 one goal at 0.25 (at 40k: seeds
    0 and 4 short of one goal, also with the E-step at K = 3 on seed 4). The run's own end-of-run diagnosis
    (hirl.diagnose) finds nothing to warn of. 60k is at the edge: the same intentions numbered in another
    order fell short of a goal on 3 of 5 seeds (docs/results.md, "Three goals"), so a change to the E-step's
    numbering can fail this test without breaking the method."""
    from hirl.diagnose import split_warnings

    cfg = DiscoverConfig(demos=three_goal_demos, out=tmp_path / "pm3", intentions=3, steps=60_000, seed=0,
                         progress=False, eval_episodes=0)
    demos = load_demos(three_goal_demos)
    lib = IntentionGAN(config=cfg, demos=demos).learn().to_library()
    m = score(lib, episodes=20, demos=demos)
    assert m["coverage"] == 3 and min(m["per_skill_success"]) >= 0.9, m["success_matrix"]
    assert m["segmentation_nmi"] >= 0.9, m["segmentation_nmi"]
    lib.save_metrics(m)
    assert split_warnings(lib, demos) == []


@pytest.mark.slow  # the default suite has the same path in the three-goal guard (6 merged to 3) and the E-step alone
@pytest.mark.timeout(900)
def test_more_intentions_than_skills_find_the_number_of_skills(pm_demos, tmp_path):
    """K = 4 intentions for the point mass's 2 goals, every other setting at its default, 30k env steps: the
    E-step (over 2 K = 8) merges the intentions that split one goal, so the policy gets 2 intentions and both
    goals are covered. Measured at seed 0: coverage 2/2 at 1.00 per goal."""
    from hirl.diagnose import split_warnings

    cfg = DiscoverConfig(demos=pm_demos, out=tmp_path / "k4", intentions=4, steps=30_000, seed=0, progress=False,
                         eval_episodes=0)
    demos = load_demos(pm_demos)
    gan = IntentionGAN(config=cfg, demos=demos).learn()
    assert gan.segment_stats["estep/clusters"] == 8 and gan.segment_stats["estep/intentions_used"] == 2
    lib = gan.to_library()
    assert lib.num_options == 2
    m = score(lib, episodes=20, demos=demos)
    assert m["effective_k"] == 2 and len(m["intentions_used"]) == 2, m
    assert m["coverage"] == 2 and min(m["per_skill_success"]) >= 0.9, m["success_matrix"]
    lib.save_metrics(m)
    fewer, *rest = split_warnings(lib, demos)  # asked for 4: the end of the run says it has 2, and nothing else
    assert fewer.startswith("the policy has 2 intentions for --intentions 4") and rest == []


@pytest.mark.timeout(900)
@pytest.mark.heavy
def test_a_continuous_intention_anchored_on_the_estep_groups_reaches_each_goal_at_its_anchor(pm_demos, pm_estep,
                                                                                             tmp_path):
    """--continuous --segment episodes: the E-step's two groups are cloned at the codes -0.5 and 0.5, and at
    20k env steps each of those codes reaches its own goal (measured at seed 0; at 30k 1.00 / 1.00 at the
    anchors, where the paper's continuous configuration is at 0.00 at every one of 5 codes). Fails when the BC
    term picks the codes itself (bc_codes="policy", checked)."""
    from hirl.evaluate import rollout_options

    # the default E-step's labels of these demos (the subject is the anchoring, not the E-step)
    cfg = DiscoverConfig(demos=pm_demos, out=pm_estep(tmp_path / "c"), continuous=True, segment="episodes",
                         steps=20_000, n_steps=512, gamma=0.99, seed=0, progress=False, eval_episodes=0)
    gan = IntentionGAN(config=cfg, demos=load_demos(pm_demos)).learn()
    assert gan.prior is None and sorted(set(gan.structure.codes()[:, 0].tolist())) == [-0.5, 0.5]
    r = rollout_options(gan.to_library(), episodes=20, per_dim=5)  # codes -1, -0.5, 0, 0.5, 1
    at = {round(float(c[0]), 2): s for c, s in zip(r.codes, r.success.mean(1), strict=True)}
    assert at[-0.5].max() >= 0.9 and at[0.5].max() >= 0.9, at
    assert at[-0.5].argmax() != at[0.5].argmax(), at  # one goal each
