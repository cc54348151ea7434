"""The adversary of a discover run, a part :class:`~hirl.options.trainer.IntentionGAN` holds: D(s, a) with its
annealed instance noise, the intention posterior p(i|s, a), their optimizers, the learned reward they make, and
their updates on a batch of the policy's pairs."""

from __future__ import annotations

import numpy as np
import torch

from hirl.config import DiscoverConfig
from hirl.errors import NonFiniteError
from hirl.options.intention import IntentionSpace
from hirl.options.networks import Discriminator, IntentionPosterior, draw_rows
from hirl.options.reward import LearnedReward


class Adversary:
    """D and p(i|s, a), normalised by the demo pairs, and the reward ``reward_fn`` they give the generator."""

    def __init__(self, config: DiscoverConfig, space: IntentionSpace, expert_obs: torch.Tensor,
                 expert_act: torch.Tensor, action_low: np.ndarray, action_high: np.ndarray):
        self.config = c = config
        obs_dim, act_dim = expert_obs.shape[1], expert_act.shape[1]
        self.expert_obs, self.expert_act = expert_obs, expert_act
        self.discriminator = Discriminator(obs_dim, act_dim, c.disc_hidden)
        self.posterior = IntentionPosterior(
            obs_dim, act_dim, hidden=c.posterior_hidden,
            num_intentions=space.num_intentions if space.categorical else 0, continuous_dim=space.continuous_dim)
        pairs = torch.cat([expert_obs, expert_act], 1)
        self.discriminator.norm.fit(pairs)
        self.posterior.norm.fit(pairs)
        self.disc_opt = torch.optim.Adam(self.discriminator.parameters(), lr=c.disc_lr)
        self.post_opt = torch.optim.Adam(self.posterior.parameters(), lr=c.posterior_lr)
        self.reward_fn = LearnedReward(self.discriminator, self.posterior, obs_dim=obs_dim, lambda_i=c.lambda_i,
                                       form=c.reward_form, action_low=action_low, action_high=action_high)

    def noise_std(self, step: int) -> float:
        """Instance noise: linear from noise_start to noise_end over the first noise_anneal of training."""
        c = self.config
        frac = min(1.0, step / max(1.0, c.noise_anneal * c.steps))
        return c.noise_start + frac * (c.noise_end - c.noise_start)

    def update(self, policy_obs: np.ndarray, actions: np.ndarray, step: int, rng: np.random.Generator,
               anchor: torch.Tensor | None, anchor_rows: torch.Tensor | None = None) -> dict[str, float]:
        """Train D (expert against policy pairs) and p(i|s,a) (the policy's pairs; with ``anchor``, the demo
        pairs' codes too: what each option's skill looks like where it is due) on a batch of the policy's
        data, drawing the batches from ``rng``; the mean stats. ``anchor_rows``: the demo pairs whose codes
        train it (default: all; ``--doubtful skip`` leaves the doubtful episodes' out)."""
        c = self.config
        obs_t = torch.as_tensor(policy_obs, dtype=torch.float32)
        s_all, code_all = self.reward_fn.split(obs_t)
        a_all = self.reward_fn.clip(torch.as_tensor(actions, dtype=torch.float32))
        n, n_exp = len(obs_t), len(self.expert_obs)
        noise = self.noise_std(step)
        stats: dict[str, list[float]] = {}

        def add(d: dict[str, float]) -> None:
            for k, v in d.items():
                stats.setdefault(k, []).append(v)

        for _ in range(c.disc_updates):
            gi = rng.integers(0, n, size=min(c.disc_batch, n))
            ei = rng.integers(0, n_exp, size=len(gi))
            loss, st = self.discriminator.loss(self.expert_obs[ei], self.expert_act[ei], s_all[gi], a_all[gi],
                                               noise_std=noise, grad_penalty=c.grad_penalty)
            _step(self.disc_opt, loss, "discriminator", step)
            add(st)
        for _ in range(c.posterior_updates):
            gi = rng.integers(0, n, size=min(c.disc_batch, n))
            loss, st = self.posterior.loss(s_all[gi], a_all[gi], code_all[gi])
            if anchor is not None:
                ej = draw_rows(rng, n_exp, len(gi), anchor_rows)
                e_loss, _ = self.posterior.loss(self.expert_obs[ej], self.expert_act[ej], anchor[ej])
                loss = loss + e_loss
            _step(self.post_opt, loss, "posterior", step)
            add(st)
        out = {k: float(np.mean(v)) for k, v in stats.items()}
        out["disc/noise_std"] = noise
        return out


def _step(opt: torch.optim.Optimizer, loss: torch.Tensor, what: str, step: int) -> None:
    """One optimizer step on ``loss``, refused where it is not finite (naming ``what`` and the env step)."""
    if not torch.isfinite(loss):
        raise NonFiniteError(f"{what} loss is {float(loss)} at env step {step}")
    opt.zero_grad()
    loss.backward()
    opt.step()
