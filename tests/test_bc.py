"""The behaviour-cloning parts: the warm start (hirl.options.warmstart) and the BC term in the generator's loss
(hirl.options.bc, hirl.options.policies)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from discover_configs import loop_config
from stable_baselines3.common.policies import ActorCriticPolicy

from hirl.demos import load_demos
from hirl.options.trainer import IntentionGAN


@pytest.mark.parametrize("generator", ["ppo", "sac"])
def test_bc_warm_start_fits_the_demos(tmp_path, pm_demos, generator):
    cfg = loop_config(tmp_path, pm_demos, generator=generator, bc_steps=400, steps=256)
    gan = IntentionGAN(config=cfg, demos=load_demos(pm_demos))
    curve = gan.warm_start()
    assert curve[-1] < curve[0] - 0.3  # negative log-likelihood of the expert actions fell


@pytest.mark.parametrize("generator", ["ppo", "sac"])
def test_gmm_warm_start_clones_each_segment_into_its_intention(tmp_path, pm_demos, generator):
    """--segment gmm: the posterior learns the segmentation and each intention's policy explains its own
    segment's expert actions better than the other intention does."""
    from hirl.options.warmstart import gmm_segments, mixture_log_probs, policy_log_prob

    cfg = loop_config(tmp_path, pm_demos, generator=generator, bc_steps=600, steps=256, segment="gmm", lambda_i=0.5)
    demos = load_demos(pm_demos)
    gan = IntentionGAN(config=cfg, demos=demos)
    gan.warm_start()
    labels = gmm_segments(demos.obs, demos.actions, 2, seed=cfg.seed)
    assert gan.segment_stats["posterior/accuracy"] > 0.9
    assert (gan.demos.labels == -1).all()  # the trainer is handed the demos without their hidden labels
    pred = gan.adversary.posterior.predict(gan.expert_obs, gan.expert_act).numpy()
    assert (pred == labels).mean() > 0.9
    lp = mixture_log_probs(policy_log_prob(gan.learner.policy), gan.expert_obs,
                           gan.bc.learner_actions(gan.expert_act), torch.eye(2)).detach().numpy()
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
    fresh = IntentionGAN(config=loop_config(tmp_path / "a", pm_demos, steps=256, lambda_i=0.5), demos=demos)
    untrained = (fresh.bc.demo_assignments("policy") == labels).mean()
    gan = IntentionGAN(config=loop_config(tmp_path / "b", pm_demos, bc_steps=600, steps=256, segment="gmm",
                                   lambda_i=0.5), demos=demos)
    gan.warm_start()
    got = gan.bc.demo_assignments("policy")
    assert got.shape == labels.shape and (got == labels).mean() > 0.9 > max(untrained, 1 - untrained)
    np.testing.assert_array_equal(gan.bc.demo_assignments("posterior"),
                                  gan.adversary.posterior.predict(gan.expert_obs, gan.expert_act).numpy())
    np.testing.assert_array_equal(gan.bc.demo_assignments(), gan.bc.demo_assignments("posterior"))  # the default
    with pytest.raises(HirlError, match="unknown codes"):
        gan.bc.demo_assignments("labels")


@pytest.mark.parametrize("generator", ["ppo", "sac"])
def test_bc_term_is_part_of_every_actor_step(tmp_path, pm_demos, generator):
    """bc_coef > 0 adds BC's gradient to the generator's own steps: the expert NLL falls far more than
    without it, over the same steps and seed."""
    def nll_after(bc: float) -> tuple[float, float]:
        cfg = loop_config(tmp_path / f"{generator}{bc}", pm_demos, generator=generator, bc_coef=bc, bc_coef_end=bc,
                   steps=3072 if generator == "ppo" else 1536)
        gan = IntentionGAN(config=cfg, demos=load_demos(pm_demos))
        torch.manual_seed(0)
        with torch.no_grad():
            before = float(gan.bc.nll())
        gan.learn()
        torch.manual_seed(0)
        with torch.no_grad():
            return before, float(gan.bc.nll())

    b0, off = nll_after(0.0)
    b1, on = nll_after(1.0)
    assert b0 == pytest.approx(b1)  # same start
    assert on < 0.5 * off, (off, on)


