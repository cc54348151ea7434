"""The generator's reward: log D(s,a) (in a chosen GAIL form) + lambda_I * log p(i|s,a).

It is the only reward discovery learns from. The env's never reaches the learner: the training envs pay 0
(:class:`~hirl.options.imitation.ImitationGate`), and hirl's callback stops a run whose envs paid anything
else. :class:`LearnedReward` computes the reward of a batch of *policy observations* (``[s, code(i)]``) and
actions; the learners get it by relabelling:

- on-policy (PPO/TRPO): :func:`relabel_rollout` adds it to a finished rollout buffer's rewards, which hold
  nothing but SB3's own time-limit bootstrap terms (gamma V(s_T) where an episode was truncated), and
  recomputes returns and advantages;
- off-policy (SAC): :class:`RelabelingReplayBuffer` replaces the rewards of every sampled batch by those of
  the current D and posterior.

lambda_I = 0 runs exactly the same code: the posterior still trains and is monitored, its term is
multiplied by 0.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.buffers import ReplayBuffer, RolloutBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from hirl.errors import HirlError, NonFiniteError
from hirl.options.networks import Discriminator, IntentionPosterior


class LearnedReward:
    """r(s, i, a) = D-reward(s, a) + lambda_I * [log p(i|s,a) + log K]."""

    def __init__(self, discriminator: Discriminator, posterior: IntentionPosterior, *, obs_dim: int,
                 lambda_i: float, form: str, action_low: np.ndarray, action_high: np.ndarray):
        self.discriminator = discriminator
        self.posterior = posterior
        self.obs_dim = obs_dim
        self.lambda_i = float(lambda_i)
        self.form = form
        self.low = torch.as_tensor(action_low, dtype=torch.float32)
        self.high = torch.as_tensor(action_high, dtype=torch.float32)
        self.last_stats: dict[str, float] = {}

    def split(self, policy_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Policy observation -> (env state s, intention code)."""
        return policy_obs[..., : self.obs_dim], policy_obs[..., self.obs_dim :]

    def clip(self, actions: torch.Tensor) -> torch.Tensor:
        """The action the env executed (learners store unclipped Gaussian samples)."""
        return torch.max(torch.min(actions, self.high), self.low)

    @torch.no_grad()
    def __call__(self, policy_obs: torch.Tensor, actions: torch.Tensor,
                 disc_weight: torch.Tensor | None = None) -> torch.Tensor:
        """The reward of each row; ``disc_weight`` (0/1 per row) switches the discriminator's term off where
        an option acts outside its prior's region (the demos show no such pairs to match)."""
        s, code = self.split(policy_obs.float())
        a = self.clip(actions.float())
        r_d = self.discriminator.reward(s, a, self.form)
        if disc_weight is not None:
            r_d = r_d * disc_weight
        r_i = self.posterior.reward(s, a, code)
        reward = r_d + self.lambda_i * r_i
        if not torch.isfinite(reward).all():
            part = "discriminator" if not torch.isfinite(r_d).all() else "posterior"
            raise NonFiniteError(f"non-finite learned reward from the {part}")
        self.last_stats = {"reward/disc": float(r_d.mean()), "reward/intention": float(r_i.mean()),
                           "reward/total": float(reward.mean())}
        return reward


def relabel_rollout(buffer: RolloutBuffer, reward_fn: LearnedReward, last_values: torch.Tensor,
                    dones: np.ndarray, off_prior: np.ndarray | None = None) -> None:
    """Add the learned reward to a full rollout buffer (whose rewards are SB3's time-limit bootstrap terms only:
    the envs paid 0) and recompute returns and advantages (``off_prior``: a (steps, envs) mask of the steps
    where D's term is off)."""
    obs = torch.as_tensor(buffer.observations.reshape(-1, buffer.observations.shape[-1]))
    act = torch.as_tensor(buffer.actions.reshape(-1, buffer.actions.shape[-1]))
    if off_prior is None:
        learned = reward_fn(obs, act).numpy().reshape(buffer.rewards.shape)
    else:
        weight = torch.as_tensor(1.0 - off_prior.reshape(-1), dtype=torch.float32)
        learned = reward_fn(obs, act, weight).numpy().reshape(buffer.rewards.shape)
    buffer.rewards = buffer.rewards + learned.astype(buffer.rewards.dtype)
    buffer.compute_returns_and_advantage(last_values=last_values, dones=dones)


class RelabelingReplayBuffer(ReplayBuffer):
    """A replay buffer whose sampled rewards come from a reward function of (obs, action) at sample time.

    ``reward_fn`` is attached after construction (``buffer.reward_fn = ...``); a sample before that is an
    error (the stored rewards are never handed out).
    """

    reward_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None

    def _get_samples(self, batch_inds: np.ndarray, env: Any = None) -> ReplayBufferSamples:
        samples = super()._get_samples(batch_inds, env)
        if self.reward_fn is None:
            raise HirlError("RelabelingReplayBuffer sampled before its reward_fn was attached")
        reward = self.reward_fn(samples.observations, samples.actions).reshape(-1, 1)
        return ReplayBufferSamples(samples.observations, samples.actions, samples.next_observations,
                                   samples.dones, reward.to(samples.rewards.dtype))

    def recent(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` random (obs, action) rows from the most recent ``4 n`` transitions (all envs)."""
        size = self.buffer_size if self.full else self.pos
        window = min(size, 4 * n)
        ends = (self.pos - 1 - rng.integers(0, window, size=n)) % self.buffer_size
        env_idx = rng.integers(0, self.n_envs, size=n)
        return self.observations[ends, env_idx], self.actions[ends, env_idx]
