"""The training loop end to end at tiny budgets: every generator, relabelling, checkpoints, library."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from discover_configs import loop_config

from hirl.demos import load_demos
from hirl.options.library import OptionLibrary
from hirl.options.trainer import IntentionGAN


@pytest.mark.parametrize("generator", ["ppo", "trpo", "sac"])
def test_every_generator_trains_and_saves_a_library(tmp_path, pm_demos, generator):
    cfg = loop_config(tmp_path, pm_demos, generator=generator, steps=1024 if generator == "sac" else 2048)
    gan = IntentionGAN(config=cfg, demos=load_demos(pm_demos)).learn()
    assert gan.learner.num_timesteps >= cfg.steps
    assert gan.updates > 0 and len(gan.history.steps) == gan.updates
    assert 0 <= gan.history.disc_accuracy[-1] <= 1
    lib = gan.to_library()
    lib.save(tmp_path / "lib")
    back = OptionLibrary.load(tmp_path / "lib", env=gym.make("hirl/PointMass-v0"))
    env = gym.make("hirl/PointMass-v0")
    obs, _ = env.reset(seed=0)
    for i in range(2):
        np.testing.assert_allclose(lib.act(obs, i), back.act(obs, i), atol=1e-6)
    assert back.generator == generator and back.skill_names == ("goal0", "goal1")


def test_relabelled_rewards_are_the_learned_reward(tmp_path, pm_demos, monkeypatch):
    """After a rollout, the buffer's rewards equal the learned reward of its (obs, clipped action)."""
    import hirl.options.trainer as trainer_mod

    cfg = loop_config(tmp_path, pm_demos, steps=256 * 2, n_steps=256, lambda_i=0.7)
    gan = IntentionGAN(config=cfg, demos=load_demos(pm_demos))
    seen = {}
    orig = gan.adversary.reward_fn.__call__

    def spy(obs, act):
        out = orig(obs, act)
        seen["obs"], seen["act"], seen["r"] = obs.clone(), act.clone(), out.clone()
        return out

    real = trainer_mod.relabel_rollout

    def capture(buf, fn, values, dones, off_prior=None):
        before = buf.rewards.copy()
        real(buf, spy, values, dones)
        seen["delta"] = buf.rewards - before

    monkeypatch.setattr(trainer_mod, "relabel_rollout", capture)  # where the trainer calls it for the callback
    gan.learn()
    np.testing.assert_allclose(seen["delta"].reshape(-1), seen["r"].numpy(), rtol=1e-5, atol=1e-6)
    n = gan.obs_dim
    s, code = seen["obs"][:, :n], seen["obs"][:, n:]
    a = seen["act"].clamp(-1, 1)
    # the last relabel came after the last network update, so today's nets give the same reward
    expected = gan.adversary.discriminator.reward(s, a, "gail") + 0.7 * gan.adversary.posterior.reward(s, a, code)
    torch.testing.assert_close(expected, seen["r"])


def test_lambda_zero_runs_the_same_code(tmp_path, pm_demos):
    cfg = loop_config(tmp_path, pm_demos, lambda_i=0.0)
    gan = IntentionGAN(config=cfg, demos=load_demos(pm_demos)).learn()
    # the posterior trained and was monitored, its reward term was computed and weighted by 0
    assert all(np.isfinite(gan.history.posterior_loss))
    assert np.isfinite(gan.history.reward_intention).all()
    assert gan.adversary.reward_fn.lambda_i == 0.0


def test_same_seed_same_losses(tmp_path, pm_demos):
    def run(seed, sub):
        cfg = loop_config(tmp_path / sub, pm_demos, steps=1024, seed=seed)
        return IntentionGAN(config=cfg, demos=load_demos(pm_demos)).learn().history

    a, b, c = run(0, "a"), run(0, "b"), run(1, "c")
    assert a.disc_accuracy == b.disc_accuracy and a.posterior_loss == b.posterior_loss
    assert a.posterior_loss != c.posterior_loss




def test_a_structure_made_before_the_trainer_is_the_one_it_trains_with(tmp_path, pm_demos, pm_estep, monkeypatch):
    """The demos' structure (the E-step's labels, which set the number of intentions) is made before the trainer
    and handed to it: the trainer runs no E-step of its own and gets the same networks and labels as a trainer
    that made the structure itself (both read the E-step's labels from the pytest run's cache)."""
    from discover_configs import default_config

    from hirl.options.structure import DemoStructure

    demos = load_demos(pm_demos)
    cfg = default_config(pm_estep(tmp_path / "a"), pm_demos, intentions=2)
    made = DemoStructure.for_run(cfg, demos, tmp_path / "a")
    assert (made.demos.labels == -1).all()  # it holds the demos without their hidden labels

    def no_estep(*a, **k):
        raise AssertionError("the trainer ran an E-step")

    monkeypatch.setattr("hirl.options.segmentation.infer_intentions", no_estep)
    gan = IntentionGAN(config=cfg, demos=demos, structure=made)
    assert gan.structure is made and gan.space == made.space and made.estep is not None
    monkeypatch.undo()
    alone = IntentionGAN(config=cfg, demos=demos)  # (its E-step read back from the cache in --out)
    np.testing.assert_array_equal(alone.structure.estep.labels, made.estep.labels)
    a, b = gan.learner.policy.state_dict(), alone.learner.policy.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
