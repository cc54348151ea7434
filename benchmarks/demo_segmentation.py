"""How well can single (s, a) pairs of a demo file be segmented by skill, without and with the labels?

    python benchmarks/demo_segmentation.py runs/seg/demos.hdf5 --restarts 4

Prints the NMI with the file's hidden skill labels of three segmentations, K = number of skills:

- ``gmm``: a full-covariance Gaussian mixture over the standardised (s, a) pairs (what ``hirl discover
  --segment gmm`` warm-starts from; sklearn), best of ``--restarts``;
- ``mlr``: a mixture of linear-Gaussian regressions of a on s (EM, one restart per seed; each
  component is an affine policy a = W s + b with diagonal noise), so pairs group by how the action
  depends on the state, not by where the state is;
- ``logistic``: a *supervised* logistic regression on the labels (fitted and scored on the same pairs),
  the upper bound of what a posterior p(i | s, a) could read from single pairs.

No labels are used by the first two; they are read only to score.
"""

from __future__ import annotations

import argparse

import numpy as np
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import normalized_mutual_info_score as nmi

from hirl.demos import load_demos
from hirl.options.warmstart import gmm_segments


def mixture_of_regressions(obs: np.ndarray, act: np.ndarray, k: int, seed: int, iters: int = 200,
                           ridge: float = 1e-3) -> tuple[np.ndarray, float]:
    """EM for a K-component mixture of affine-Gaussian regressions a | s; (hard assignment, log-likelihood)."""
    x = (obs - obs.mean(0)) / (obs.std(0) + 1e-6)
    phi = np.concatenate([x, np.ones((len(x), 1))], 1)
    resp = np.random.default_rng(seed).dirichlet(np.ones(k), size=len(x))
    total = -np.inf
    for _ in range(iters):
        ll = np.empty((len(x), k))
        for c in range(k):
            w = resp[:, c]
            gram = (phi * w[:, None]).T @ phi + ridge * np.eye(phi.shape[1])
            coef = np.linalg.solve(gram, (phi * w[:, None]).T @ act)
            err = act - phi @ coef
            var = (w[:, None] * err**2).sum(0) / w.sum() + 1e-4
            ll[:, c] = np.log(w.mean() + 1e-12) - 0.5 * (np.log(2 * np.pi * var) + err**2 / var).sum(1)
        top = ll.max(1, keepdims=True)
        norm = np.log(np.exp(ll - top).sum(1, keepdims=True)) + top
        total = float(norm.sum())
        resp = np.exp(ll - norm)
    return resp.argmax(1), total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("demos")
    ap.add_argument("--restarts", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    d = load_demos(args.demos)
    obs, act, y = d.obs.astype(np.float64), d.actions.astype(np.float64), d.labels
    if (y < 0).any():
        raise SystemExit(f"{args.demos}: some pairs have no hidden label; nothing to score against")
    k = len(d.skill_names)
    counts = dict(zip(d.skill_names, np.bincount(y, minlength=k).tolist(), strict=True))
    print(f"{args.demos}: {len(y)} pairs, skills {counts}")
    g = gmm_segments(d.obs, d.actions, k, args.seed, n_init=args.restarts)
    print(f"gmm       NMI {nmi(y, g):.3f}")
    fits = [mixture_of_regressions(obs, act, k, args.seed + r) for r in range(args.restarts)]
    for r, (z, ll) in enumerate(fits):
        sizes = np.bincount(z, minlength=k).tolist()
        print(f"mlr  #{r}   NMI {nmi(y, z):.3f}   log-likelihood {ll:.0f}   sizes {sizes}")
    best = max(fits, key=lambda f: f[1])[0]
    print(f"mlr best  NMI {nmi(y, best):.3f}")
    z = np.concatenate([obs, act], 1)
    z = (z - z.mean(0)) / (z.std(0) + 1e-6)
    sup = LogisticRegression(max_iter=2000).fit(z, y).predict(z)
    print(f"logistic  NMI {nmi(y, sup):.3f}   (supervised: uses the labels)")


if __name__ == "__main__":
    main()
