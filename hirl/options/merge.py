"""The E-step's merge rule: what it costs to let one intention's policy do another's work (:func:`merge_costs`),
and the complete-linkage clustering that joins the intentions that are one skill (:func:`complete_linkage`).
:meth:`hirl.options.estep.EStep.merge` fits the policies these costs are measured with."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def complete_linkage(costs: dict[tuple[int, int], float], items: Sequence[int], threshold: float, *,
                     apart: float | None = None, floor: int = 1,
                     overlap: dict[tuple[int, int], float] | None = None) -> list[list[int]]:
    """Agglomerative clustering of ``items`` by complete linkage: start from one group per item and join the
    two groups whose farthest pair (``costs[(i, j)]``, ``i < j``) is the closest that passes, until none does.

    Without ``apart``, a join passes while its cost is under ``threshold``. With ``apart`` (the E-step's
    merge), the two groups must also be apart from the rest, unless the join costs under ``threshold``: its
    cost at most ``apart`` times the cheapest pair between either group and any third one. That holds down to
    ``floor`` groups (the intentions asked for), and there the costs decide only by how they compare with
    each other, whatever their scale. A join that would leave fewer than ``floor`` groups needs both: its cost
    under ``threshold`` and a third group it is apart from (so the last two groups never join, once at the
    floor). With ``overlap`` (:func:`merge_overlaps`), a join that costs ``threshold`` or more also needs every
    pair across the two groups to overlap by ``MERGE_OVERLAP`` or more. Returns the groups, each sorted, ordered
    by their first item."""
    groups = [[int(i)] for i in sorted(items)]

    def pair(i: int, j: int) -> float:
        return costs[(min(i, j), max(i, j))]

    def link(a: list[int], b: list[int]) -> float:
        return max(pair(i, j) for i in a for j in b)

    def passes(cost: float, x: int, y: int) -> bool:
        above = len(groups) > floor
        if apart is None or (above and cost < threshold):
            return cost < threshold
        if not above and cost >= threshold:
            return False
        if overlap is not None and cost >= threshold and min(
                overlap[(min(i, j), max(i, j))] for i in groups[x] for j in groups[y]) < MERGE_OVERLAP:
            return False
        both = groups[x] + groups[y]
        rest = [pair(i, j) for z, g in enumerate(groups) if z not in (x, y) for i in g for j in both]
        return above if not rest else cost <= apart * min(rest)

    while len(groups) > 1:
        joins = sorted((link(groups[x], groups[y]), x, y) for x in range(len(groups))
                       for y in range(x + 1, len(groups)))
        join = next(((x, y) for cost, x, y in joins if passes(cost, x, y)), None)
        if join is None:
            break
        x, y = join
        groups[x] = sorted(groups[x] + groups.pop(y))
    return sorted(groups)


MERGE_SURE = 0.5
"""The share of ``merge_threshold`` under which two intentions join whatever their neighbours, down to the
intentions asked for (:mod:`hirl.options.segmentation`)."""

MERGE_APART = 0.7
"""Over ``MERGE_SURE``, two groups join only where their cost is at most this share of the cheapest cost between
either of them and any other group (:mod:`hirl.options.segmentation`)."""

MERGE_OVERLAP = 0.15
"""The share of either intention's held-out episodes that must be near the other's (:func:`merge_overlaps`) for
a join that is not sure (:mod:`hirl.options.segmentation`)."""

MERGE_NEAR = 0.25
"""A held-out episode is near the other intention where what it loses there is under this share of what its
intention's episodes lose on average (:func:`merge_overlaps`)."""

MERGE_MIN_HALF = 2
"""Episodes each half of an intention needs for the merge to score it (:mod:`hirl.options.segmentation`)."""


def merge_costs(labels: np.ndarray, held: np.ndarray, ll: dict[int, np.ndarray], dims: int) -> dict[tuple[int, int],
                                                                                                 float]:
    """{(i, j): the nats per pair and action dimension (of ``dims``) lost when i's policy explains j's held-out
    pairs instead of j's own, or j's explains i's, whichever loses less (one policy that does the other's work
    can replace it)}; ``ll[j]``: each demo pair's log-likelihood under intention j's policy, ``held``: the
    held-out pairs."""
    own = {j: ll[j][held & (labels == j)].mean() for j in ll}
    costs = {}
    for i in ll:
        for j in ll:
            if i < j:
                lose_j = own[j] - ll[i][held & (labels == j)].mean()
                lose_i = own[i] - ll[j][held & (labels == i)].mean()
                costs[(i, j)] = float(min(lose_i, lose_j)) / dims
    return costs


def merge_overlaps(labels: np.ndarray, held: np.ndarray, ll: dict[int, np.ndarray], bounds: Sequence[tuple[int, int]]
                   ) -> dict[tuple[int, int], float]:
    """{(i, j): the larger, over the two ways round, of the share of one intention's held-out episodes that lose
    under ``MERGE_NEAR`` of their mean loss when the other's policy explains them}. One skill's episodes split in
    two groups run into each other (some episodes are as well explained by either policy); two skills' groups,
    or two styles of one skill, leave a gap: every episode is far better explained by its own."""
    loss: dict[tuple[int, int], np.ndarray] = {}
    for own in ll:
        eps = [(s, e) for s, e in bounds if labels[s] == own and held[s]]
        for other in ll:
            if other != own:
                loss[(own, other)] = np.array([(ll[own][s:e] - ll[other][s:e]).mean() for s, e in eps])

    def near(own: int, other: int) -> float:
        d = loss[(own, other)]
        return float(np.mean(d < MERGE_NEAR * d.mean())) if len(d) else 1.0

    return {(i, j): max(near(i, j), near(j, i)) for i in ll for j in ll if i < j}
