"""Variants of the E-step measured against its errors, on demo files, without training: the default's hard EM
keeps a k-means start's mistakes (a policy fitted on an episode explains that episode), so each variant tries
to assign episodes by policies that were not fitted on them. None is the default (docs/results.md, "What was
tried against the E-step's errors").

    python benchmarks/estep_variants.py VARIANT FILE:N:SEED [FILE:N:SEED ...]

Variants:

- ``xfit-pick``: after each start's hard EM, cross-fitted hard EM from its result: the episodes split once in
  two random halves, each half assigned by policies fitted on the other, until no pair changes (or
  ``max_iterations``); the cross-fitted labelling is kept where the E-step's held-out score prefers it;
- ``xfit-once``: after each start's hard EM, one cross-fitted re-assignment (fresh policies fitted on each
  half, 3 x ``fit_steps``), then hard EM again from it;
- ``from-truth``: cross-fitted hard EM started from the hidden labels (each skill's episodes split in two
  intentions), 12 iterations, the purity and the groups' sizes at each: whether the variant keeps a right
  labelling (a diagnostic; the labels are read for nothing else).

Prints, per file, the purity before and after the merge and the segmentation NMI as benchmarks/estep_purity.py
does, and per start the hard EM's and the variant's purity (and held-out scores for ``xfit-pick``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from estep_purity import _purity, _Recording
from sklearn.metrics import normalized_mutual_info_score

from hirl.demos import load_demos
from hirl.options.estep import EStep


def _halves(e: EStep, seed: int) -> np.ndarray:
    """(pairs,) True on the episodes of one of two random halves, the same for every iteration."""
    side = np.zeros(len(e.x), bool)
    for r, i in enumerate(np.random.default_rng([seed, 0xF17]).permutation(len(e.bounds))):
        s, t = e.bounds[i]
        side[s:t] = r % 2 == 1
    return side


def _cross_assign(e: EStep, models: list, side: np.ndarray) -> np.ndarray:
    """Each half's episodes assigned by the policies of the other half (``models[0]`` fitted off ``side``)."""
    ll = np.where(side[:, None], e.pair_log_likelihood(models[0]), e.pair_log_likelihood(models[1]))
    new = e.assign(ll)
    if len(np.unique(new)) < min(e.k, len(e.bounds)):
        new = e._reseed_empty(new, ll)
    return new


def _cross_em(e: EStep, labels: np.ndarray, side: np.ndarray, iterations: int, log=None) -> tuple[np.ndarray, int]:
    models = [e._new_models(), e._new_models()]
    opts = [e._optimizer(m) for m in models]
    it = 0
    for it in range(1, iterations + 1):
        e._fit_many(models[0], opts[0], [np.flatnonzero(~side & (labels == j)) for j in range(e.k)])
        e._fit_many(models[1], opts[1], [np.flatnonzero(side & (labels == j)) for j in range(e.k)])
        new = _cross_assign(e, models, side)
        changed = int((new != labels).sum())
        labels = new
        if log is not None:
            log(it, labels)
        if changed == 0:
            break
    return labels, it


class _Variant(_Recording):
    variant = "xfit-pick"
    skills: np.ndarray
    notes: list[str]

    def refine(self, labels: np.ndarray) -> tuple[np.ndarray, int]:
        base, it = super().refine(labels)
        side = _halves(self, self.seed)
        pur = lambda lab: _purity(lab, self.skills, _firsts(self))[1]  # noqa: E731
        if self.variant == "xfit-pick":
            x, xit = _cross_em(self, base, side, self.max_iterations)
            sb, sx = self.score(base), self.score(x)
            self.notes.append(f"hard EM: {it} iterations, score {sb:.3f}, purity {pur(base):.3f}; cross-fitted: "
                              f"{xit} iterations, score {sx:.3f}, purity {pur(x):.3f}")
            return (x, it + xit) if sx > sb else (base, it)
        held = self.fit_kept_halves(base, side, range(self.k)), self.fit_kept_halves(base, ~side, range(self.k))
        x = _cross_assign(self, list(held), side)
        again, it2 = super().refine(x)
        self.notes.append(f"hard EM: purity {pur(base):.3f}; one cross-fitted pass {pur(x):.3f}; hard EM again "
                          f"({it2} iterations) {pur(again):.3f}")
        return again, it + it2


def _firsts(e: EStep) -> np.ndarray:
    """The index of each episode's first pair."""
    return np.array([s for s, _ in e.bounds])


def _from_truth(d, n: int, seed: int) -> None:
    torch.manual_seed(seed)
    e = EStep(d.obs, d.actions, d.episode, 2 * n, seed=seed, merge_threshold=1.0)
    first = _firsts(e)
    labels = np.empty(len(d.labels), np.int64)
    seen: dict[int, int] = {}
    for s, t in e.bounds:
        y = int(d.labels[s])
        labels[s:t] = 2 * y + seen.get(y, 0) % 2
        seen[y] = seen.get(y, 0) + 1

    def log(it: int, lab: np.ndarray) -> None:
        sizes = np.bincount(lab[first], minlength=e.k).tolist()
        print(f"    iteration {it}: purity {_purity(lab, d.labels, first)[1]:.3f}, episodes per group {sizes}",
              flush=True)

    _cross_em(e, labels, _halves(e, seed), 12, log)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("variant", choices=["xfit-pick", "xfit-once", "from-truth"])
    ap.add_argument("cases", nargs="+", help="FILE:N:SEED, a demo file, its number of skills and the seed")
    args = ap.parse_args()
    for case in args.cases:
        path, n, seed = case.rsplit(":", 2)
        d = load_demos(path)
        print(f"{args.variant} {path} N={n} seed {seed}", flush=True)
        if args.variant == "from-truth":
            _from_truth(d, int(n), int(seed))
            continue
        t = time.time()
        e = _Variant(d.obs, d.actions, d.episode, 2 * int(n), seed=int(seed), merge_threshold=1.0)
        e.variant, e.skills, e.notes = args.variant, d.labels, []
        seg = e.run()
        k0, p0 = _purity(e.before if e.before is not None else seg.labels, d.labels, _firsts(e))
        k1, p1 = _purity(seg.labels, d.labels, _firsts(e))
        nmi = normalized_mutual_info_score(d.labels, seg.labels)
        print(f"  before the merge {k0} groups, purity {p0:.3f}; after {k1}, {p1:.3f}; segmentation NMI {nmi:.2f}; "
              f"merged {seg.merged}; {time.time() - t:.0f} s", flush=True)
        for i, note in enumerate(e.notes):
            print(f"    start {i}: {note}", flush=True)


if __name__ == "__main__":
    main()
