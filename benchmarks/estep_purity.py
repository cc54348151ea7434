"""The E-step alone (no GAN training) on demo files, as a run calls it (from 2N intentions, merge threshold 1):
the groups hard EM leaves and their purity before the merge, then the merge's groups, their purity and the
segmentation NMI against the hidden labels (read for scoring only).

    python benchmarks/estep_purity.py FILE:N [FILE:N ...] [--seeds 0 1 2] [--hidden 64]

N is the number of skills the file holds (the run's --intentions). "Purity": the share of demo episodes in
their group's majority skill. Prints one markdown row per file and seed.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from sklearn.metrics import normalized_mutual_info_score

from hirl.demos import load_demos
from hirl.options.estep import EStep


class _Recording(EStep):
    """The default E-step, keeping the labels its merge starts from."""

    before: np.ndarray | None = None

    def merge(self, labels: np.ndarray) -> tuple[np.ndarray, list[list[int]]]:
        self.before = labels.copy()
        return super().merge(labels)


def _purity(labels: np.ndarray, skills: np.ndarray, starts: np.ndarray) -> tuple[int, float]:
    g, y = labels[starts], skills[starts]
    used = np.unique(g)
    return len(used), float(sum(np.bincount(y[g == j]).max() for j in used) / len(starts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cases", nargs="+", help="FILE:N, a demo file and its number of skills")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--merge-threshold", type=float, default=1.0)
    ap.add_argument("--hidden", type=int, default=64, help="the BC policies' hidden width (0: linear)")
    ap.add_argument("--no-overlap", action="store_true", help="the merge without its overlap test (MERGE_OVERLAP)")
    ap.add_argument("--obs-std-floor", type=float, default=0.0, help="discover's --obs-std-floor (0: off)")
    args = ap.parse_args()
    print("| demos | N | seed | before the merge: groups, purity | after: groups, purity | segmentation NMI | merged | "
          "E-step (s) |")
    print("|---|---|---|---|---|---|---|---|")
    for case in args.cases:
        path, n = case.rsplit(":", 1)
        d = load_demos(path)
        starts = np.r_[0, np.flatnonzero(np.diff(d.episode)) + 1]
        for seed in args.seeds:
            t = time.time()
            e = _Recording(d.obs, d.actions, d.episode, 2 * int(n), seed=seed, merge_threshold=args.merge_threshold,
                           merge_overlap=not args.no_overlap, hidden=args.hidden,
                           obs_std_floor=args.obs_std_floor)
            seg = e.run()
            k0, p0 = _purity(e.before if e.before is not None else seg.labels, d.labels, starts)
            k1, p1 = _purity(seg.labels, d.labels, starts)
            nmi = normalized_mutual_info_score(d.labels, seg.labels)
            merged = "; ".join("+".join(map(str, g)) for g in seg.merged) or "-"
            print(f"| {path} | {n} | {seed} | {k0}, {p0:.3f} | {k1}, {p1:.3f} | {nmi:.2f} | {merged} | "
                  f"{time.time() - t:.0f} |", flush=True)


if __name__ == "__main__":
    main()
