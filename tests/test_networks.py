"""The discriminator D(s,a) and the intention posterior p(i|s,a) (hirl.options.networks)."""

from __future__ import annotations

import pytest
import torch

from hirl.options.networks import Discriminator, IntentionPosterior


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