def test_folded_bc_gives_the_gradient_of_the_ppo_loss_plus_the_bc_term(tmp_path, pm_demos):
    """PPO's BC term rides in PPO's own minibatch pass: the gradient of any loss of (values, log_prob,
    entropy) from the policy's evaluate_actions (FoldedBCPolicy, given the run's BC term) equals that loss's
    gradient plus weight * grad(BC); SB3's own evaluate_actions on the same policy is the plain loss."""
    gan = IntentionGAN(config=loop_config(tmp_path, pm_demos, bc_coef=0.5, steps=512), demos=load_demos(pm_demos))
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
    (plain_loss + 0.5 * gan.bc.nll()).backward()
    manual = grads()
    loss_of(*ActorCriticPolicy.evaluate_actions(policy, obs, act)).backward()
    plain = grads()
    assert torch.allclose(folded_loss, plain_loss)  # the PPO quantities are unchanged
    assert all(torch.allclose(f, m, atol=1e-6) for f, m in zip(folded, manual, strict=True))
    assert not all(torch.allclose(f, p, atol=1e-6) for f, p in zip(folded, plain, strict=True))  # BC did contribute


def test_bc_codes_follow_the_posterior_after_each_update(tmp_path, pm_demos):
    """The posterior's codes for the expert pairs are cached between posterior updates, never past one."""
    gan = IntentionGAN(config=loop_config(tmp_path, pm_demos, bc_coef=0.5, steps=512), demos=load_demos(pm_demos))

    def check() -> torch.Tensor:
        state = gan.rng.bit_generator.state
        obs, _, m = gan.bc.batch()
        gan.rng.bit_generator.state = state
        ei = torch.as_tensor(gan.rng.integers(0, len(gan.expert_obs), size=gan.config.bc_batch))
        want = torch.nn.functional.one_hot(gan.adversary.posterior.predict(gan.expert_obs[ei], gan.expert_act[ei]), 2)
        assert m == 1 and torch.equal(obs[:, gan.obs_dim:], want.float())
        return gan.bc.posterior_codes().clone()

    before = check()
    rng = np.random.default_rng(0)
    for _ in range(20):  # train the posterior on made-up pairs until its guesses change
        obs = np.concatenate([rng.normal(size=(256, gan.obs_dim)), np.eye(2)[rng.integers(0, 2, 256)]], 1)
        obs[:, 0] = 3 * (obs[:, gan.obs_dim] - 0.5)
        gan.update_networks(obs.astype(np.float32), rng.normal(size=(256, gan.act_dim)).astype(np.float32), 0)
    after = check()
    assert not torch.equal(before, after)


@pytest.mark.parametrize(("continuous", "codes"), [(False, "policy"), (True, "policy"), (True, None)])
def test_bc_codes_policy_trains_the_intention_that_explains_each_pair_best(tmp_path, pm_demos, continuous, codes):
    """Hard-EM BC codes (continuous intentions: the default)."""
    gan = IntentionGAN(config=loop_config(tmp_path, pm_demos, steps=512, bc_codes=codes, continuous=continuous),
                       demos=load_demos(pm_demos))
    assert len(gan.bc.grid) == (5 if continuous else 2)
    state = gan.rng.bit_generator.state
    loss = gan.bc.nll()
    gan.rng.bit_generator.state = state
    ei = torch.as_tensor(gan.rng.integers(0, len(gan.expert_obs), size=gan.config.bc_batch))
    s, a = gan.expert_obs[ei], gan.bc.learner_actions(gan.expert_act[ei])
    with torch.no_grad():
        per = torch.stack([gan.bc.pair_nll(torch.cat([s, code.expand(len(s), -1)], 1), a) for code in gan.bc.grid], 1)
    assert torch.allclose(loss.detach(), per.min(1).values.mean())
    assert loss.requires_grad


def test_bc_every_k_calls_the_term_on_every_kth_step_only(tmp_path, pm_demos, monkeypatch):
    calls = {"n": 0}
    from hirl.options.bc import BCTerm

    orig = BCTerm.batch

    def counted(self):
        calls["n"] += 1
        return orig(self)

    monkeypatch.setattr(BCTerm, "batch", counted)
    counts = []
    for k in (1, 4):
        calls["n"] = 0
        cfg = loop_config(tmp_path / f"k{k}", pm_demos, bc_coef=0.5, bc_every=k, steps=1024)
        IntentionGAN(config=cfg, demos=load_demos(pm_demos)).learn()
        counts.append(calls["n"])
    # 1024 steps = 2 rollouts of 512 pairs, 10 epochs of 8 minibatches of 64: 160 optimizer steps
    assert counts == [160, 40]


