"""The two small networks of the intention GAN: the discriminator D(s,a) and the posterior p(i|s,a).

Both see the environment's state and the action only -- never the intention's place in the policy's
observation -- and both normalise their inputs with fixed statistics of the demonstrations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from hirl.options.features import demo_std

REWARD_FORMS = ("gail", "logd", "logit")


def mlp(inp: int, hidden: Sequence[int], out: int, activation: type[nn.Module] = nn.Tanh) -> nn.Sequential:
    layers: list[nn.Module] = []
    last = inp
    for h in hidden:
        layers += [nn.Linear(last, h), activation()]
        last = h
    layers.append(nn.Linear(last, out))
    return nn.Sequential(*layers)


def obs_noise_scale(obs: torch.Tensor | np.ndarray, scale: float, floor: float = 0.0) -> torch.Tensor | None:
    """The std of ``--bc-obs-noise``'s noise per state dimension: ``scale`` times the dimension's std over the demo
    states ``obs`` (:func:`~hirl.options.features.demo_std` with ``floor``, the policy's normaliser's); None
    where ``scale`` is 0."""
    if scale <= 0:
        return None
    return scale * demo_std(torch.as_tensor(obs, dtype=torch.float32), floor)


def noisy(obs: torch.Tensor, std: torch.Tensor | None, rng: np.random.Generator) -> torch.Tensor:
    """``obs`` plus Gaussian noise of ``std`` per dimension, drawn from ``rng`` (``obs`` itself where ``std`` is None:
    no draw, so a run without the noise draws what it drew before the setting existed)."""
    if std is None:
        return obs
    return obs + std * torch.as_tensor(rng.standard_normal(obs.shape), dtype=obs.dtype)


def draw_rows(rng: np.random.Generator, n: int, size: int, rows: torch.Tensor | None = None) -> torch.Tensor:
    """``size`` row indices drawn from ``rng`` among ``n`` rows, or among ``rows`` only where given (``--doubtful
    skip``: the demo pairs whose labels train); the same draws as ``rng.integers(0, n, size)`` without ``rows``."""
    if rows is None:
        return torch.as_tensor(rng.integers(0, n, size=size))
    return rows[torch.as_tensor(rng.integers(0, len(rows), size=size))]


class InputNormalizer(nn.Module):
    """Fixed affine normalisation ``(x - mean) / std`` with statistics from the expert pairs."""

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, x: torch.Tensor) -> None:
        self.mean.copy_(x.mean(0))
        self.std.copy_(demo_std(x))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


class Discriminator(nn.Module):
    """D(s,a): the logit that a state-action pair came from the expert (label 1) not the policy (0).

    ``noise_std`` is the Gaussian instance noise (in normalised units) added to both expert and policy
    inputs while D trains; rewards are computed on clean inputs.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (64, 64)):
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.norm = InputNormalizer(obs_dim + act_dim)
        self.net = mlp(obs_dim + act_dim, hidden, 1)

    def forward(self, obs: torch.Tensor, act: torch.Tensor, noise_std: float = 0.0) -> torch.Tensor:
        x = self.norm(torch.cat([obs, act], dim=-1))
        if noise_std > 0:
            x = x + noise_std * torch.randn_like(x)
        return self.net(x).squeeze(-1)

    def loss(self, exp_obs, exp_act, gen_obs, gen_act, noise_std: float = 0.0,
             grad_penalty: float = 0.0) -> tuple[torch.Tensor, dict[str, float]]:
        """Binary cross-entropy (expert = 1), optional gradient penalty; returns the loss and stats."""
        le = self(exp_obs, exp_act, noise_std)
        lg = self(gen_obs, gen_act, noise_std)
        loss = F.binary_cross_entropy_with_logits(le, torch.ones_like(le)) + F.binary_cross_entropy_with_logits(
            lg, torch.zeros_like(lg))
        if grad_penalty > 0:
            n = min(len(exp_obs), len(gen_obs))
            alpha = torch.rand(n, 1)
            xe = self.norm(torch.cat([exp_obs[:n], exp_act[:n]], -1))
            xg = self.norm(torch.cat([gen_obs[:n], gen_act[:n]], -1))
            xi = (alpha * xe + (1 - alpha) * xg).requires_grad_(True)
            (grad,) = torch.autograd.grad(self.net(xi).sum(), xi, create_graph=True)
            loss = loss + grad_penalty * (grad.norm(dim=-1) - 1).pow(2).mean()
        with torch.no_grad():
            stats = {
                "disc/loss": float(loss),
                "disc/acc_expert": float((le > 0).float().mean()),
                "disc/acc_policy": float((lg < 0).float().mean()),
            }
            stats["disc/accuracy"] = 0.5 * (stats["disc/acc_expert"] + stats["disc/acc_policy"])
        return loss, stats

    @torch.no_grad()
    def reward(self, obs: torch.Tensor, act: torch.Tensor, form: str = "gail") -> torch.Tensor:
        """The GAIL reward of each pair: ``gail`` -log(1-D), ``logd`` log D, ``logit`` log D - log(1-D)."""
        logit = self(obs, act)
        if form == "gail":
            return F.softplus(logit)
        if form == "logd":
            return -F.softplus(-logit)
        if form == "logit":
            return logit
        raise ValueError(f"unknown reward form {form!r}; choose one of {REWARD_FORMS}")


