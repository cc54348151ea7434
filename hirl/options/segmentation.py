"""The E-step: intentions inferred on the demonstrations, from their episode structure and no labels.

Where the state decides which skill applies (the gripper-pusher's block on the table or in the hand), an
intention drawn once per episode independently of the state carries no information about the skill in
the policy's own rollouts, so a posterior p(i|s,a) trained on them cannot label the demos by skill. The
demo file still says which pairs follow each other within one demo, and that is enough:

- **one intention per demo episode** (``switches=False``, demos that each hold one skill): each episode is
  summarised by the mean of its standardised (s, a) pairs; k-means over those summaries gives the first
  labelling; then hard EM: one small Gaussian BC policy per intention (its own network: the options compete
  for the episodes) is fitted to the pairs of its episodes, and every episode moves to the intention whose
  policy gives its actions the highest log-likelihood, until no episode moves. Restarts from random episode
  labellings are scored by the log-likelihood of fresh fits, so the best labelling wins on its own terms.
- **segments with switches** (``switches=True``, demos that chain skills in one trajectory): the same hard
  EM, where the E-step is a Viterbi path per episode through the per-pair log-likelihoods with a sticky
  transition (a switch costs ``switch_cost`` nats); the first labelling cuts each demo into K equal
  consecutive parts, and each option's policy is linear-Gaussian (an MLP option fits a whole chain alone).

Nothing here reads a demo's hidden skill label, start mode or success test (tested by permuting them).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class Segmentation:
    """The E-step's result: one intention per demo pair, and how it was reached."""

    labels: np.ndarray
    """(N,) intention of each pair (in the demo set's order)."""
    log_likelihood: float
    """Total log-likelihood of the demo actions under the per-intention BC fits of the chosen labelling."""
    iterations: int
    """Hard-EM iterations of the chosen restart."""
    restart_scores: list[float] = field(default_factory=list)
    """Fresh-fit log-likelihood of every restart (the first: the k-means start); the best was kept."""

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
        z = (a - self.net(x)) / self.log_std.exp()
        return (-0.5 * z.pow(2) - self.log_std).sum(-1)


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


