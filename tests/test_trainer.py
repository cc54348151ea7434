"""The training loop end to end at tiny budgets: every generator, relabelling, checkpoints, library."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.policies import ActorCriticPolicy

from hirl.config import DiscoverConfig
from hirl.demos import load_demos
from hirl.errors import CheckpointError, ConfigError
from hirl.options.library import OptionLibrary
from hirl.options.trainer import IntentionGAN


def _cfg(tmp_path, demos, **kw):
    base = dict(demos=demos, out=tmp_path / "run", steps=2048, n_steps=256, batch_size=64, progress=False,
                eval_episodes=0, checkpoint_every=1024, learning_starts=256, disc_every=128, buffer_size=5000,
                bc_coef=0.0, prior="uniform")  # the paper's loop; the BC term and the state prior have their own tests
    base.update(kw)
    return DiscoverConfig(**base)


@pytest.mark.parametrize("generator", ["ppo", "trpo", "sac"])
def test_every_generator_trains_and_saves_a_library(tmp_path, pm_demos, generator):
    cfg = _cfg(tmp_path, pm_demos, generator=generator, steps=1024 if generator == "sac" else 2048)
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
    import hirl.options.callback as callback_mod

    cfg = _cfg(tmp_path, pm_demos, steps=256 * 2, n_steps=256, lambda_i=0.7)
    gan = IntentionGAN(config=cfg, demos=load_demos(pm_demos))
    seen = {}
    orig = gan.reward_fn.__call__

    def spy(obs, act):
        out = orig(obs, act)
        seen["obs"], seen["act"], seen["r"] = obs.clone(), act.clone(), out.clone()
        return out

    real = callback_mod.relabel_rollout

    def capture(buf, fn, values, dones, off_prior=None):
        before = buf.rewards.copy()
        real(buf, spy, values, dones)
        seen["delta"] = buf.rewards - before

    monkeypatch.setattr(callback_mod, "relabel_rollout", capture)  # where the callback calls it
    gan.learn()
    np.testing.assert_allclose(seen["delta"].reshape(-1), seen["r"].numpy(), rtol=1e-5, atol=1e-6)
    n = gan.obs_dim
    s, code = seen["obs"][:, :n], seen["obs"][:, n:]
    a = seen["act"].clamp(-1, 1)
    # the last relabel came after the last network update, so today's nets give the same reward
    expected = gan.discriminator.reward(s, a, "gail") + 0.7 * gan.posterior.reward(s, a, code)
    torch.testing.assert_close(expected, seen["r"])


def test_lambda_zero_runs_the_same_code(tmp_path, pm_demos):
    cfg = _cfg(tmp_path, pm_demos, lambda_i=0.0)
    gan = IntentionGAN(config=cfg, demos=load_demos(pm_demos)).learn()
    # the posterior trained and was monitored, its reward term was computed and weighted by 0
    assert all(np.isfinite(gan.history.posterior_loss))
    assert np.isfinite(gan.history.reward_intention).all()
    assert gan.reward_fn.lambda_i == 0.0


def test_checkpoint_resume_continues(tmp_path, pm_demos):
    cfg = _cfg(tmp_path, pm_demos, steps=1024)
    demos = load_demos(pm_demos)
    gan = IntentionGAN(config=cfg, demos=demos).learn()
    assert (cfg.out / "checkpoint.pt").exists()
    w = {k: v.clone() for k, v in gan.discriminator.state_dict().items()}
    cfg2 = _cfg(tmp_path, pm_demos, steps=2048)
    gan2 = IntentionGAN(config=cfg2, demos=demos)
    gan2.load_checkpoint(cfg.out / "checkpoint.pt")
    for k, v in gan2.discriminator.state_dict().items():
        torch.testing.assert_close(v, w[k])
    assert gan2.learner.num_timesteps == gan.learner.num_timesteps
    gan2.learn(resume=True)
    assert gan2.learner.num_timesteps >= 2048
    assert gan2.history.steps[0] == gan.history.steps[0]  # history carried over


def test_chunked_learn_is_the_same_training(tmp_path, pm_demos):
    from stable_baselines3.common.callbacks import BaseCallback

    seen: list[int] = []

    class Probe(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            seen.append(int(self.model.num_timesteps))

    demos = load_demos(pm_demos)
    whole = IntentionGAN(config=_cfg(tmp_path / "a", pm_demos, steps=2048), demos=demos).learn().history
    gan = IntentionGAN(config=_cfg(tmp_path / "b", pm_demos, steps=2048), demos=demos)
    for _ in range(3):
        gan.learn(steps=768, callback=Probe(), checkpoint=False)  # the last call stops at config.steps
    assert gan.learner.num_timesteps == 2048 and seen == [512, 1024, 1536, 2048]
    h = gan.history
    assert h.disc_accuracy == whole.disc_accuracy and h.posterior_loss == whole.posterior_loss
    assert h.episode_returns == whole.episode_returns and h.episode_steps == whole.episode_steps


def test_checkpoint_from_another_env_is_refused(tmp_path, pm_demos, reacher_demos):
    gan = IntentionGAN(config=_cfg(tmp_path, pm_demos, steps=512), demos=load_demos(pm_demos)).learn()
    other = IntentionGAN(config=_cfg(tmp_path / "b", reacher_demos, steps=512), demos=load_demos(reacher_demos))
    with pytest.raises(CheckpointError, match="made for env hirl/PointMass-v0"):
        other.load_checkpoint(gan.checkpoint_path)


def test_same_seed_same_losses(tmp_path, pm_demos):
    def run(seed, sub):
        cfg = _cfg(tmp_path / sub, pm_demos, steps=1024, seed=seed)
        return IntentionGAN(config=cfg, demos=load_demos(pm_demos)).learn().history

    a, b, c = run(0, "a"), run(0, "b"), run(1, "c")
    assert a.disc_accuracy == b.disc_accuracy and a.posterior_loss == b.posterior_loss
    assert a.posterior_loss != c.posterior_loss


def test_library_refuses_other_spaces(tmp_path, pm_demos):
    gan = IntentionGAN(config=_cfg(tmp_path, pm_demos, steps=512), demos=load_demos(pm_demos)).learn()
    gan.to_library().save(tmp_path / "lib")
    with pytest.raises(CheckpointError, match=r"observation space .* but this env has"):
        OptionLibrary.load(tmp_path / "lib", env=gym.make("hirl/PointMass-v0", num_goals=3))


def test_library_weights_are_frozen(tmp_path, pm_demos):
    gan = IntentionGAN(config=_cfg(tmp_path, pm_demos, steps=512), demos=load_demos(pm_demos)).learn()
    lib = gan.to_library()
    before = lib.state_fingerprint()
    assert not any(p.requires_grad for p in lib.policy.parameters())
    env = gym.make("hirl/PointMass-v0")
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step(lib.act(obs, 0, deterministic=False))
    assert lib.state_fingerprint() == before


def test_unsafe_or_broken_library_files_are_refused(tmp_path, pm_demos):
    import pickle

    gan = IntentionGAN(config=_cfg(tmp_path, pm_demos, steps=512), demos=load_demos(pm_demos)).learn()
    d = tmp_path / "lib"
    gan.to_library().save(d)

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    torch.save({"format": 1, "kind": "hirl-option-library", "policy": Evil()}, d / "weights.pt",
               pickle_protocol=pickle.HIGHEST_PROTOCOL)
    with pytest.raises(CheckpointError, match="refused"):
        OptionLibrary.load(d)
    (d / "weights.pt").write_bytes(b"\x00" * 100)
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        OptionLibrary.load(d)
    meta = json.loads((d / "library.json").read_text())
    meta["format"] = 99
    (d / "library.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="newer"):
        OptionLibrary.load(d)


@pytest.mark.parametrize(("kw", "match"), [({"lambda_i": -1}, "lambda_i"), ({"intentions": 0}, "intentions"),
                                           ({"steps": 0}, "steps"), ({"generator": "dqn"}, "generator"),
                                           ({"env_kwargs": "{bad"}, "env_kwargs")])
def test_config_out_of_range(kw, match):
    with pytest.raises(ConfigError, match=match):
        DiscoverConfig(**kw)


@pytest.mark.parametrize("generator", ["ppo", "sac"])
def test_bc_warm_start_fits_the_demos(tmp_path, pm_demos, generator):
    cfg = _cfg(tmp_path, pm_demos, generator=generator, bc_steps=400, steps=256)
    gan = IntentionGAN(config=cfg, demos=load_demos(pm_demos))
    curve = gan.warm_start()
    assert curve[-1] < curve[0] - 0.3  # negative log-likelihood of the expert actions fell


def test_gmm_segments_finds_state_separated_skills():
    """Two skills in different regions of state space with different action laws: the mixture labels
    them apart (up to a permutation), with no labels given."""
    from sklearn.metrics import normalized_mutual_info_score

    from hirl.options.warmstart import gmm_segments

    rng = np.random.default_rng(0)
    s0, s1 = rng.normal([0, 0], 0.3, (300, 2)), rng.normal([2, 1], 0.3, (200, 2))
    a0, a1 = -s0 + 0.05 * rng.standard_normal(s0.shape), 0.5 * s1[:, ::-1] + 0.05 * rng.standard_normal(s1.shape)
    obs, act = np.concatenate([s0, s1]).astype(np.float32), np.concatenate([a0, a1]).astype(np.float32)
    truth = np.r_[np.zeros(300), np.ones(200)]
    labels = gmm_segments(obs, act, 2, seed=0)
    assert set(labels) == {0, 1}
    assert normalized_mutual_info_score(truth, labels) > 0.95


@pytest.mark.parametrize("generator", ["ppo", "sac"])
def test_gmm_warm_start_clones_each_segment_into_its_intention(tmp_path, pm_demos, generator):
    """--segment gmm: the posterior learns the segmentation and each intention's policy explains its own
    segment's expert actions better than the other intention does."""
    from hirl.options.warmstart import gmm_segments, mixture_log_probs, policy_log_prob

    cfg = _cfg(tmp_path, pm_demos, generator=generator, bc_steps=600, steps=256, segment="gmm", lambda_i=0.5)
    demos = load_demos(pm_demos)
    gan = IntentionGAN(config=cfg, demos=demos)
    gan.warm_start()
    labels = gmm_segments(demos.obs, demos.actions, 2, seed=cfg.seed)
    assert gan.segment_stats["posterior/accuracy"] > 0.9
    assert 0.0 <= gan.segment_stats["segment_nmi"] <= 1.0
    pred = gan.posterior.predict(gan.expert_obs, gan.expert_act).numpy()
    assert (pred == labels).mean() > 0.9
    lp = mixture_log_probs(policy_log_prob(gan.learner.policy), gan.expert_obs,
                           gan._policy_actions(gan.expert_act), torch.eye(2)).detach().numpy()
    own = lp[np.arange(len(labels)), labels].mean()
    other = lp[np.arange(len(labels)), 1 - labels].mean()
    assert own > other + 1.0, (own, other)