def test_doubtful_skip_leaves_the_episodes_in_doubt_out_of_every_draw_of_their_labels(tmp_path, pm_demos, pm_estep,
                                                                                      monkeypatch):
    """--doubtful skip: the BC term's minibatches, the warm start and the posterior's training on the demos'
    labels (before and during the GAN) draw no pair of an episode in doubt."""
    import hirl.options.warmstart as ws
    from hirl.options.segments import episode_bounds

    demos = load_demos(pm_demos)
    from discover_configs import default_config

    gan = IntentionGAN(config=default_config(pm_estep(tmp_path), pm_demos, bc_steps=50), demos=demos)
    gan.infer_structure()
    bounds = episode_bounds(demos.episode)
    gan.structure._set_doubtful([0, 3])
    out = np.concatenate([np.arange(*bounds[i]) for i in (0, 3)])
    gan.bc.expert_obs = torch.arange(len(demos.obs), dtype=torch.float32)[:, None].repeat(1, demos.obs.shape[1])
    seen = np.concatenate([gan.bc.batch()[0][:, 0].numpy().astype(int) for _ in range(20)])  # the rows drawn
    assert len(np.unique(seen)) > 100 and not np.isin(out, seen).any()
    drawn: list[torch.Tensor] = []
    orig = ws.warm_start
    monkeypatch.setattr(ws, "warm_start", lambda *a, rows=None, **k: drawn.append(rows) or orig(*a, rows=rows, **k))
    labelled: list[torch.Tensor] = []  # the demo pairs the posterior's label loss sees
    post = gan.adversary.posterior
    loss = post.loss
    monkeypatch.setattr(post, "loss", lambda o, a, c: labelled.append(o[:, 0].clone()) or loss(o, a, c))
    gan.adversary.expert_obs = gan.bc.expert_obs
    gan.expert_obs = gan.bc.expert_obs
    gan.warm_start()
    assert drawn and len(drawn[0]) == len(demos.obs) - len(out) and not np.isin(out, drawn[0].numpy()).any()
    gan.update_networks(np.full((64, gan.learner.observation_space.shape[0]), -1.0, np.float32),
                        np.zeros((64, demos.actions.shape[1]), np.float32), 0)
    rows = torch.cat(labelled).numpy().astype(int)
    rows = rows[rows >= 0]  # (the policy's pairs are marked -1)
    assert len(labelled) > 50 and len(np.unique(rows)) > 100 and not np.isin(out, rows).any()


@pytest.mark.parametrize("scale", [0.0, 0.5])
def test_bc_obs_noise_blurs_the_states_the_bc_term_and_the_warm_start_clone(tmp_path, pm_demos, pm_estep,
                                                                           monkeypatch, scale):
    """--bc-obs-noise: the BC term's states are the demo states plus Gaussian noise of that many demo stds per
    dimension, and the warm start's too; at 0 they are the demo states themselves."""
    from discover_configs import default_config

    import hirl.options.warmstart as ws

    demos = load_demos(pm_demos)
    gan = IntentionGAN(config=default_config(pm_estep(tmp_path), pm_demos, bc_steps=20, bc_obs_noise=scale),
                       demos=demos)
    gan.infer_structure()
    dim = demos.obs.shape[1]
    std = torch.as_tensor(demos.obs).std(0)
    gan.bc.expert_obs = torch.zeros_like(gan.bc.expert_obs)  # what a drawn state holds beyond its row: the noise
    drawn = torch.cat([gan.bc.batch()[0][:, :dim] for _ in range(40)])
    if scale == 0:
        assert torch.equal(drawn, torch.zeros_like(drawn))
    else:
        torch.testing.assert_close(drawn.std(0), scale * std, rtol=0.1, atol=1e-3)
    noise: list[torch.Tensor] = []
    orig = ws.noisy
    monkeypatch.setattr(ws, "noisy", lambda obs, s, rng: noise.append(orig(obs, s, rng) - obs) or noise[-1] + obs)
    gan.warm_start()
    assert len(noise) == 20
    got = torch.cat(noise)
    if scale == 0:
        assert torch.equal(got, torch.zeros_like(got))
    else:
        torch.testing.assert_close(got.std(0), scale * std, rtol=0.15, atol=1e-3)
