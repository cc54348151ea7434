"""The E-step: intentions inferred on the demonstrations, from their episode structure and no labels.

Where the state decides which skill applies (the gripper-pusher's block on the table or in the hand), an
intention drawn once per episode independently of the state carries no information about the skill in
the policy's own rollouts, so a posterior p(i|s,a) trained on them cannot label the demos by skill. The
demo file still says which pairs follow each other within one demo, and that is enough:

- **one intention per demo episode** (``switches=False``, demos that each hold one skill): k-means over a
  summary of each episode gives a first labelling; then hard EM: one small Gaussian BC policy per intention
  (its own network: the options compete for the episodes) is fitted to the pairs of its episodes, and every
  episode moves to the intention whose policy gives its actions the highest log-likelihood, until no episode
  moves. Hard EM keeps the groups it starts from where one policy can fit two skills (their episodes apart
  in state after the first steps), so the start matters. There are three k-means starts: the mean of the
  episode's standardised (s, a) pairs; the means of its three thirds side by side (its beginning, middle and
  end: two skills that share their way out but end apart, like Reacher-5's target 1 and target 2 reached
  the same way round, have close means and distinct ends); and its travel, the mean of its last third minus
  the mean of its first (where it goes from where it began: on Reacher-6, seed 0, neighbouring targets mix
  in hard EM from either of the other two starts and stay apart from this one). Each start, and any restarts from random
  episode labellings, is refined and scored on held-out episodes: each intention's policy is fitted afresh
  on half of its episodes and scores the other half's actions; the best mean log-likelihood per pair wins
  (a start that groups the episodes as an earlier one did is refined once: on a few episodes, each its own
  group, the three starts coincide). In-sample the scores of a pure and a mixed labelling differ by less
  than the fits' own noise.
  Then, with ``merge_threshold`` > 0, intentions that are one skill split in two are merged: each
  intention's policy is fitted once on half of its episodes, two intentions are close when either one's
  policy explains the other's held-out episodes as well as the other's own (less than ``merge_threshold``
  nats lost per pair and action dimension), and groups of intentions join, the closest first, while every
  pair across the two groups is close (complete linkage). A join that costs half the threshold or more also
  needs the two groups apart from the rest: its cost at most 0.7 times the cheapest pair between either group
  and any third one. One skill's halves cost 0.17 to 0.90 on Reacher-2 with the other target 2.9 or more
  away; two neighbouring Reacher-6 targets cost 0.91 with the next target 1.01 away, and stay apart. An
  intention with under 4 episodes is not scored
  (a policy fitted on one episode explains even the same skill's next one poorly): it joins the group whose
  policies explain its episodes best. A merged group is never refitted and scored as
  one policy: a policy fitted on two skills' episodes explains a third one's more cheaply than either
  skill's own does, so merges scored that way chain one target into the next (Reacher-5, -6). With more
  intentions than skills, the demos end up labelled with the effective number of intentions.
- **segments with switches** (``switches=True``, demos that chain skills in one trajectory): hard EM where
  the E-step is a Viterbi path per episode through the per-pair log-likelihoods with a sticky transition (a
  switch costs ``switch_cost`` nats). Each option is a linear policy fitted in closed form (so a fit is
  exact and two labellings compare on their merits, not on an optimiser's budget): least squares with a
  per-dimension Gaussian residual for continuous action dimensions, and logistic regression for a
  dimension that takes two values only (a gripper's open / close command). A Gaussian on such a dimension
  has no noise to fit, so whichever option holds one value throughout gets an unbounded likelihood there
  and the boundary goes where that command flips. The first labellings cut every demo into K consecutive
  parts (equal parts, then ``restarts`` random cut points shared by the demos); the path with the best
  Viterbi objective wins. An MLP option fits a whole chain alone, so the options would not compete.

Nothing here is given a demo's hidden skill label, start mode or success test: the trainer hands the E-step
the demos without their labels (tests/test_pure_imitation.py checks a run with them deleted or permuted).
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class Segmentation:
    """The E-step's result: one intention per demo pair, and how it was reached."""

    labels: np.ndarray
    """(N,) intention of each pair (in the demo set's order)."""
    log_likelihood: float
    """The chosen labelling's score: the mean log-likelihood per held-out demo pair (:meth:`EStep.score`), or
    its Viterbi objective (segments with switches)."""
    iterations: int
    """Hard-EM iterations of the chosen restart."""
    restart_scores: list[float] = field(default_factory=list)
    """The score of every start, the best kept: held-out log-likelihood per pair (one intention per episode, the
    k-means starts first; a start that groups the episodes as an earlier one did is not refined again and
    repeats its score) or the Viterbi objective (segments with switches, the first the equal parts)."""
    merged: list[list[int]] = field(default_factory=list)
    """The groups of intentions merged after the E-step (each into its first), e.g. [[0, 3], [1, 2, 5]]."""

    def __post_init__(self) -> None:
        if self.labels.ndim != 1:
            raise ValueError(f"labels must be 1-D, got shape {self.labels.shape}")

    def counts(self, k: int) -> list[int]:
        return np.bincount(self.labels, minlength=k).tolist()