def test_demo_assignments_name_the_intention_bc_trains(tmp_path, pm_demos):
    """After a GMM warm start clones each segment into its intention, hard EM ("policy") gives each expert
    pair back to its segment's intention; "posterior" is the posterior's argmax; an untrained policy
    does not recover the segments."""
    from hirl.errors import HirlError
    from hirl.options.warmstart import gmm_segments

    demos = load_demos(pm_demos)
    labels = gmm_segments(demos.obs, demos.actions, 2, seed=0)
    fresh = IntentionGAN(config=_cfg(tmp_path / "a", pm_demos, steps=256, lambda_i=0.5), demos=demos)
    untrained = (fresh.demo_assignments("policy") == labels).mean()
    gan = IntentionGAN(config=_cfg(tmp_path / "b", pm_demos, bc_steps=600, steps=256, segment="gmm",
                                   lambda_i=0.5), demos=demos)
    gan.warm_start()
    got = gan.demo_assignments("policy")
    assert got.shape == labels.shape and (got == labels).mean() > 0.9 > max(untrained, 1 - untrained)
    np.testing.assert_array_equal(gan.demo_assignments("posterior"),
                                  gan.posterior.predict(gan.expert_obs, gan.expert_act).numpy())
    np.testing.assert_array_equal(gan.demo_assignments(), gan.demo_assignments("posterior"))  # the default
    with pytest.raises(HirlError, match="unknown codes"):
        gan.demo_assignments("labels")


