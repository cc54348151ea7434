"""The E-step's merge alone (no GAN training): how many intentions a demo file's episodes end up using when
there are more intentions than skills, and whether each is one skill (the hidden labels, read for scoring).

    python benchmarks/effective_k.py FILE:K [FILE:K ...] [--seeds 0 1 2] [--merge-threshold 1.0]

Prints one row per file, K and seed: intentions used, the groups merged, whether every used intention holds
one skill only, and the seconds the E-step took.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hirl.demos import load_demos
from hirl.options.segmentation import infer_intentions


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cases", nargs="+", help="FILE:K, a demo file and the number of intentions")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--merge-threshold", type=float, default=1.0)
    args = ap.parse_args()
    print("| demos | skills | K | seed | intentions used | merged | each one skill | E-step (s) |")
    print("|---|---|---|---|---|---|---|---|")
    for case in args.cases:
        path, k = case.rsplit(":", 1)
        d = load_demos(path)
        for seed in args.seeds:
            t = time.time()
            seg = infer_intentions(d.obs, d.actions, d.episode, int(k), seed=seed,
                                   merge_threshold=args.merge_threshold)
            used = np.unique(seg.labels)
            pure = all(len(np.unique(d.labels[seg.labels == j])) == 1 for j in used)
            merged = "; ".join("+".join(map(str, g)) for g in seg.merged) or "-"
            print(f"| {path} | {len(d.skill_names)} | {k} | {seed} | {len(used)} | {merged} | "
                  f"{'yes' if pure else 'no'} | {time.time() - t:.0f} |", flush=True)


if __name__ == "__main__":
    main()
