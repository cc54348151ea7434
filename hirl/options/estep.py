"""The E-step of demos that each hold one skill (``--segment episodes``): hard EM over the episodes with one
small Gaussian BC policy per intention, from k-means starts (:mod:`hirl.options.estep_starts`) picked by their
held-out score (:mod:`hirl.options.estep_score`), and the merge of the intentions that are one skill, by the rule
of :mod:`hirl.options.merge` (:mod:`hirl.options.segmentation` explains each part)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hirl.options.estep_score import PICK_OUTLIERS, held_half, heldout_score, with_outliers
from hirl.options.estep_starts import STARTS, kmeans_start, partition, random_start, spread
from hirl.options.features import median_std_floor
from hirl.options.merge import (
    MERGE_APART,
    MERGE_MIN_HALF,
    MERGE_SURE,
    complete_linkage,
    merge_costs,
    merge_overlaps,
)
from hirl.options.segments import Segmentation, episode_bounds


class _Tanh(torch.autograd.Function):
    """tanh(x) as 2 sigmoid(2x) - 1, its gradient from its output as tanh's is: the same function to float32's
    rounding, at a fraction of the cost on a CPU where torch's tanh kernel is not vectorised and its sigmoid is
    (``python benchmarks/estep_speed.py``)."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        y = torch.sigmoid(x * 2).mul_(2).sub_(1)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return grad * (1 - y * y)


def tanh(x: torch.Tensor) -> torch.Tensor:
    """The activation of the E-step's policies (:class:`_Tanh`)."""
    return _Tanh.apply(x)  # type: ignore[no-any-return]


