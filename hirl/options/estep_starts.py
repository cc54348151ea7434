"""The E-step's starts (:class:`~hirl.options.estep.EStep`): the labellings of the demo episodes its hard EM
refines, from k-means over a summary of each episode or at random, and the partition of the episodes a
labelling makes (two starts that group the episodes alike are refined once)."""

from __future__ import annotations

import itertools
import warnings

import numpy as np

from hirl.options.segments import Bounds

STARTS = ("whole", "thirds", "travel")
"""The E-step's k-means starts, each a summary of an episode's standardised (s, a) pairs: ``whole`` their mean,
``thirds`` the means of its three thirds side by side, ``travel`` the mean of its last third minus the mean
of its first (where it goes from where it began)."""

def summaries(z: np.ndarray, bounds: Bounds, start: str) -> np.ndarray:
    """(episodes, features): each episode's summary of its standardised pairs ``z`` (``STARTS``; an episode
    shorter than three pairs repeats its own pairs in its thirds, one of a single pair included)."""
    if start not in STARTS:
        raise ValueError(f"start must be one of {', '.join(STARTS)}, got {start!r}")

    def summary(s: int, e: int) -> np.ndarray:
        if start == "whole":
            return z[s:e].mean(0)
        cuts = np.linspace(s, e, 4).round().astype(int)
        thirds = [z[min(a, e - 1): max(b, min(a, e - 1) + 1)].mean(0) for a, b in itertools.pairwise(cuts)]
        return np.concatenate(thirds) if start == "thirds" else thirds[2] - thirds[0]

    return np.stack([summary(s, e) for s, e in bounds])


def kmeans_start(z: np.ndarray, bounds: Bounds, k: int, seed: int, start: str) -> np.ndarray:
    """Each episode's cluster (``min(k, episodes)`` clusters) by k-means, 10 starts, over :func:`summaries`."""
    from sklearn.cluster import KMeans
    from sklearn.exceptions import ConvergenceWarning

    feats = summaries(z, bounds, start)
    with warnings.catch_warnings():  # fewer distinct episodes than clusters: some clusters stay empty
        warnings.simplefilter("ignore", ConvergenceWarning)
        return KMeans(min(k, len(bounds)), n_init=10, random_state=seed).fit_predict(feats)


def random_start(rng: np.random.Generator, bounds: Bounds, k: int) -> np.ndarray:
    """Each episode's intention drawn uniformly from ``k``."""
    return rng.integers(0, k, size=len(bounds))


def spread(episode_labels: np.ndarray, bounds: Bounds, pairs: int) -> np.ndarray:
    """(pairs,) every pair labelled with its episode's label."""
    labels = np.empty(pairs, np.int64)
    for (s, e), lab in zip(bounds, episode_labels, strict=True):
        labels[s:e] = int(lab)
    return labels


def partition(labels: np.ndarray, bounds: Bounds) -> tuple[int, ...]:
    """The split of the episodes that ``labels`` make, whatever the intentions' numbers: each episode's intention
    renumbered in order of first use (two labellings give the same tuple iff they group the episodes alike)."""
    order: dict[int, int] = {}
    return tuple(order.setdefault(int(labels[s]), len(order)) for s, _ in bounds)