def test_gmm_segment_needs_categories():
    with pytest.raises(ConfigError, match="segment"):
        DiscoverConfig(segment="gmm", continuous=True)


@pytest.mark.parametrize("generator", ["ppo", "sac"])
def test_bc_term_is_part_of_every_actor_step(tmp_path, pm_demos, generator):
    """bc_coef > 0 adds BC's gradient to the generator's own steps: the expert NLL falls far more than
    without it, over the same steps and seed."""
    def nll_after(bc: float) -> tuple[float, float]:
        cfg = _cfg(tmp_path / f"{generator}{bc}", pm_demos, generator=generator, bc_coef=bc, bc_coef_end=bc,
                   steps=3072 if generator == "ppo" else 1536)
        gan = IntentionGAN(config=cfg, demos=load_demos(pm_demos))
        torch.manual_seed(0)
        with torch.no_grad():
            before = float(gan.bc_nll())
        gan.learn()
        torch.manual_seed(0)
        with torch.no_grad():
            return before, float(gan.bc_nll())

    b0, off = nll_after(0.0)
    b1, on = nll_after(1.0)
    assert b0 == pytest.approx(b1)  # same start
    assert on < 0.5 * off, (off, on)


def test_folded_bc_gives_the_gradient_of_the_ppo_loss_plus_the_bc_term(tmp_path, pm_demos):
    """PPO's BC term rides in PPO's own minibatch pass: the gradient of any loss of (values, log_prob,
    entropy) from the policy's evaluate_actions (FoldedBCPolicy, given the run's BC term) equals that loss's
    gradient plus weight * grad(BC); SB3's own evaluate_actions on the same policy is the plain loss."""
    gan = IntentionGAN(config=_cfg(tmp_path, pm_demos, bc_coef=0.5, steps=512), demos=load_demos(pm_demos))
    policy = gan.learner.policy
    obs = torch.randn(32, gan.obs_dim + gan.space.code_dim)
    act = torch.randn(32, gan.act_dim)
    w = torch.linspace(0, 1, 32)

    def loss_of(values, log_prob, entropy) -> torch.Tensor:
        return (values.flatten() * w).pow(2).mean() - log_prob.mean() - entropy.mean()

    def grads() -> list[torch.Tensor]:
        out = [torch.zeros_like(p) if p.grad is None else p.grad.clone() for p in policy.parameters()]
        policy.zero_grad()
        return out

    state = gan.rng.bit_generator.state
    policy.zero_grad()
    folded_loss = loss_of(*policy.evaluate_actions(obs, act))  # the policy class folds the BC term in
    folded_loss.backward()
    folded = grads()
    gan.rng.bit_generator.state = state  # the same expert minibatch
    plain_loss = loss_of(*ActorCriticPolicy.evaluate_actions(policy, obs, act))
    (plain_loss + 0.5 * gan.bc_nll()).backward()
    manual = grads()
    loss_of(*ActorCriticPolicy.evaluate_actions(policy, obs, act)).backward()
    plain = grads()
    assert torch.allclose(folded_loss, plain_loss)  # the PPO quantities are unchanged
    assert all(torch.allclose(f, m, atol=1e-6) for f, m in zip(folded, manual, strict=True))
    assert not all(torch.allclose(f, p, atol=1e-6) for f, p in zip(folded, plain, strict=True))  # BC did contribute