class _OptionBC(nn.Module):
    """pi_k(a|s): a Gaussian with an MLP mean and a learned state-independent log std, one per intention."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int):
        super().__init__()
        self.net: nn.Module = (nn.Linear(obs_dim, act_dim) if hidden == 0 else nn.Sequential(
            nn.Linear(obs_dim, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, act_dim)))
        self.log_std = nn.Parameter(torch.full((act_dim,), -1.0))

    def log_prob(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return _gaussian_log_prob(a, self.net(x), self.log_std)


class _OptionBCs(nn.Module):
    """K :class:`_OptionBC` policies held as one stack: each layer's weights and biases, and the log stds, one
    (K, ...) tensor each, so a batched fit steps 7 tensors, not 7 K. Model ``j`` computes what its own
    :class:`_OptionBC` computes, on the same numbers (its tanh, :func:`tanh`, to float32's rounding)."""

    def __init__(self, models: Sequence[_OptionBC]):
        super().__init__()
        layers = [_linears(m) for m in models]
        self.weights = nn.ParameterList([nn.Parameter(torch.stack([ls[d].weight.detach() for ls in layers]))
                                         for d in range(len(layers[0]))])
        self.biases = nn.ParameterList([nn.Parameter(torch.stack([ls[d].bias.detach() for ls in layers]))
                                        for d in range(len(layers[0]))])
        self.log_std = nn.Parameter(torch.stack([m.log_std.detach() for m in models]))

    @classmethod
    def new(cls, k: int, obs_dim: int, act_dim: int, hidden: int) -> _OptionBCs:
        """K fresh policies, initialised one after the other as K :class:`_OptionBC` are."""
        return cls([_OptionBC(obs_dim, act_dim, hidden) for _ in range(k)])

    def __len__(self) -> int:
        return len(self.log_std)

    def log_prob(self, j: int, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """log pi_j(a|s) of model ``j``."""
        h = x
        for d, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = F.linear(h, w[j], b[j])
            if d < len(self.weights) - 1:
                h = tanh(h)
        return _gaussian_log_prob(a, h, self.log_std[j])

def _gaussian_log_prob(a: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log N(a; mean, exp(log_std)^2) summed over the action dimensions, without the constant."""
    z = (a - mean) / log_std.exp()
    return (-0.5 * z.pow(2) - log_std).sum(-1)


__all__ = ["PICK_OUTLIERS", "STARTS", "EStep"]


def _standardised(v: np.ndarray, eps: float, floor: float) -> np.ndarray:
    """``v``'s columns less their means, over their stds plus ``eps``, each std floored at
    :func:`~hirl.options.features.median_std_floor` with ``floor``."""
    std = v.std(0)
    return (v - v.mean(0)) / np.maximum(std + eps, median_std_floor(std, floor))


class EStep:
    """Hard EM over the demos' episodes, one intention per episode (module docstring); ``merge_floor``: the
    intentions asked for (:func:`complete_linkage`; default ``k // 2``, a run's 2 K start)."""

    def __init__(self, obs: np.ndarray, actions: np.ndarray, episode: np.ndarray, k: int, *, seed: int = 0,
                 hidden: int = 64, fit_steps: int = 300, batch: int = 256, max_iterations: int = 15,
                 restarts: int = 0, merge_threshold: float = 0.0, merge_apart: float = MERGE_APART,
                 merge_floor: int | None = None, starts: Sequence[str] = STARTS, merge_overlap: bool = True,
                 obs_std_floor: float = 0.0):
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        if not starts or set(starts) - set(STARTS):
            raise ValueError(f"starts must be one or more of {', '.join(STARTS)}, got {list(starts)}")
        self.k, self.seed = int(k), int(seed)
        self.starts = tuple(starts)
        self.hidden, self.fit_steps, self.batch = int(hidden), int(fit_steps), int(batch)
        self.max_iterations, self.restarts = int(max_iterations), int(restarts)
        self.merge_threshold = float(merge_threshold)
        self.merge_apart = float(merge_apart)
        self.merge_overlap = bool(merge_overlap)
        self.merge_floor = max(1, self.k // 2) if merge_floor is None else int(merge_floor)
        self.bounds = episode_bounds(np.asarray(episode))
        # --obs-std-floor: no standardised dimension larger than the typical one (features.median_std_floor), in
        # the BC policies' inputs and in the k-means starts' summaries
        self.x = torch.as_tensor(_standardised(obs, 1e-3, obs_std_floor), dtype=torch.float32)
        self.a = torch.as_tensor(actions, dtype=torch.float32)
        span = np.ptp(np.asarray(actions, np.float64), axis=0)
        self.log_uniform = float(-np.log(np.maximum(span, 1e-6)).sum())  # a uniform over the demos' actions
        z = np.concatenate([obs, actions], 1).astype(np.float64)
        self.z = _standardised(z, 1e-6, obs_std_floor)
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xE57]))

    # -- initial labellings (hirl.options.estep_starts) --------------------------------------------------------
    def kmeans_labels(self, start: str = "whole") -> np.ndarray:
        """Every pair labelled with its episode's k-means cluster (:func:`~hirl.options.estep_starts.kmeans_start`)."""
        return spread(kmeans_start(self.z, self.bounds, self.k, self.seed, start), self.bounds, len(self.x))

    def random_labels(self) -> np.ndarray:
        return spread(random_start(self.rng, self.bounds, self.k), self.bounds, len(self.x))

    def partition(self, labels: np.ndarray) -> tuple[int, ...]:
        return partition(labels, self.bounds)

    # -- M-step and E-step ---------------------------------------------------------------------------------------
    def _new_models(self, k: int | None = None) -> _OptionBCs:
        return _OptionBCs.new(self.k if k is None else k, self.x.shape[1], self.a.shape[1], self.hidden)

    def fit(self, models: _OptionBCs, opt: torch.optim.Optimizer, labels: np.ndarray) -> None:
        """``fit_steps`` Adam steps of each intention's BC policy on the pairs labelled with it."""
        self._fit_many(models, opt, [np.flatnonzero(labels == j) for j in range(len(models))])

    @staticmethod
    def _optimizer(models: _OptionBCs) -> torch.optim.Optimizer:
        """One Adam over the stacked parameters: the same steps as one Adam per model (Adam works element by
        element; the models of a fit step together, and a model that never gets pairs gets zero gradients, which
        leave its parameters as they are); fused, one kernel for all of them."""
        return torch.optim.Adam(models.parameters(), lr=1e-3, fused=True)

    @torch.no_grad()
    def pair_log_likelihood(self, models: _OptionBCs) -> np.ndarray:
        """(N, K) log pi_k(a|s) of every demo pair under every intention's BC policy."""
        return torch.stack([models.log_prob(j, self.x, self.a) for j in range(len(models))], 1).numpy()

    def assign(self, ll: np.ndarray) -> np.ndarray:
        """The E-step: the intention whose policy explains each episode best."""
        labels = np.empty(len(ll), np.int64)
        for s, e in self.bounds:
            labels[s:e] = int(ll[s:e].sum(0).argmax())
        return labels

    def refine(self, labels: np.ndarray) -> tuple[np.ndarray, int]:
        """Hard EM from ``labels`` until no pair changes (or ``max_iterations``)."""
        models = self._new_models()
        opt = self._optimizer(models)
        it = 0
        for it in range(1, self.max_iterations + 1):  # noqa: B007 (the count is returned)
            self.fit(models, opt, labels)
            new = self.assign(self.pair_log_likelihood(models))
            if len(np.unique(new)) < min(self.k, len(self.bounds)):
                new = self._reseed_empty(new, self.pair_log_likelihood(models))
            changed = int((new != labels).sum())
            labels = new
            if changed == 0:
                break
        return labels, it

    def _reseed_empty(self, labels: np.ndarray, ll: np.ndarray) -> np.ndarray:
        """Give an intention that lost every episode the episodes its rival explains worst (hard EM's collapse)."""
        labels = labels.copy()
        for j in range(self.k):
            if (labels == j).any():
                continue
            ep_ll = np.array([ll[s:e, labels[s]].mean() for s, e in self.bounds])
            big = np.bincount(labels, minlength=self.k).argmax()
            cand = [i for i, (s, _) in enumerate(self.bounds) if labels[s] == big]
            worst = sorted(cand, key=lambda i: ep_ll[i])[: max(1, len(cand) // (self.k + 1))]
            for i in worst:
                s, e = self.bounds[i]
                labels[s:e] = j
        return labels

    def held_half(self, labels: np.ndarray) -> np.ndarray:
        return held_half(labels, self.bounds)

    def fit_kept_halves(self, labels: np.ndarray, held: np.ndarray, ids: Sequence[int]) -> _OptionBCs:
        """Fresh policies, one per intention of ``ids``, each fitted (3 x ``fit_steps`` Adam steps, the same
        budget for every labelling) on its pairs outside ``held``."""
        models = self._new_models(len(ids))
        opt = self._optimizer(models)
        for _ in range(3):
            self._fit_many(models, opt, [np.flatnonzero(~held & (labels == j)) for j in ids])
        return models

    def score(self, labels: np.ndarray) -> float:
        """The labelling's held-out score (:func:`~hirl.options.estep_score.heldout_score`): each intention's
        policy fitted afresh on one half of its episodes, the same budget for every labelling, scored on the
        other half (in-sample, a policy fits two skills' episodes nearly as well as one skill's: it learns each
        episode's way from its first states)."""
        held = self.held_half(labels)
        models = self.fit_kept_halves(labels, held, range(self.k))
        ll = self.pair_log_likelihood(models)[np.arange(len(labels)), labels]
        return heldout_score(ll, held, self.a.shape[1], self.log_uniform)

    def doubtful_episodes(self, labels: np.ndarray) -> dict[int, int]:
        """The episodes whose label ``labels`` is in doubt, each with the intention that explains it best: two
        fresh policies per intention, each fitted on one half of its episodes (:meth:`fit_kept_halves`), score
        every episode with the half it was not fitted on (so no policy scores an episode it learnt); an episode
        is in doubt where another intention's policy gives its actions a higher mean log-likelihood per pair
        (Gaussian with the pick's uniform share) than its own intention's. At most half of an intention's
        episodes, those its own policy loses most on; intentions of fewer than 2 * MERGE_MIN_HALF episodes keep
        all theirs."""
        ids = np.unique(labels).tolist()
        if len(ids) < 2:  # no other intention to explain an episode better
            return {}
        seen = np.bincount([labels[s] for s, _ in self.bounds])  # episodes per intention
        held = self.held_half(labels)
        row = {j: r for r, j in enumerate(ids)}
        lls = [self.pair_log_likelihood(self.fit_kept_halves(labels, h, ids)) for h in (held, ~held)]
        ll = np.where(held[:, None], lls[0], lls[1])  # each pair scored by the policies fitted off its half
        mixed = with_outliers(ll, self.a.shape[1], self.log_uniform)
        loss: dict[int, list[tuple[float, int, int]]] = {j: [] for j in ids}
        for i, (s, e) in enumerate(self.bounds):
            j = int(labels[s])
            if seen[j] < 2 * MERGE_MIN_HALF:
                continue
            ep = mixed[s:e].mean(0)
            other = ep.copy()
            other[row[j]] = -np.inf
            best = int(other.argmax())
            if other[best] > ep[row[j]]:
                loss[j].append((float(other[best] - ep[row[j]]), i, ids[best]))
        out: dict[int, int] = {}
        for j, items in loss.items():
            out.update({i: to for _, i, to in sorted(items, reverse=True)[: seen[j] // 2]})
        return dict(sorted(out.items()))

    def run(self) -> Segmentation:
        torch.manual_seed(self.seed)
        starts = [self.kmeans_labels(name) for name in self.starts] + [self.random_labels()
                                                                            for _ in range(self.restarts)]
        best: tuple[float, np.ndarray, int, Any, torch.Tensor] | None = None
        scores: list[float] = []
        done: dict[tuple[int, ...], float] = {}  # each partition of the episodes started from, and its score
        for init in starts:
            part = self.partition(init)
            if part in done:  # a start that splits the episodes as an earlier one did is refined once
                scores.append(done[part])
                continue
            labels, iters = self.refine(init)
            sc = done[part] = self.score(labels)
            scores.append(sc)
            if best is None or sc > best[0]:  # with the random states it left: the merge goes on from them
                best = (sc, labels, iters, self.rng.bit_generator.state, torch.get_rng_state())
        assert best is not None
        self.rng.bit_generator.state = best[3]  # so a later start that loses changes nothing that follows
        torch.set_rng_state(best[4])
        with torch.random.fork_rng():  # the merge's fits leave torch's random state as the E-step left it
            labels, merged = (self.merge(best[1]) if self.merge_threshold > 0 else (best[1], []))
        return Segmentation(labels=labels, log_likelihood=best[0], iterations=best[2], restart_scores=scores,
                            merged=merged)

    # -- merging ---------------------------------------------------------------------------------------------------
    def merge(self, labels: np.ndarray) -> tuple[np.ndarray, list[list[int]]]:
        """Merge the intentions that are interchangeable on each other's held-out episodes (module docstring);
        the labels and the groups merged."""
        labels = labels.copy()
        held = self.held_half(labels)
        seen = np.bincount([labels[s] for s, _ in self.bounds]).tolist()  # episodes per intention
        # an intention is scored on its held-out half where each half has MERGE_MIN_HALF episodes (a policy fitted
        # on one episode explains its own twin's poorly: the point mass's 40 demos at K = 8 kept three groups);
        # with no intention that large, where it has any episode held out
        ids = np.unique(labels).tolist()
        scored = [j for j in ids if seen[j] >= 2 * MERGE_MIN_HALF] or [j for j in ids if seen[j] >= 2]
        if not scored:  # no intention has two episodes to hold one out: nothing to compare
            return labels, []
        ms = self.fit_kept_halves(labels, held, scored)
        row = {j: r for r, j in enumerate(scored)}
        extra: dict[int, list[int]] = {j: [] for j in scored}
        with torch.no_grad():
            for j in ids:  # one too small to score goes where it is best explained
                if j not in row:
                    mine = labels == j
                    ll = {i: ms.log_prob(r, self.x[mine], self.a[mine]).sum().item() for i, r in row.items()}
                    best = max(ll, key=lambda i: ll[i])
                    labels[labels == j] = best
                    extra[best].append(j)
            pair_ll = {j: ms.log_prob(r, self.x, self.a).numpy() for j, r in row.items()}
        groups = complete_linkage(merge_costs(labels, held, pair_ll, self.a.shape[1]), scored,
                                  MERGE_SURE * self.merge_threshold, apart=self.merge_apart, floor=self.merge_floor,
                                  overlap=merge_overlaps(labels, held, pair_ll, self.bounds) if self.merge_overlap
                                  else None)
        out = []
        for g in groups:
            members = sorted(g + [x for j in g for x in extra[j]])
            labels[np.isin(labels, members)] = members[0]  # each group into its first
            if len(members) > 1:
                out.append(members)
        return labels, out

    def _fit_many(self, models: _OptionBCs, opt: torch.optim.Optimizer, idx: Sequence[np.ndarray]) -> None:
        """``fit_steps`` Adam steps of each model on its pairs ``idx[j]`` (a model without pairs is left as
        it is). The models step together: one batched product per stacked layer, each model's
        loss the mean over its own minibatch, so each gets the gradient it would get alone."""
        active = [j for j, ix in enumerate(idx) if len(ix)]
        if not active:
            return
        # the minibatches, drawn model by model as one model at a time would draw them
        draws = [[self.rng.choice(idx[j], size=min(self.batch, len(idx[j]))) for _ in range(self.fit_steps)]
                 for j in active]
        sizes = torch.as_tensor([len(d[0]) for d in draws], dtype=torch.float32)
        width = int(sizes.max())
        weight = (torch.arange(width)[None, :] < sizes[:, None]).float() / sizes[:, None]  # (M, width)
        rows = np.zeros((self.fit_steps, len(active), width), np.int64)  # the padding rows weigh 0
        for m, d in enumerate(draws):
            rows[:, m, : len(d[0])] = np.stack(d)
        rows_t = torch.as_tensor(rows)
        sel = None if len(active) == len(models) else torch.as_tensor(active)

        def rows_of(t: torch.Tensor) -> torch.Tensor:
            return t if sel is None else t[sel]

        layers = len(models.weights)
        for step in range(self.fit_steps):
            h, a = self.x[rows_t[step]], self.a[rows_t[step]]  # (M, width, .)
            for k in range(layers):
                h = torch.baddbmm(rows_of(models.biases[k])[:, None, :], h, rows_of(models.weights[k]).transpose(1, 2))
                if k < layers - 1:
                    h = tanh(h)
            log_std = rows_of(models.log_std)[:, None, :]
            loss = -(weight * _gaussian_log_prob(a, h, log_std)).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()


def _linears(model: _OptionBC) -> list[nn.Linear]:
    """The linear layers of a BC policy's mean network, in order (tanh between them)."""
    return [m for m in model.net.modules() if isinstance(m, nn.Linear)]
