"""The E-step of demos that chain skills in one trajectory (``--segment switches``): hard EM whose E-step is a
Viterbi path per demo, over option policies linear in the state and fitted in closed form
(:mod:`hirl.options.segmentation` explains why)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hirl.options.segments import Segmentation, episode_bounds, viterbi


@dataclass(frozen=True)
class _LinearFit:
    weights: np.ndarray | None
    """(D + 1, C) least-squares weights of the continuous dimensions (None: the option has no pairs)."""
    sigma: np.ndarray
    """(C,) residual std of each continuous dimension."""
    binary: list[Any]
    """Per two-valued dimension: a fitted logistic regression, or the probability of its high value."""


class LinearOptions:
    """Option policies linear in the standardised state, fitted in closed form: least squares with a Gaussian
    residual per continuous action dimension, logistic regression for a dimension that takes two values only.
    A dimension that takes one value says nothing about the option and is left out. ``two_valued=False``
    models two-valued dimensions as Gaussian too (what that choice does: ``benchmarks/estep_symmetry.py``)."""

    def __init__(self, obs: np.ndarray, actions: np.ndarray, *, ridge: float = 1e-3, two_valued: bool = True):
        self.x = (obs - obs.mean(0)) / (obs.std(0) + 1e-3)
        self.x1 = np.hstack([self.x, np.ones((len(self.x), 1))])
        a = np.asarray(actions, np.float64)
        values = [np.unique(a[:, j]) for j in range(a.shape[1])]
        self.binary_dims = [j for j, v in enumerate(values) if len(v) == 2 and two_valued]
        self.continuous_dims = [j for j, v in enumerate(values) if len(v) >= 2 and j not in self.binary_dims]
        self.ac = a[:, self.continuous_dims]
        self.high = np.stack([a[:, j] == values[j][1] for j in self.binary_dims], 1) if self.binary_dims else \
            np.zeros((len(a), 0), bool)
        self.sigma_floor = 1e-3 * self.ac.std(0) + 1e-6
        self.ridge = float(ridge)

    def fit(self, idx: np.ndarray) -> _LinearFit:
        from sklearn.linear_model import LogisticRegression

        if len(idx) == 0:
            return _LinearFit(None, np.ones(self.ac.shape[1]), [])
        x1, ac = self.x1[idx], self.ac[idx]
        w = np.linalg.solve(x1.T @ x1 + self.ridge * np.eye(x1.shape[1]), x1.T @ ac)
        sigma = np.maximum(np.sqrt(((ac - x1 @ w) ** 2).mean(0)), self.sigma_floor)
        binary: list[Any] = []
        for b in range(self.high.shape[1]):
            y = self.high[idx, b]
            if y.all() or not y.any():  # one value throughout: the Krichevsky-Trofimov estimate of its rate
                binary.append((float(y.sum()) + 0.5) / (len(y) + 1.0))
            else:
                binary.append(LogisticRegression(max_iter=500).fit(self.x[idx], y))
        return _LinearFit(w, sigma, binary)

    def log_likelihood(self, fit: _LinearFit) -> np.ndarray:
        """(N,) log pi(a|s) of every pair under one option's fit (-inf everywhere for an empty option)."""
        if fit.weights is None:
            return np.full(len(self.x), -np.inf)
        z = (self.ac - self.x1 @ fit.weights) / fit.sigma
        ll = (-0.5 * z**2 - np.log(fit.sigma) - 0.5 * np.log(2 * np.pi)).sum(1)
        for b, m in enumerate(fit.binary):
            p = np.full(len(self.x), m) if isinstance(m, float) else m.predict_proba(self.x)[:, 1]
            p = np.clip(p, 1e-9, 1 - 1e-9)
            ll += np.log(np.where(self.high[:, b], p, 1.0 - p))
        return ll