def test_bc_codes_follow_the_posterior_after_each_update(tmp_path, pm_demos):
    """The posterior's codes for the expert pairs are cached between posterior updates, never past one."""
    gan = IntentionGAN(config=_cfg(tmp_path, pm_demos, bc_coef=0.5, steps=512), demos=load_demos(pm_demos))

    def check() -> torch.Tensor:
        state = gan.rng.bit_generator.state
        obs, _, m = gan.bc_batch()
        gan.rng.bit_generator.state = state
        ei = torch.as_tensor(gan.rng.integers(0, len(gan.expert_obs), size=gan.config.bc_batch))
        want = torch.nn.functional.one_hot(gan.posterior.predict(gan.expert_obs[ei], gan.expert_act[ei]), 2)
        assert m == 1 and torch.equal(obs[:, gan.obs_dim:], want.float())
        return gan._posterior_codes().clone()

    before = check()
    rng = np.random.default_rng(0)
    for _ in range(20):  # train the posterior on made-up pairs until its guesses change
        obs = np.concatenate([rng.normal(size=(256, gan.obs_dim)), np.eye(2)[rng.integers(0, 2, 256)]], 1)
        obs[:, 0] = 3 * (obs[:, gan.obs_dim] - 0.5)
        gan.update_networks(obs.astype(np.float32), rng.normal(size=(256, gan.act_dim)).astype(np.float32), 0)
    after = check()
    assert not torch.equal(before, after)


