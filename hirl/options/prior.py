"""The state-dependent intention prior g(i|s): where each option starts, and where it ends.

A small classifier of the env state fitted to the E-step's labels of the demo pairs
(:mod:`hirl.options.segmentation`). At a reset the intention is drawn from g(.|s_0); while an option runs,
it ends where g(i|s) falls below ``termination`` (the state has left the region its demos cover) and the
next one is drawn from g(.|s). Where the state tells nothing about the intention (Reacher's start: the
asked target is not in the state) g stays near uniform there and the draw is the paper's p(i).

Fitting holds out a fifth of the demo episodes and keeps the weights of the best held-out loss, so g is as
sharp as the data supports and no sharper. The rollout envs evaluate g in numpy (:class:`PriorFn`): a
forward pass per env step costs microseconds and pickles into subprocess envs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from hirl.options.networks import InputNormalizer, mlp
from hirl.options.segmentation import episode_bounds


class IntentionPrior(nn.Module):
    """g(i|s): logits over K intentions from the env state (inputs normalised with demo statistics)."""

    def __init__(self, obs_dim: int, num_intentions: int, hidden: Sequence[int] = (64, 64)):
        super().__init__()
        self.obs_dim, self.num_intentions, self.hidden = int(obs_dim), int(num_intentions), tuple(hidden)
        self.norm = InputNormalizer(obs_dim)
        self.net = mlp(obs_dim, hidden, num_intentions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm(obs))

    @torch.no_grad()
    def probs(self, obs: np.ndarray | torch.Tensor) -> np.ndarray:
        return torch.softmax(self(torch.as_tensor(obs, dtype=torch.float32)), -1).numpy()

    def fit(self, obs: np.ndarray, labels: np.ndarray, episode: np.ndarray, *, seed: int = 0, steps: int = 2000,
            batch: int = 256, lr: float = 1e-3, weight_decay: float = 1e-4) -> dict[str, float]:
        """Fit to ``labels`` of the pairs ``obs``; a fifth of the episodes is held out to pick the best weights.
        Returns the held-out loss and accuracy and the mean entropy of g at the episodes' first states."""
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x9F10]))
        x = torch.as_tensor(obs, dtype=torch.float32)
        y = torch.as_tensor(labels, dtype=torch.long)
        self.norm.fit(x)
        eps = np.unique(episode)
        held = set(rng.choice(eps, size=max(1, len(eps) // 5), replace=False).tolist()) if len(eps) > 1 else set()
        is_val = np.isin(episode, list(held))
        tr, va = np.flatnonzero(~is_val), np.flatnonzero(is_val)
        if len(va) == 0:
            va = tr
        # foreach: Adam's update as a few batched operations over the parameters, the same numbers as its
        # default loop over them in fewer calls
        opt = torch.optim.Adam(self.net.parameters(), lr=lr, weight_decay=weight_decay, foreach=True)
        best = (math.inf, {k: v.clone() for k, v in self.state_dict().items()})
        draws = torch.as_tensor(self._draws(rng, tr, steps, min(batch, len(tr))))
        for step in range(steps):
            b = draws[step]
            loss = F.cross_entropy(self(x[b]), y[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            if step % 50 == 49 or step == steps - 1:
                with torch.no_grad():
                    val = float(F.cross_entropy(self(x[va]), y[va]))
                if val < best[0]:
                    best = (val, {k: v.clone() for k, v in self.state_dict().items()})
        self.load_state_dict(best[1])
        with torch.no_grad():
            acc = float((self(x[va]).argmax(-1) == y[va]).float().mean())
        first = [s for s, _ in episode_bounds(episode)]
        p = self.probs(obs[first])
        entropy = float(-(p * np.log(np.clip(p, 1e-12, 1.0))).sum(-1).mean())
        return {"prior/heldout_loss": best[0], "prior/heldout_accuracy": acc, "prior/start_entropy": entropy,
                "prior/log_k": math.log(self.num_intentions)}

    @staticmethod
    def _draws(rng: np.random.Generator, pool: np.ndarray, steps: int, size: int) -> np.ndarray:
        """(steps, size) minibatches of ``pool``: those of ``steps`` calls of ``rng.choice(pool, size)``, drawn
        at once (the same stream, tested)."""
        return rng.choice(pool, size=(steps, size))

    def spec(self) -> dict[str, Any]:
        return {"obs_dim": self.obs_dim, "num_intentions": self.num_intentions, "hidden": list(self.hidden)}

    def numpy_fn(self) -> PriorFn:
        return PriorFn.from_module(self)


class PriorFn:
    """g(i|s) in numpy, for the rollout envs: the same function as an :class:`IntentionPrior`, no torch."""

    def __init__(self, mean: np.ndarray, std: np.ndarray, layers: list[tuple[np.ndarray, np.ndarray]]):
        self.mean, self.std, self.layers = mean, std, layers

    @classmethod
    def from_module(cls, prior: IntentionPrior) -> PriorFn:
        linears = [m for m in prior.net if isinstance(m, nn.Linear)]
        layers = [(m.weight.detach().numpy().T.astype(np.float64).copy(), m.bias.detach().numpy().astype(np.float64)
                   .copy()) for m in linears]
        return cls(prior.norm.mean.numpy().astype(np.float64).copy(), prior.norm.std.numpy().astype(np.float64).copy(),
                   layers)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        h = (np.asarray(obs, np.float64) - self.mean) / self.std
        for i, (w, b) in enumerate(self.layers):
            h = h @ w + b
            if i < len(self.layers) - 1:
                h = np.tanh(h)
        h = h - h.max(-1, keepdims=True)
        e = np.exp(h)
        return e / e.sum(-1, keepdims=True)