class ChainEStep:
    """Hard EM with a Viterbi path per demo, over closed-form linear options (see the module docstring)."""

    def __init__(self, obs: np.ndarray, actions: np.ndarray, episode: np.ndarray, k: int, *, seed: int = 0,
                 switch_cost: float = 20.0, max_iterations: int = 30, restarts: int = 12, two_valued: bool = True):
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.k, self.seed, self.switch_cost = int(k), int(seed), float(switch_cost)
        self.max_iterations, self.restarts = int(max_iterations), int(restarts)
        self.bounds = episode_bounds(np.asarray(episode))
        self.options = LinearOptions(obs, actions, two_valued=two_valued)
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xE57]))

    def cut_labels(self, fractions: Sequence[float] | np.ndarray) -> np.ndarray:
        """Every demo cut into K consecutive parts at the same ``fractions`` (K - 1 of them, in (0, 1)) of its
        length."""
        edges = np.sort(np.asarray(fractions, np.float64))
        labels = np.empty(len(self.options.x), np.int64)
        for s, e in self.bounds:
            labels[s:e] = np.searchsorted(edges, (np.arange(e - s) + 0.5) / (e - s))
        return labels

    def equal_parts(self) -> np.ndarray:
        return self.cut_labels(np.arange(1, self.k) / self.k)

    def random_cuts(self) -> list[np.ndarray]:
        """``restarts`` labellings cut at random points, stratified: over the restarts, each of the K - 1 cut
        points falls once in each of ``restarts`` equal slices of (0, 1) (a Latin hypercube)."""
        r = self.restarts
        if r == 0 or self.k == 1:
            return []
        slots = np.stack([self.rng.permutation(r) for _ in range(self.k - 1)], 1)  # (r, K - 1)
        fractions = (slots + self.rng.uniform(size=slots.shape)) / r
        return [self.cut_labels(np.clip(f, 0.02, 0.98)) for f in fractions]

    def pair_log_likelihood(self, labels: np.ndarray) -> np.ndarray:
        """(N, K) log pi_k(a|s) of every pair under every option fitted to the pairs ``labels`` give it."""
        return np.stack([self.options.log_likelihood(self.options.fit(np.flatnonzero(labels == j)))
                         for j in range(self.k)], 1)

    def assign(self, ll: np.ndarray) -> np.ndarray:
        labels = np.empty(len(ll), np.int64)
        for s, e in self.bounds:
            labels[s:e] = viterbi(ll[s:e], self.switch_cost)
        return labels

    def objective(self, labels: np.ndarray) -> tuple[float, float]:
        """(Viterbi objective, log-likelihood) of ``labels`` under the options fitted to them: the objective
        is the log-likelihood less ``switch_cost`` per switch inside a demo."""
        ll = self.pair_log_likelihood(labels)
        total = float(ll[np.arange(len(labels)), labels].sum())
        switches = sum(int((np.diff(labels[s:e]) != 0).sum()) for s, e in self.bounds)
        return total - self.switch_cost * switches, total

    def refine(self, labels: np.ndarray) -> tuple[np.ndarray, int]:
        """Hard EM from ``labels`` until no pair changes (or ``max_iterations``)."""
        it = 0
        for it in range(1, self.max_iterations + 1):  # noqa: B007 (the count is returned)
            new = self.assign(self.pair_log_likelihood(labels))
            changed = int((new != labels).sum())
            labels = new
            if changed == 0:
                break
        return labels, it

    def run(self) -> Segmentation:
        starts = [self.equal_parts(), *self.random_cuts()]
        best: tuple[float, float, np.ndarray, int] | None = None
        scores: list[float] = []
        for init in starts:
            labels, iters = self.refine(init)
            obj, total = self.objective(labels)
            scores.append(obj)
            if best is None or obj > best[0]:
                best = (obj, total, labels, iters)
        assert best is not None
        return Segmentation(labels=best[2], log_likelihood=best[1], iterations=best[3], restart_scores=scores)
