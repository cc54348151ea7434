"""The E-step's merge rule: what it costs to let one intention's policy do another's work (:func:`merge_costs`),
and the complete-linkage clustering that joins the intentions that are one skill (:func:`complete_linkage`).
:meth:`hirl.options.estep.EStep.merge` fits the policies these costs are measured with."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def complete_linkage(costs: dict[tuple[int, int], float], items: Sequence[int], threshold: float, *,
                     apart: float | None = None, floor: int = 1) -> list[list[int]]:
    """Agglomerative clustering of ``items`` by complete linkage: start from one group per item and join the
    two groups whose farthest pair (``costs[(i, j)]``, ``i < j``) is the closest that passes, until none does.

    Without ``apart``, a join passes while its cost is under ``threshold``. With ``apart`` (the E-step's
    merge), the two groups must also be apart from the rest, unless the join costs under ``threshold``: its
    cost at most ``apart`` times the cheapest pair between either group and any third one. That holds down to
    ``floor`` groups (the intentions asked for), and there the costs decide only by how they compare with
    each other, whatever their scale. A join that would leave fewer than ``floor`` groups needs both: its cost
    under ``threshold`` and a third group it is apart from (so the last two groups never join, once at the
    floor). Returns the groups, each sorted, ordered by their first item."""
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