def episode_bounds(episode: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` of each run of equal episode ids (demo pairs are stored episode by episode)."""
    if len(episode) == 0:
        return []
    cut = np.flatnonzero(np.diff(episode) != 0) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [len(episode)]])
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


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
    :class:`_OptionBC` computes, on the same numbers."""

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
                h = torch.tanh(h)
        return _gaussian_log_prob(a, h, self.log_std[j])


def _gaussian_log_prob(a: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log N(a; mean, exp(log_std)^2) summed over the action dimensions, without the constant."""
    z = (a - mean) / log_std.exp()
    return (-0.5 * z.pow(2) - log_std).sum(-1)


def groups_text(groups: Sequence[Sequence[int]], sep: str = "; ") -> str:
    """Merged groups of intentions as text, e.g. ``"0+3; 1+2+5"``."""
    return sep.join("+".join(map(str, g)) for g in groups)


def groups_of_text(text: str) -> list[list[int]]:
    """:func:`groups_text`'s groups back from its text (either separator, ``"; "`` or ``", "``)."""
    return [[int(i) for i in g.split("+")] for g in text.replace(";", ",").split(",") if g.strip()]


def viterbi(ll: np.ndarray, switch_cost: float) -> np.ndarray:
    """The most likely label path through per-step log-likelihoods ``ll`` (T, K) when every change of label
    costs ``switch_cost`` nats."""
    t_len, k = ll.shape
    score = ll[0].copy()
    back = np.zeros((t_len, k), np.int64)
    for t in range(1, t_len):
        best = int(score.argmax())
        stay = score
        move = score[best] - switch_cost
        back[t] = np.where(stay >= move, np.arange(k), best)
        score = np.maximum(stay, move) + ll[t]
    path = np.empty(t_len, np.int64)
    path[-1] = int(score.argmax())
    for t in range(t_len - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


def complete_linkage(costs: dict[tuple[int, int], float], items: Sequence[int], threshold: float, *,
                     sure: float | None = None, apart: float = 1.0) -> list[list[int]]:
    """Agglomerative clustering of ``items`` by complete linkage: start from one group per item and join the
    two groups whose farthest pair (``costs[(i, j)]``, ``i < j``) is the closest, while that is under
    ``threshold``. With ``sure``, a join that costs ``sure`` or more also needs the two groups apart from the
    rest: its cost at most ``apart`` times the cheapest pair between either group and any third one (where
    there is a third); the closest join that passes is made. Returns the groups, each sorted, ordered by their
    first item."""
    groups = [[int(i)] for i in sorted(items)]

    def pair(i: int, j: int) -> float:
        return costs[(min(i, j), max(i, j))]

    def link(a: list[int], b: list[int]) -> float:
        return max(pair(i, j) for i in a for j in b)

    def passes(cost: float, x: int, y: int) -> bool:
        if sure is None or cost < sure:
            return True
        both = groups[x] + groups[y]
        rest = [pair(i, j) for z, g in enumerate(groups) if z not in (x, y) for i in g for j in both]
        return not rest or cost <= apart * min(rest)

    while len(groups) > 1:
        joins = sorted((link(groups[x], groups[y]), x, y) for x in range(len(groups))
                       for y in range(x + 1, len(groups)))
        join = next(((x, y) for cost, x, y in joins if cost < threshold and passes(cost, x, y)), None)
        if join is None:
            break
        x, y = join
        groups[x] = sorted(groups[x] + groups.pop(y))
    return sorted(groups)


MERGE_SURE = 0.5
"""The share of ``merge_threshold`` under which two intentions join whatever their neighbours (module docstring)."""

MERGE_APART = 0.7
"""Over ``MERGE_SURE``, two groups join only where their cost is at most this share of the cheapest cost between
either of them and any other group (module docstring)."""

MERGE_MIN_HALF = 2
"""Episodes each half of an intention needs for the merge to score it (module docstring)."""

STARTS = ("whole", "thirds", "travel")
"""The E-step's k-means starts, each a summary of an episode's standardised (s, a) pairs: ``whole`` their mean,
``thirds`` the means of its three thirds side by side, ``travel`` the mean of its last third minus the mean
of its first (where it goes from where it began)."""


class EStep:
    """Hard EM over the demos' episodes, one intention per episode (see the module docstring)."""

    def __init__(self, obs: np.ndarray, actions: np.ndarray, episode: np.ndarray, k: int, *, seed: int = 0,
                 hidden: int = 64, fit_steps: int = 300, batch: int = 256, max_iterations: int = 15,
                 restarts: int = 0, merge_threshold: float = 0.0, merge_apart: float = MERGE_APART,
                 starts: Sequence[str] = STARTS):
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
        self.bounds = episode_bounds(np.asarray(episode))
        mean, std = obs.mean(0), obs.std(0) + 1e-3
        self.x = torch.as_tensor((obs - mean) / std, dtype=torch.float32)
        self.a = torch.as_tensor(actions, dtype=torch.float32)
        z = np.concatenate([obs, actions], 1).astype(np.float64)
        self.z = (z - z.mean(0)) / (z.std(0) + 1e-6)
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xE57]))

    # -- initial labellings --------------------------------------------------------------------------------------
    def kmeans_labels(self, start: str = "whole") -> np.ndarray:
        """k-means (10 starts) over a summary of each episode (``STARTS``; an episode shorter than three pairs
        repeats its own pairs in its thirds, one of a single pair included)."""
        from sklearn.cluster import KMeans
        from sklearn.exceptions import ConvergenceWarning

        if start not in STARTS:
            raise ValueError(f"start must be one of {', '.join(STARTS)}, got {start!r}")

        def summary(s: int, e: int) -> np.ndarray:
            if start == "whole":
                return self.z[s:e].mean(0)
            cuts = np.linspace(s, e, 4).round().astype(int)
            thirds = [self.z[min(a, e - 1): max(b, min(a, e - 1) + 1)].mean(0) for a, b in itertools.pairwise(cuts)]
            return np.concatenate(thirds) if start == "thirds" else thirds[2] - thirds[0]

        feats = np.stack([summary(s, e) for s, e in self.bounds])
        n_clusters = min(self.k, len(self.bounds))
        with warnings.catch_warnings():  # fewer distinct episodes than clusters: some clusters stay empty
            warnings.simplefilter("ignore", ConvergenceWarning)
            unit_labels = KMeans(n_clusters, n_init=10, random_state=self.seed).fit_predict(feats)
        return self._spread(unit_labels)

    def partition(self, labels: np.ndarray) -> tuple[int, ...]:
        """The split of the episodes that ``labels`` make, whatever the intentions' numbers: each episode's
        intention renumbered in order of first use (two labellings give the same tuple iff they group the
        episodes alike)."""
        order: dict[int, int] = {}
        return tuple(order.setdefault(int(labels[s]), len(order)) for s, _ in self.bounds)

    def random_labels(self) -> np.ndarray:
        return self._spread(self.rng.integers(0, self.k, size=len(self.bounds)))

    def _spread(self, unit_labels: np.ndarray) -> np.ndarray:
        labels = np.empty(len(self.x), np.int64)
        for (s, e), lab in zip(self.bounds, unit_labels, strict=True):
            labels[s:e] = int(lab)
        return labels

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
        leave its parameters as they are)."""
        return torch.optim.Adam(models.parameters(), lr=1e-3, foreach=True)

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
        """(N,) True on every other episode of each intention (its 2nd, 4th, ...): the episodes held out."""
        held = np.zeros(len(labels), bool)
        seen: dict[int, int] = {}
        for s, e in self.bounds:
            j = int(labels[s])
            held[s:e] = seen.get(j, 0) % 2 == 1
            seen[j] = seen.get(j, 0) + 1
        return held

    def fit_kept_halves(self, labels: np.ndarray, held: np.ndarray, ids: Sequence[int]) -> _OptionBCs:
        """Fresh policies, one per intention of ``ids``, each fitted (3 x ``fit_steps`` Adam steps, the same
        budget for every labelling) on its pairs outside ``held``."""
        models = self._new_models(len(ids))
        opt = self._optimizer(models)
        for _ in range(3):
            self._fit_many(models, opt, [np.flatnonzero(~held & (labels == j)) for j in ids])
        return models

    def score(self, labels: np.ndarray) -> float:
        """Mean log-likelihood per held-out pair: each intention's policy fitted afresh on one half of its
        episodes (:meth:`held_half`) and scored on the other half, with the same budget for every labelling.
        In-sample, a policy fits two skills' episodes nearly as well as one skill's (it learns each episode's
        way from its first states), so a labelling that mixes two skills in one intention loses a few nats in
        ~100,000 and the fits' own noise decides; on episodes it was not fitted on, the mixed policy cannot
        tell which skill an episode's first states lead to (Reacher-5, seed 2: 0.05 nats per pair against
        0.01-0.02 between fits)."""
        held = self.held_half(labels)
        models = self.fit_kept_halves(labels, held, range(self.k))
        ll = self.pair_log_likelihood(models)[np.arange(len(labels)), labels]
        return float(ll[held].mean() if held.any() else ll.mean())  # one episode per intention: in-sample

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
    def merge_costs(self, labels: np.ndarray, held: np.ndarray, ll: dict[int, np.ndarray]) -> dict[tuple[int, int],
                                                                                                     float]:
        """{(i, j): the nats per pair and action dimension lost when i's policy explains j's held-out pairs
        instead of j's own, or j's explains i's, whichever loses less (one policy that does the other's work
        can replace it)}; ``ll[j]``: each demo pair's log-likelihood under intention j's policy."""
        dims = self.a.shape[1]
        own = {j: ll[j][held & (labels == j)].mean() for j in ll}
        costs = {}
        for i in ll:
            for j in ll:
                if i < j:
                    lose_j = own[j] - ll[i][held & (labels == j)].mean()
                    lose_i = own[i] - ll[j][held & (labels == i)].mean()
                    costs[(i, j)] = float(min(lose_i, lose_j)) / dims
        return costs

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
        groups = complete_linkage(self.merge_costs(labels, held, pair_ll), scored, self.merge_threshold,
                                  sure=MERGE_SURE * self.merge_threshold, apart=self.merge_apart)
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
                    h = torch.tanh(h)
            log_std = rows_of(models.log_std)[:, None, :]
            loss = -(weight * _gaussian_log_prob(a, h, log_std)).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()


def _linears(model: _OptionBC) -> list[nn.Linear]:
    """The linear layers of a BC policy's mean network, in order (tanh between them)."""
    return [m for m in model.net.modules() if isinstance(m, nn.Linear)]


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


def infer_intentions(obs: np.ndarray, actions: np.ndarray, episode: np.ndarray, k: int, *, seed: int = 0,
                     switches: bool = False, **kwargs: float) -> Segmentation:
    """Label every demo pair with one of ``k`` intentions: one per demo episode (:class:`EStep`), or
    segments with switches inside each demo (:class:`ChainEStep`). No hidden label is read."""
    if switches:
        kwargs.pop("merge_threshold", None)
        return ChainEStep(obs, actions, episode, k, seed=seed, **kwargs).run()  # type: ignore[arg-type]
    kwargs.pop("switch_cost", None)
    return EStep(obs, actions, episode, k, seed=seed, **kwargs).run()  # type: ignore[arg-type]
