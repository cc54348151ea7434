"""What an E-step gives a run: one intention per demo pair (:class:`Segmentation`), and the small helpers
both E-steps share (a demo file's episodes, the Viterbi path, merged groups as text)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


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
    doubtful: list[int] = field(default_factory=list)
    """Episodes (by order in the demo set) whose label was in doubt (:meth:`EStep.doubtful_episodes`; empty
    unless asked for): left out of the BC and the posterior's label training (``--doubtful skip``) or given the
    label that explains them best (``relabel``: ``labels`` hold the new one)."""

    def __post_init__(self) -> None:
        if self.labels.ndim != 1:
            raise ValueError(f"labels must be 1-D, got shape {self.labels.shape}")

    def counts(self, k: int) -> list[int]:
        return np.bincount(self.labels, minlength=k).tolist()

Bounds = Sequence[tuple[int, int]]
"""Each episode's ``(start, stop)`` in the demo pairs (:func:`episode_bounds`)."""


def episode_bounds(episode: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` of each run of equal episode ids (demo pairs are stored episode by episode)."""
    if len(episode) == 0:
        return []
    cut = np.flatnonzero(np.diff(episode) != 0) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [len(episode)]])
    return list(zip(starts.tolist(), stops.tolist(), strict=True))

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
