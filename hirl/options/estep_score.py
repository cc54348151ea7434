"""How the E-step (:class:`~hirl.options.estep.EStep`) scores a labelling of the demo episodes, to pick among
its starts and to compare groups in the merge: each intention's episodes split in two halves (fit on one, score
on the other), and each held-out pair's likelihood mixed with a uniform over the demos' actions."""

from __future__ import annotations

import numpy as np

from hirl.options.segments import Bounds

PICK_OUTLIERS = 0.05
"""The share of the uniform in the likelihood a start is picked by (:func:`heldout_score`)."""


def held_half(labels: np.ndarray, bounds: Bounds) -> np.ndarray:
    """(N,) True on every other episode of each intention (its 2nd, 4th, ...): the episodes held out."""
    held = np.zeros(len(labels), bool)
    seen: dict[int, int] = {}
    for s, e in bounds:
        j = int(labels[s])
        held[s:e] = seen.get(j, 0) % 2 == 1
        seen[j] = seen.get(j, 0) + 1
    return held


def with_outliers(gaussian_ll: np.ndarray, act_dim: int, log_uniform: float) -> np.ndarray:
    """Each pair's Gaussian log-likelihood without its constant (``gaussian_ll``) mixed with the uniform of
    log-density ``log_uniform`` (``PICK_OUTLIERS`` of it): a rough demo's pause or random action costs a
    bounded amount."""
    return np.logaddexp(gaussian_ll - 0.5 * act_dim * np.log(2 * np.pi) + np.log1p(-PICK_OUTLIERS),
                        log_uniform + np.log(PICK_OUTLIERS))


def heldout_score(gaussian_ll: np.ndarray, held: np.ndarray, act_dim: int, log_uniform: float) -> float:
    """Mean log-likelihood per held-out pair (in-sample where nothing is held out: one episode per intention),
    each pair's :func:`with_outliers`."""
    ll = with_outliers(gaussian_ll, act_dim, log_uniform)
    return float(ll[held].mean() if held.any() else ll.mean())
