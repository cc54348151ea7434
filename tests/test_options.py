"""Unit tests of the discovery pieces: networks, intentions, reward, relabelling, λ_I = 0 path."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from hirl.options.intention import IntentionSpace, IntentionWrapper
from hirl.options.networks import Discriminator, IntentionPosterior
from hirl.options.reward import LearnedReward


def test_intention_space_categorical_and_continuous(rng):
    cat = IntentionSpace(num_intentions=3)
    assert cat.code_dim == 3 and cat.encode(2).tolist() == [0, 0, 1]
    assert len(cat.evaluation_points()) == 3
    with pytest.raises(ValueError, match="out of range"):
        cat.encode(3)
    cont = IntentionSpace(num_intentions=0, continuous_dim=1)
    v = np.stack([cont.sample(rng) for _ in range(2000)])
    assert v.min() >= -1 and v.max() <= 1 and abs(v.mean()) < 0.05
    assert len(cont.evaluation_points()) == 11
    with pytest.raises(ValueError):
        cont.encode(1.5)
    with pytest.raises(ValueError, match="K"):
        IntentionSpace(num_intentions=0)


def test_intention_wrapper_draws_per_episode_and_can_be_fixed():
    env = IntentionWrapper(gym.make("hirl/PointMass-v0"), IntentionSpace(num_intentions=2))
    seen = set()
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        obs, info = env.reset()
        code = obs[-2:]
        np.testing.assert_array_equal(code, info["intention"])
        seen.add(int(code.argmax()))
        for _ in range(3):
            o2, *_ = env.step(np.zeros(2, np.float32))
            np.testing.assert_array_equal(o2[-2:], code)  # constant within the episode
    assert seen == {0, 1}
    obs, _ = env.reset(options={"intention": 1})
    assert obs[-2:].tolist() == [0, 1]
    assert env.observation_space.contains(obs)


def test_posterior_categorical_log_prob_is_log_softmax():
    post = IntentionPosterior(3, 2, num_intentions=4)
    s, a = torch.randn(5, 3), torch.randn(5, 2)
    code = torch.nn.functional.one_hot(torch.tensor([0, 1, 2, 3, 0]), 4).float()
    lp = post.log_prob(s, a, code)
    ref = torch.log_softmax(post(s, a), -1)[torch.arange(5), torch.tensor([0, 1, 2, 3, 0])]
    torch.testing.assert_close(lp, ref)
    # a uniform posterior pays 0 after the log K shift
    with torch.no_grad():
        post.net[-1].weight.zero_()
        post.net[-1].bias.zero_()
    torch.testing.assert_close(post.reward(s, a, code), torch.zeros(5), atol=1e-6, rtol=0)


def test_posterior_continuous_learns_a_linear_code():
    torch.manual_seed(0)
    post = IntentionPosterior(2, 1, continuous_dim=1)
    opt = torch.optim.Adam(post.parameters(), lr=3e-3)
    for _ in range(400):
        c = torch.rand(256, 1) * 2 - 1
        s = torch.randn(256, 2)
        a = 0.5 * c + 0.01 * torch.randn(256, 1)
        loss, _ = post.loss(s, a, c)
        opt.zero_grad()
        loss.backward()
        opt.step()
    c = torch.linspace(-0.9, 0.9, 7)[:, None]
    pred = post.predict(torch.zeros(7, 2), 0.5 * c)
    assert torch.allclose(pred, c, atol=0.15)


def test_discriminator_reward_forms_and_noise():
    d = Discriminator(3, 2)
    s, a = torch.randn(8, 3), torch.randn(8, 2)
    logit = d(s, a)
    torch.testing.assert_close(d.reward(s, a, "gail"), -torch.log1p(-torch.sigmoid(logit)), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(d.reward(s, a, "logd"), torch.log(torch.sigmoid(logit)), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(d.reward(s, a, "logit"), logit)
    with pytest.raises(ValueError, match="unknown reward form"):
        d.reward(s, a, "nope")
    assert not torch.allclose(d(s, a, noise_std=1.0), logit)
    loss, stats = d.loss(s, a, s + 3, a, noise_std=0.1, grad_penalty=1.0)
    assert torch.isfinite(loss) and 0 <= stats["disc/accuracy"] <= 1


def test_discriminator_learns_to_separate():
    torch.manual_seed(0)
    d = Discriminator(2, 1)
    opt = torch.optim.Adam(d.parameters(), lr=1e-2)
    for _ in range(200):
        e, g = torch.randn(128, 3) + 1, torch.randn(128, 3) - 1
        loss, st = d.loss(e[:, :2], e[:, 2:], g[:, :2], g[:, 2:])
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert st["disc/accuracy"] > 0.9


def _reward(lam):
    torch.manual_seed(0)
    d, p = Discriminator(3, 2), IntentionPosterior(3, 2, num_intentions=2)
    return LearnedReward(d, p, obs_dim=3, lambda_i=lam, form="gail", action_low=-np.ones(2),
                         action_high=np.ones(2)), d, p


def test_learned_reward_combines_terms_and_clips_actions():
    r, d, p = _reward(0.5)
    obs = torch.randn(6, 5)
    obs[:, 3:] = torch.nn.functional.one_hot(torch.arange(6) % 2, 2).float()
    act = 3 * torch.randn(6, 2)
    clipped = act.clamp(-1, 1)
    expected = d.reward(obs[:, :3], clipped, "gail") + 0.5 * p.reward(obs[:, :3], clipped, obs[:, 3:])
    torch.testing.assert_close(r(obs, act), expected)


def test_lambda_zero_is_exactly_the_discriminator_reward():
    r, d, _ = _reward(0.0)
    obs = torch.randn(6, 5)
    obs[:, 3:] = torch.nn.functional.one_hot(torch.arange(6) % 2, 2).float()
    act = torch.rand(6, 2) * 2 - 1
    torch.testing.assert_close(r(obs, act), d.reward(obs[:, :3], act, "gail"))
    assert math.isfinite(r.last_stats["reward/intention"])  # the posterior is still computed and logged
