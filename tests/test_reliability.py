"""Reliability: atomic writes, NaN guards that name the component and the step, deterministic runs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hirl.checkpoint import load_checkpoint, save_checkpoint
from hirl.config import DiscoverConfig
from hirl.demos import load_demos
from hirl.envs.pointmass import PointMassEnv
from hirl.errors import NonFiniteError
from hirl.evaluate import rollout_options, score
from hirl.options.trainer import IntentionGAN


def _cfg(tmp_path, demos, **kw):
    base = {"demos": demos, "out": tmp_path, "steps": 1024, "n_steps": 256, "batch_size": 64, "progress": False,
            "eval_episodes": 0}
    return DiscoverConfig(**{**base, **kw})


def test_a_failed_checkpoint_write_keeps_the_previous_one(tmp_path, monkeypatch):
    path = tmp_path / "ck.pt"
    save_checkpoint(path, {"x": torch.ones(3)}, kind="test")

    def dies_half_way(obj, f, *a, **k):
        with open(f, "wb") as fh:
            fh.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", dies_half_way)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, {"x": torch.zeros(3)}, kind="test")
    monkeypatch.undo()
    assert torch.equal(load_checkpoint(path, kind="test")["x"], torch.ones(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck.pt"]  # no temporary file left behind


def test_non_finite_observation_stops_discovery_with_the_step(tmp_path, pm_demos, monkeypatch):
    orig = PointMassEnv._obs
    calls = {"n": 0}

    def obs(self):
        calls["n"] += 1
        o = orig(self)
        return o * np.nan if calls["n"] > 300 else o

    monkeypatch.setattr(PointMassEnv, "_obs", obs)
    gan = IntentionGAN(config=_cfg(tmp_path, pm_demos), demos=load_demos(pm_demos))
    with pytest.raises(NonFiniteError, match=r"non-finite observation.*env step \d+"):
        gan.learn()


def test_diverged_generator_stops_discovery_naming_the_parameter(tmp_path, pm_demos, monkeypatch):
    from stable_baselines3 import PPO

    orig = PPO.train

    def train(self):
        orig(self)
        next(self.policy.parameters()).data.fill_(float("nan"))

    monkeypatch.setattr(PPO, "train", train)
    gan = IntentionGAN(config=_cfg(tmp_path, pm_demos, bc_coef=0.0), demos=load_demos(pm_demos))
    with pytest.raises(NonFiniteError, match=r"generator \(ppo\) parameter .* before env step 512"):
        gan.learn()


def test_evaluation_is_deterministic_and_seeds_matter(tmp_path, pm_demos):
    lib = IntentionGAN(config=_cfg(tmp_path, pm_demos), demos=load_demos(pm_demos)).learn().to_library()
    a = score(lib, episodes=4, seed=5)
    assert a == score(lib, episodes=4, seed=5)
    r5, r6 = rollout_options(lib, episodes=4, seed=5), rollout_options(lib, episodes=4, seed=6)
    np.testing.assert_array_equal(r5.effector, rollout_options(lib, episodes=4, seed=5).effector)
    assert not np.allclose(r5.effector, r6.effector, equal_nan=True)


def test_non_finite_learned_reward_names_the_part_and_the_step(tmp_path, pm_demos, monkeypatch):
    from hirl.options.networks import IntentionPosterior

    monkeypatch.setattr(IntentionPosterior, "reward", lambda self, s, a, code: torch.full((len(s),), float("nan")))
    gan = IntentionGAN(config=_cfg(tmp_path, pm_demos), demos=load_demos(pm_demos))
    with pytest.raises(NonFiniteError, match=r"from the posterior for the rollout that ended at env step 512"):
        gan.learn()


def test_foreign_and_newer_checkpoints_are_refused(tmp_path):
    from hirl.errors import CheckpointError

    p = tmp_path / "x.pt"
    torch.save({"weights": torch.ones(2)}, p)  # a torch file, but not one of hirl's
    with pytest.raises(CheckpointError, match="not a hirl checkpoint"):
        load_checkpoint(p, kind="test")
    torch.save({"format": 99, "kind": "test"}, p)
    with pytest.raises(CheckpointError, match="newer than this hirl reads"):
        load_checkpoint(p, kind="test")
    p.write_text("just text")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(p, kind="test")


def test_a_resume_refuses_what_would_change_the_run(tmp_path, pm_demos, demo_file_factory):
    """A resume continues the same run: a changed lambda_I, prior or seed, other demos, or a budget below the
    steps already done is refused with the key and the fix; the budget itself may grow."""
    from hirl.errors import CheckpointError, ConfigError

    demos = load_demos(pm_demos)
    IntentionGAN(config=_cfg(tmp_path, pm_demos, steps=512, lambda_i=0.2), demos=demos).learn()
    for change, key in (({"lambda_i": 0.0}, "lambda_i"), ({"prior": "uniform"}, "prior"), ({"seed": 3}, "seed")):
        gan = IntentionGAN(config=_cfg(tmp_path, pm_demos, steps=1024, **{"lambda_i": 0.2, **change}), demos=demos)
        with pytest.raises(CheckpointError, match=f"{key}=.*pass --{key.replace('_', '-')}"):
            gan.learn(resume=True)
    other = load_demos(demo_file_factory("pm_other.hdf5", "hirl/PointMass-v0", 12))
    with pytest.raises(CheckpointError, match="other demonstrations"):
        IntentionGAN(config=_cfg(tmp_path, pm_demos, steps=1024, lambda_i=0.2), demos=other).learn(resume=True)
    with pytest.raises(ConfigError, match="past --steps 256"):
        IntentionGAN(config=_cfg(tmp_path, pm_demos, steps=256, lambda_i=0.2), demos=demos).learn(resume=True)
    gan = IntentionGAN(config=_cfg(tmp_path, pm_demos, steps=1024, lambda_i=0.2), demos=demos).learn(resume=True)
    assert gan.learner.num_timesteps >= 1024
