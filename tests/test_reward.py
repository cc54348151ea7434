"""The learned reward D-reward + λ_I log p(i|s,a) (hirl.options.reward); λ_I = 0 is exactly the GAIL reward."""

from __future__ import annotations

import math

import numpy as np
import torch

from hirl.options.networks import Discriminator, IntentionPosterior
from hirl.options.reward import LearnedReward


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
