"""The actor with one network per option: its batched path without autograd is the per-option modules' own."""

import pytest
import torch
from torch import nn

from hirl.options.policies import OptionMlpExtractor


def _features(batch: int, obs_dim: int, k: int, extra: int = 3) -> torch.Tensor:
    f = torch.randn(batch, obs_dim + k + extra)
    f[:, obs_dim : obs_dim + k] = nn.functional.one_hot(torch.randint(k, (batch,)), k).float()
    return f


@pytest.mark.parametrize(("obs_dim", "k", "hidden"), [(11, 2, [64, 64]), (30, 6, [64, 64]), (19, 4, [128])])
def test_stacked_actors_give_the_per_option_networks_numbers_exactly(obs_dim, k, hidden):
    torch.manual_seed(0)
    m = OptionMlpExtractor(obs_dim + k + 3, obs_dim=obs_dim, num_options=k, pi=hidden, vf=hidden,
                           activation_fn=nn.Tanh)
    opt = torch.optim.Adam(m.parameters(), lr=1e-2)
    for batch in (1, 2, 64, 1024):
        f = _features(batch, obs_dim, k)
        with torch.no_grad():
            fast = m.forward_actor(f)
        slow = m.forward_actor(f)  # with autograd: each option's own module
        assert slow.requires_grad and not fast.requires_grad
        assert torch.equal(fast, slow)
        # after an update the stacked weights follow
        opt.zero_grad()
        slow.pow(2).mean().backward()
        opt.step()
        with torch.no_grad():
            assert not torch.equal(m.forward_actor(f), fast)
            assert torch.equal(m.forward_actor(f), torch.cat(
                [f[:, obs_dim + j : obs_dim + j + 1] * net(f[:, :obs_dim]) for j, net in enumerate(m.actors)], -1))


def test_each_option_block_comes_from_its_own_network_only():
    torch.manual_seed(0)
    m = OptionMlpExtractor(16, obs_dim=11, num_options=2, pi=[8, 8], vf=[8], activation_fn=nn.Tanh)
    f = _features(32, 11, 2, extra=3)
    with torch.no_grad():
        before = m.forward_actor(f)
        m.actors[1][0].weight.add_(1.0)
        after = m.forward_actor(f)
    rows0 = f[:, 11] == 1
    assert torch.equal(after[:, :8], before[:, :8])  # option 0's block untouched
    assert torch.equal(after[rows0, 8:], before[rows0, 8:])  # zero where option 1 is not running
    assert not torch.equal(after[~rows0, 8:], before[~rows0, 8:])


@pytest.mark.parametrize("options", [False, True])
@pytest.mark.parametrize("deterministic", [False, True])
def test_rollout_forward_gives_sb3s_actions_values_and_log_probs_exactly(options, deterministic):
    """The no-autograd forward pass (plain tensor operations) against SB3's path through the distribution
    objects: the same actions, values and log-probabilities bit for bit, and the same draws from torch's
    generator, so a run's rollouts are what they were."""
    import gymnasium as gym
    import numpy as np
    from stable_baselines3.common.policies import ActorCriticPolicy

    from hirl.options.features import DemoNormalizedExtractor
    from hirl.options.policies import FoldedBCPolicy, OptionActorCriticPolicy

    obs_dim, k, act_dim = 7, 3, 2
    obs_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim + k,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
    kw = dict(net_arch={"pi": [16, 16], "vf": [16, 16]}, log_std_init=-0.7,
              features_extractor_class=DemoNormalizedExtractor, features_extractor_kwargs={"obs_dim": obs_dim})
    torch.manual_seed(0)
    policy = (OptionActorCriticPolicy(obs_space, act_space, lambda _: 1e-3, option_obs_dim=obs_dim, num_options=k,
                                      **kw) if options else FoldedBCPolicy(obs_space, act_space, lambda _: 1e-3, **kw))
    with torch.no_grad():
        policy.log_std.add_(torch.tensor([0.3, -0.2]))  # distinct per dimension
        policy.features_extractor.mean[:obs_dim] = torch.randn(obs_dim)
    codes = torch.eye(k)[torch.randint(k, (64,))]
    obs = torch.cat([3 * torch.randn(64, obs_dim), codes], 1)
    for batch in (1, 2, 64):
        torch.manual_seed(batch)
        with torch.no_grad():
            fast = policy(obs[:batch], deterministic=deterministic)
        after_fast = torch.get_rng_state()
        torch.manual_seed(batch)
        with torch.no_grad():
            slow = ActorCriticPolicy.forward(policy, obs[:batch], deterministic=deterministic)
        assert torch.equal(torch.get_rng_state(), after_fast)
        for a, b in zip(fast, slow, strict=True):
            assert a.shape == b.shape and torch.equal(a, b)
    # with autograd the forward pass is SB3's own
    torch.manual_seed(0)
    _, _, log_prob = policy(obs)
    assert log_prob.requires_grad


@pytest.mark.parametrize("floor", [0.0, 1.0])
def test_obs_std_floor_scales_a_dimension_that_varies_little_like_the_median_one(tmp_path, pm_demos, floor):
    """--obs-std-floor: the policy's normaliser divides each state dimension by its demo std floored at that
    multiple of the median demo std of the varying dimensions; at 0, by its demo std itself (floored at 1e-3)."""
    from discover_configs import default_config

    from hirl.demos import load_demos
    from hirl.options.features import DemoNormalizedExtractor
    from hirl.options.trainer import IntentionGAN

    demos = load_demos(pm_demos)
    dim = demos.obs.shape[1]
    std = torch.as_tensor(demos.obs).std(0)
    varying = std[std > 1e-3]
    assert varying.min() < 0.9 * varying.median()  # a dimension varies less than the median varying one
    # the paper's uniform intention: no E-step to run (the floor's part in it: tests/test_segmentation.py)
    gan = IntentionGAN(config=default_config(tmp_path, pm_demos, obs_std_floor=floor, prior="uniform"), demos=demos)
    extractors = [m for m in gan.learner.policy.modules() if isinstance(m, DemoNormalizedExtractor)]
    assert extractors
    want = std.clamp_min(floor * float(varying.median())).clamp_min(1e-3)
    for m in extractors:
        torch.testing.assert_close(m.std[:dim], want)
        assert torch.equal(m.std[dim:], torch.ones_like(m.std[dim:]))
