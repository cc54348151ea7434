"""What breaks the symmetry in the E-step: the same hard EM from different starts, on demo files you give.

For each demo file (and K = the number of skills it holds) it prints the NMI against the hidden labels
(scoring only) of:

- ``kmeans``: hirl's default start (k-means over the episodes' mean standardised (s, a); with ``--switches``
  each demo cut into K equal parts), then hard EM (with ``--switches`` also the median boundary error);
- ``kmeans only``: that start without the EM;
- ``random r``: hard EM from a random episode labelling (seeds 1..R), with its fresh-fit log-likelihood,
  so you can see whether the likelihood would have picked the skill split;
- ``no episodes``: hard EM where every pair is its own unit (the demo structure thrown away: the paper's
  shuffled pairs), from k-means over the pairs.

    python benchmarks/estep_symmetry.py runs/main/demos.hdf5 [more.hdf5 ...] [--restarts 3] [--switches]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from sklearn.metrics import normalized_mutual_info_score as nmi

from hirl.demos import load_demos
from hirl.evaluate import boundary_error
from hirl.options.segmentation import EStep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("demos", nargs="+")
    ap.add_argument("--restarts", type=int, default=3)
    ap.add_argument("--switches", action="store_true", help="demos that chain skills (Viterbi E-step)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    for path in args.demos:
        d = load_demos(path)
        k = len(np.unique(d.labels))
        print(f"\n{path}: {d.num_episodes} demos, {len(d)} pairs, K = {k}")
        t = time.time()
        torch.manual_seed(0)  # as EStep.run does: the option policies' initial weights
        es = EStep(d.obs, d.actions, d.episode, k, seed=0, switches=args.switches)
        start = es.kmeans_labels()
        labels, it = es.refine(start)
        print(f"  kmeans       start NMI {nmi(d.labels, start):.3f} -> EM NMI {nmi(d.labels, labels):.3f} "
              f"({it} iterations), fresh-fit log-lik {es.score(labels):.0f}  [{time.time() - t:.0f} s]")
        if args.switches:
            print(f"               median boundary error {boundary_error(labels, d.labels, d.episode)} steps")
        for r in range(1, args.restarts + 1):
            torch.manual_seed(r)
            es_r = EStep(d.obs, d.actions, d.episode, k, seed=r, switches=args.switches)
            lab, it = es_r.refine(es_r.random_labels())
            print(f"  random {r}     EM NMI {nmi(d.labels, lab):.3f} ({it} iterations), fresh-fit log-lik "
                  f"{es_r.score(lab):.0f}")
        if not args.switches:
            torch.manual_seed(0)
            pairs = EStep(d.obs, d.actions, np.arange(len(d)), k, seed=0, max_iterations=5)
            lab, it = pairs.refine(pairs.kmeans_labels())
            print(f"  no episodes  EM NMI {nmi(d.labels, lab):.3f} ({it} iterations)")


if __name__ == "__main__":
    main()