def test_bc_term_refused_for_trpo():
    with pytest.raises(ConfigError, match="bc_coef"):
        DiscoverConfig(generator="trpo", bc_coef=0.5)


def test_periodic_checkpoint_keeps_the_wall_time(tmp_path, pm_demos):
    """A checkpoint written mid-run carries the time spent so far (a killed run's total stays right)."""
    from hirl.checkpoint import load_checkpoint

    cfg = _cfg(tmp_path, pm_demos, steps=2048, checkpoint_every=512)
    gan = IntentionGAN(config=cfg, demos=load_demos(pm_demos))
    seen = []
    real_save = gan.save_checkpoint

    def spy(path=None):
        p = real_save(path)
        seen.append(float(load_checkpoint(p, kind="hirl-discover-checkpoint")["wall_time"]))
        return p

    gan.save_checkpoint = spy  # type: ignore[method-assign]
    gan.learn()
    assert len(seen) >= 2 and seen[0] > 0 and seen == sorted(seen)


@pytest.mark.parametrize(("continuous", "codes"), [(False, "policy"), (True, "policy"), (True, None)])
def test_bc_codes_policy_trains_the_intention_that_explains_each_pair_best(tmp_path, pm_demos, continuous, codes):
    """Hard-EM BC codes (continuous intentions: the default)."""
    gan = IntentionGAN(config=_cfg(tmp_path, pm_demos, steps=512, bc_codes=codes, continuous=continuous),
                       demos=load_demos(pm_demos))
    assert len(gan._bc_grid) == (5 if continuous else 2)
    state = gan.rng.bit_generator.state
    loss = gan.bc_nll()
    gan.rng.bit_generator.state = state
    ei = torch.as_tensor(gan.rng.integers(0, len(gan.expert_obs), size=gan.config.bc_batch))
    s, a = gan.expert_obs[ei], gan._policy_actions(gan.expert_act[ei])
    with torch.no_grad():
        per = torch.stack([gan._nll(torch.cat([s, code.expand(len(s), -1)], 1), a) for code in gan._bc_grid], 1)
    assert torch.allclose(loss.detach(), per.min(1).values.mean())
    assert loss.requires_grad


def test_bc_every_k_calls_the_term_on_every_kth_step_only(tmp_path, pm_demos, monkeypatch):
    calls = {"n": 0}
    orig = IntentionGAN.bc_batch

    def counted(self):
        calls["n"] += 1
        return orig(self)

    monkeypatch.setattr(IntentionGAN, "bc_batch", counted)
    counts = []
    for k in (1, 4):
        calls["n"] = 0
        cfg = _cfg(tmp_path / f"k{k}", pm_demos, bc_coef=0.5, bc_every=k, steps=1024)
        IntentionGAN(config=cfg, demos=load_demos(pm_demos)).learn()
        counts.append(calls["n"])
    # 1024 steps = 2 rollouts of 512 pairs, 10 epochs of 8 minibatches of 64: 160 optimizer steps
    assert counts == [160, 40]