class EStep:
    """Hard EM over the demos' episodes (see the module docstring)."""

    def __init__(self, obs: np.ndarray, actions: np.ndarray, episode: np.ndarray, k: int, *, seed: int = 0,
                 switches: bool = False, switch_cost: float = 20.0, window: int = 8, hidden: int | None = None,
                 fit_steps: int = 300, batch: int = 256, max_iterations: int = 15, restarts: int = 0):
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.k, self.seed, self.switches, self.switch_cost = int(k), int(seed), bool(switches), float(switch_cost)
        # segments inside a demo: a linear-Gaussian policy per option, so that one option cannot fit the whole
        # chain and the options compete for its parts (with an MLP each, one option took every demo whole)
        hidden = (0 if self.switches else 64) if hidden is None else hidden
        self.window, self.hidden, self.fit_steps, self.batch = int(window), int(hidden), int(fit_steps), int(batch)
        self.max_iterations, self.restarts = int(max_iterations), int(restarts)
        self.bounds = episode_bounds(np.asarray(episode))
        mean, std = obs.mean(0), obs.std(0) + 1e-3
        self.x = torch.as_tensor((obs - mean) / std, dtype=torch.float32)
        self.a = torch.as_tensor(actions, dtype=torch.float32)
        z = np.concatenate([obs, actions], 1).astype(np.float64)
        self.z = (z - z.mean(0)) / (z.std(0) + 1e-6)
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xE57]))

    # -- initial labellings --------------------------------------------------------------------------------------
    def _units(self) -> list[tuple[int, int]]:
        """The pieces the first labelling assigns: whole episodes, or windows of ``window`` pairs."""
        if not self.switches:
            return self.bounds
        return [(s, min(s + self.window, stop)) for start, stop in self.bounds for s in range(start, stop, self.window)]

    def kmeans_labels(self) -> np.ndarray:
        """k-means (10 starts) over the mean standardised (s, a) of each episode; with switches, each demo
        cut into K equal consecutive parts (the flat start of sequence models: the demos chain the skills)."""
        from sklearn.cluster import KMeans

        if self.switches:
            labels = np.empty(len(self.x), np.int64)
            for s, e in self.bounds:
                labels[s:e] = np.minimum((np.arange(e - s) * self.k) // max(1, e - s), self.k - 1)
            return labels

        units = self._units()
        feats = np.stack([self.z[s:e].mean(0) for s, e in units])
        n_clusters = min(self.k, len(units))
        unit_labels = KMeans(n_clusters, n_init=10, random_state=self.seed).fit_predict(feats)
        return self._spread(units, unit_labels)

    def random_labels(self) -> np.ndarray:
        units = self._units()
        return self._spread(units, self.rng.integers(0, self.k, size=len(units)))

    def _spread(self, units: list[tuple[int, int]], unit_labels: np.ndarray) -> np.ndarray:
        labels = np.empty(len(self.x), np.int64)
        for (s, e), lab in zip(units, unit_labels, strict=True):
            labels[s:e] = int(lab)
        return labels

    # -- M-step and E-step ---------------------------------------------------------------------------------------
    def _new_models(self) -> list[_OptionBC]:
        return [_OptionBC(self.x.shape[1], self.a.shape[1], self.hidden) for _ in range(self.k)]

    def fit(self, models: Sequence[_OptionBC], opts: Sequence[torch.optim.Optimizer], labels: np.ndarray) -> None:
        """``fit_steps`` Adam steps of each intention's BC policy on the pairs labelled with it."""
        for j, (model, opt) in enumerate(zip(models, opts, strict=True)):
            idx = np.flatnonzero(labels == j)
            if len(idx) == 0:
                continue
            for _ in range(self.fit_steps):
                b = torch.as_tensor(self.rng.choice(idx, size=min(self.batch, len(idx))))
                loss = -model.log_prob(self.x[b], self.a[b]).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()

    @torch.no_grad()
    def pair_log_likelihood(self, models: list[_OptionBC]) -> np.ndarray:
        """(N, K) log pi_k(a|s) of every demo pair under every intention's BC policy."""
        return torch.stack([m.log_prob(self.x, self.a) for m in models], 1).numpy()

    def assign(self, ll: np.ndarray) -> np.ndarray:
        """The E-step: the best intention per episode, or the best sticky path per episode."""
        labels = np.empty(len(ll), np.int64)
        for s, e in self.bounds:
            if self.switches:
                labels[s:e] = viterbi(ll[s:e], self.switch_cost)
            else:
                labels[s:e] = int(ll[s:e].sum(0).argmax())
        return labels

    def refine(self, labels: np.ndarray) -> tuple[np.ndarray, int]:
        """Hard EM from ``labels`` until no pair changes (or ``max_iterations``)."""
        models = self._new_models()
        opts = [torch.optim.Adam(m.parameters(), lr=1e-3) for m in models]
        it = 0
        for it in range(1, self.max_iterations + 1):  # noqa: B007 (the count is returned)
            self.fit(models, opts, labels)
            new = self.assign(self.pair_log_likelihood(models))
            if len(np.unique(new)) < min(self.k, len(self.bounds)) and not self.switches:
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

    def score(self, labels: np.ndarray) -> float:
        """Log-likelihood of the demo actions under fresh BC fits of ``labels`` (equal budget for every
        labelling, so restarts compare fairly)."""
        models = self._new_models()
        opts = [torch.optim.Adam(m.parameters(), lr=1e-3) for m in models]
        for _ in range(3):
            self.fit(models, opts, labels)
        ll = self.pair_log_likelihood(models)
        return float(ll[np.arange(len(labels)), labels].sum())

    def run(self) -> Segmentation:
        torch.manual_seed(self.seed)
        starts = [self.kmeans_labels()] + [self.random_labels() for _ in range(self.restarts)]
        best: tuple[float, np.ndarray, int] | None = None
        scores: list[float] = []
        for init in starts:
            labels, iters = self.refine(init)
            sc = self.score(labels)
            scores.append(sc)
            if best is None or sc > best[0]:
                best = (sc, labels, iters)
        assert best is not None
        return Segmentation(labels=best[1], log_likelihood=best[0], iterations=best[2], restart_scores=scores)


def infer_intentions(obs: np.ndarray, actions: np.ndarray, episode: np.ndarray, k: int, *, seed: int = 0,
                     switches: bool = False, **kwargs: float) -> Segmentation:
    """Label every demo pair with one of ``k`` intentions (see :class:`EStep`); no hidden label is read."""
    return EStep(obs, actions, episode, k, seed=seed, switches=switches, **kwargs).run()  # type: ignore[arg-type]
