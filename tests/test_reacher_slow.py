"""Real-scale Reacher acceptance runs (minutes to an hour each on 2 cores): `pytest -m slow`."""

from __future__ import annotations

import pytest

from hirl.config import DiscoverConfig
from hirl.demos import collect_demos, load_demos, write_demos
from hirl.evaluate import score
from hirl.options.trainer import IntentionGAN


def _demos(tmp_path, n, rough=None):
    path = tmp_path / f"reacher{n}{'_rough' if rough else ''}.hdf5"
    kw = {"num_targets": n}
    write_demos(path, collect_demos("hirl/MultiReacher-v0", env_kwargs=kw, episodes=100 * n, seed=0, rough=rough,
                                    progress=False), env_id="hirl/MultiReacher-v0", env_kwargs=kw)
    return path


def _discover_and_score(tmp_path, n, steps, seed, lambda_i=0.2):
    path = _demos(tmp_path, n)
    cfg = DiscoverConfig(demos=path, out=tmp_path / "run", steps=steps, intentions=n, lambda_i=lambda_i, seed=seed,
                         progress=False, eval_episodes=0)
    gan = IntentionGAN(config=cfg, demos=load_demos(path)).learn()
    return score(gan.to_library(), episodes=50, demos=load_demos(path))


@pytest.mark.slow
@pytest.mark.timeout(4 * 3600)
@pytest.mark.parametrize(("n", "steps"), [(2, 1_000_000), (4, 1_500_000)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reacher_separates_with_the_intention_cost(tmp_path, n, steps, seed):
    m = _discover_and_score(tmp_path, n, steps, seed)
    assert m["coverage"] == n and min(m["per_skill_success"]) >= 0.9, m["success_matrix"]


@pytest.mark.slow
@pytest.mark.timeout(4 * 3600)
def test_reacher2_gail_baseline_collapses(tmp_path):
    m = _discover_and_score(tmp_path, 2, 1_000_000, 0, lambda_i=0.0)
    assert m["coverage"] < 2 and m["generation_nmi"] < 0.2, m["success_matrix"]


@pytest.mark.slow
@pytest.mark.timeout(1800)
@pytest.mark.parametrize(("targets", "seed"), [(5, 2), (6, 0)])
def test_the_estep_picks_a_pure_start_on_reacher(tmp_path, targets, seed):
    """Reacher-5 and -6 (100 demos per target, seed 0), the E-step at its default (2N clusters): on Reacher-5
    seed 2 hard EM from the whole-episode start mixes targets 1 and 2 (purity 0.95) and from the thirds start
    stays pure, and the held-out score picks the thirds one (the in-sample score picked the mixed one: NMI
    0.86); on Reacher-6 seed 0 hard EM from either of those mixes neighbouring targets (0.94) and from the
    travel start stays pure (0.99), and the held-out score picks it."""
    import numpy as np

    from hirl.options.segmentation import infer_intentions

    d = load_demos(_demos(tmp_path, targets))
    seg = infer_intentions(d.obs, d.actions, d.episode, 2 * targets, seed=seed, merge_threshold=1.0)
    purity = sum(np.bincount(d.labels[seg.labels == j]).max() for j in np.unique(seg.labels)) / len(seg.labels)
    assert purity >= 0.99, (purity, seg.merged)


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_estep_picks_its_start_by_the_pairs_that_show_the_skill_on_rough_demos(tmp_path):
    """Reacher-4 with stress-level rough demos (hirl.rough.STRESS, 100 per target, seed 0), the E-step at its default:
    the plain Gaussian held-out score picked the travel start (purity 0.885 after hard EM), the score with a
    5 % uniform share picks the whole-episode one (0.938), and the merge keeps 4 groups."""
    import numpy as np

    from hirl.options.segmentation import infer_intentions
    from hirl.rough import STRESS

    d = load_demos(_demos(tmp_path, 4, rough=STRESS))
    seg = infer_intentions(d.obs, d.actions, d.episode, 8, seed=0, merge_threshold=1.0, merge_floor=4)
    starts = np.r_[0, np.flatnonzero(np.diff(d.episode)) + 1]  # one label per episode
    g, y = seg.labels[starts], d.labels[starts]
    purity = sum(np.bincount(y[g == j]).max() for j in np.unique(g)) / len(starts)
    assert len(np.unique(g)) == 4 and purity >= 0.93, (purity, seg.merged)
