"""Real-scale Reacher acceptance runs (minutes to an hour each on 2 cores): `pytest -m slow`."""

from __future__ import annotations

import pytest

from hirl.config import DiscoverConfig
from hirl.demos import collect_demos, load_demos, write_demos
from hirl.evaluate import score
from hirl.options.trainer import IntentionGAN


def _demos(tmp_path, n):
    path = tmp_path / f"reacher{n}.hdf5"
    kw = {"num_targets": n}
    write_demos(path, collect_demos("hirl/MultiReacher-v0", env_kwargs=kw, episodes=100 * n, seed=0,
                                    progress=False), env_id="hirl/MultiReacher-v0", env_kwargs=kw)
    return path


@pytest.mark.slow
@pytest.mark.timeout(4 * 3600)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reacher2_separates_with_the_intention_cost(tmp_path, seed):
    path = _demos(tmp_path, 2)
    cfg = DiscoverConfig(demos=path, out=tmp_path / "run", steps=1_000_000, lambda_i=0.2, seed=seed,
                         progress=False, eval_episodes=0)
    gan = IntentionGAN(config=cfg, demos=load_demos(path)).learn()
    m = score(gan.to_library(), episodes=50, demos=load_demos(path))
    assert m["coverage"] == 2 and min(m["per_skill_success"]) >= 0.9, m["success_matrix"]


@pytest.mark.slow
@pytest.mark.timeout(4 * 3600)
def test_reacher2_gail_baseline_collapses(tmp_path):
    path = _demos(tmp_path, 2)
    cfg = DiscoverConfig(demos=path, out=tmp_path / "run", steps=1_000_000, lambda_i=0.0, seed=0,
                         progress=False, eval_episodes=0)
    gan = IntentionGAN(config=cfg, demos=load_demos(path)).learn()
    m = score(gan.to_library(), episodes=50, demos=load_demos(path))
    assert m["coverage"] < 2 and m["generation_nmi"] < 0.2, m["success_matrix"]


@pytest.mark.slow
@pytest.mark.timeout(4 * 3600)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reacher4_separates_with_the_intention_cost(tmp_path, seed):
    path = _demos(tmp_path, 4)
    cfg = DiscoverConfig(demos=path, out=tmp_path / "run", steps=1_500_000, intentions=4, seed=seed,
                         progress=False, eval_episodes=0)
    gan = IntentionGAN(config=cfg, demos=load_demos(path)).learn()
    m = score(gan.to_library(), episodes=50, demos=load_demos(path))
    assert m["coverage"] == 4 and min(m["per_skill_success"]) >= 0.9, m["success_matrix"]
