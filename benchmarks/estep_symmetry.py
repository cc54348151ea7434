"""What breaks the symmetry in the E-step: the same hard EM from different starts, on demo files you give.

For each demo file (and K = the number of skills it holds) it prints the NMI against the hidden labels
(scoring only) of:

- ``kmeans``: the first of hirl's two default starts (k-means over the episodes' mean standardised (s, a);
  the other is over the means of their thirds), then hard EM;
- ``random r``: hard EM from a random episode labelling (seeds 1..R), with its held-out log-likelihood per pair,
  so you can see whether the likelihood would have picked the skill split;
- ``no episodes``: hard EM where every pair is its own unit (the demo structure thrown away: the paper's
  shuffled pairs), from k-means over the pairs.

With ``--switches`` (demos that chain skills) it runs the chain E-step instead: hard EM with Viterbi paths
over closed-form linear options, from each demo cut into K equal parts and from R random cuts, with each
start's objective and the median boundary error; then the labelling the E-step keeps (the best objective);
then the same with every action dimension modelled as Gaussian (no two-valued dimension as logistic), to
show what that choice does.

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
from hirl.options.segmentation import ChainEStep, EStep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("demos", nargs="+")
    ap.add_argument("--restarts", type=int, default=None,
                    help="random starts (default 3; with --switches the chain E-step's default, 12)")
    ap.add_argument("--switches", action="store_true", help="demos that chain skills (Viterbi E-step)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    for path in args.demos:
        d = load_demos(path)
        k = len(np.unique(d.labels))
        print(f"\n{path}: {d.num_episodes} demos, {len(d)} pairs, K = {k}")
        if args.switches:
            chains(d, k, 12 if args.restarts is None else args.restarts)
            continue
        t = time.time()
        torch.manual_seed(0)  # as EStep.run does: the option policies' initial weights
        es = EStep(d.obs, d.actions, d.episode, k, seed=0)
        start = es.kmeans_labels()
        labels, it = es.refine(start)
        print(f"  kmeans       start NMI {nmi(d.labels, start):.3f} -> EM NMI {nmi(d.labels, labels):.3f} "
              f"({it} iterations), held-out log-lik per pair {es.score(labels):.4f}  [{time.time() - t:.0f} s]")
        for r in range(1, (3 if args.restarts is None else args.restarts) + 1):
            torch.manual_seed(r)
            es_r = EStep(d.obs, d.actions, d.episode, k, seed=r)
            lab, it = es_r.refine(es_r.random_labels())
            print(f"  random {r}     EM NMI {nmi(d.labels, lab):.3f} ({it} iterations), held-out log-lik per pair "
                  f"{es_r.score(lab):.4f}")
        torch.manual_seed(0)
        pairs = EStep(d.obs, d.actions, np.arange(len(d)), k, seed=0, max_iterations=5)
        lab, it = pairs.refine(pairs.kmeans_labels())
        print(f"  no episodes  EM NMI {nmi(d.labels, lab):.3f} ({it} iterations)")


def chains(d, k: int, restarts: int) -> None:
    for two_valued in (True, False):
        es = ChainEStep(d.obs, d.actions, d.episode, k, seed=0, restarts=restarts, two_valued=two_valued)
        if not two_valued:
            print("  every action dimension Gaussian:")
        else:
            print(f"  two-valued action dimensions {es.options.binary_dims} logistic, the rest Gaussian:")
        t = time.time()
        starts = [("equal parts", es.equal_parts())] + [(f"random {r}", lab)
                                                        for r, lab in enumerate(es.random_cuts(), 1)]
        best = None
        for name, init in starts:
            lab, it = es.refine(init)
            obj, _ = es.objective(lab)
            print(f"    {name:12s} NMI {nmi(d.labels, lab):.3f}, boundary error "
                  f"{boundary_error(lab, d.labels, d.episode)} steps ({it} iterations), objective {obj:.0f}")
            if best is None or obj > best[0]:
                best = (obj, lab)
        assert best is not None
        print(f"    kept (best objective): NMI {nmi(d.labels, best[1]):.3f}, median boundary error "
              f"{boundary_error(best[1], d.labels, d.episode)} steps  [{time.time() - t:.0f} s]")

if __name__ == "__main__":
    main()