class IntentionPosterior(nn.Module):
    """p(i | s, a): which intention produced a pair.

    Categorical intentions (``num_intentions = K``): a softmax over K. Continuous intentions
    (``continuous_dim = d``, uniform on ``[-1, 1]^d``): a Gaussian with a learned mean and a learned,
    clamped log standard deviation.
    """

    def __init__(self, obs_dim: int, act_dim: int, *, num_intentions: int = 0, continuous_dim: int = 0,
                 hidden: Sequence[int] = (64, 64)):
        super().__init__()
        if (num_intentions > 0) == (continuous_dim > 0):
            raise ValueError("give exactly one of num_intentions (categorical) or continuous_dim (continuous)")
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.num_intentions, self.continuous_dim = num_intentions, continuous_dim
        self.norm = InputNormalizer(obs_dim + act_dim)
        out = num_intentions if num_intentions > 0 else 2 * continuous_dim
        self.net = mlp(obs_dim + act_dim, hidden, out)

    @property
    def categorical(self) -> bool:
        return self.num_intentions > 0

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm(torch.cat([obs, act], dim=-1)))

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor, code: torch.Tensor) -> torch.Tensor:
        """log p(i|s,a) for intentions given as the policy sees them (one-hot, or values in [-1,1])."""
        out = self(obs, act)
        if self.categorical:
            return (F.log_softmax(out, -1) * code).sum(-1)
        mean, log_std = out.chunk(2, dim=-1)
        log_std = log_std.clamp(-3.0, 0.5)
        z = (code - torch.tanh(mean)) / log_std.exp()
        return (-0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)

    def loss(self, obs, act, code) -> tuple[torch.Tensor, dict[str, float]]:
        lp = self.log_prob(obs, act, code)
        loss = -lp.mean()
        stats = {"posterior/loss": float(loss.detach())}
        if self.categorical:
            with torch.no_grad():
                stats["posterior/accuracy"] = float((self(obs, act).argmax(-1) == code.argmax(-1)).float().mean())
        return loss, stats

    def fit_labels(self, opt: torch.optim.Optimizer, obs: torch.Tensor, act: torch.Tensor, code: torch.Tensor, *,
                   steps: int, batch: int, rng: np.random.Generator, rows: torch.Tensor | None = None
                   ) -> dict[str, float]:
        """Fit to a labelling of the pairs (``code``: each pair's intention code): ``steps`` steps of ``opt`` on
        minibatches of ``batch`` drawn from ``rng`` (from ``rows`` only, if given); the last step's stats."""
        stats: dict[str, float] = {}
        n = len(code) if rows is None else len(rows)
        for _ in range(steps):
            idx = draw_rows(rng, len(code), min(batch, n), rows)
            loss, stats = self.loss(obs[idx], act[idx], code[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        return stats

    @torch.no_grad()
    def predict(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Most likely intention: an index (categorical) or the posterior mean (continuous)."""
        out = self(obs, act)
        if self.categorical:
            return out.argmax(-1)
        return torch.tanh(out.chunk(2, dim=-1)[0])

    @torch.no_grad()
    def reward(self, obs: torch.Tensor, act: torch.Tensor, code: torch.Tensor) -> torch.Tensor:
        """log p(i|s,a), shifted by log K (categorical) or log 2^d (continuous) so a uniform guess pays 0."""
        shift = math.log(self.num_intentions) if self.categorical else self.continuous_dim * math.log(2.0)
        return self.log_prob(obs, act, code) + shift
