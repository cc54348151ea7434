"""Behaviour cloning on half of each skill's demo episodes, scored on the other half: how well a cloned policy
generalises to episodes it was not fitted on, with its inputs normalised by the demos' statistics (as discover's
policy normalises them), raw, normalised with Gaussian noise on the states (``--bc-obs-noise``), normalised
but for some dimensions left raw, or normalised with each std floored at the median of the dimensions' stds
(discover's ``--obs-std-floor 1``). A diagnostic: it reads the demos' hidden skill labels on purpose (one policy
per skill), as ``imitation_ceiling.py`` does; nothing here trains a library.

    python benchmarks/bc_generalisation.py FILE [FILE ...] [--noise 0.3] [--raw-dims 8:16] [--median-floor]
        [--steps 3000]

Per file and variant: the mean squared error of the policy's action on the pairs of the episodes it was fitted
on and on the held-out episodes (the mean over the skills), and their ratio. The policy is discover's actor's
shape (64 x 64 tanh MLP), fitted by Adam (lr 1e-3, 256 pairs a step) on the mean squared error; seed 0.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from hirl.demos import load_demos
from hirl.options.features import median_std_floor


def fit_and_score(obs: np.ndarray, act: np.ndarray, train: np.ndarray, test: np.ndarray, *, steps: int,
                  noise: float, seed: int = 0) -> tuple[float, float]:
    """MSE on the train and held-out pairs of an MLP fitted on ``train`` (``obs`` already scaled as wanted);
    ``noise``: Gaussian noise of that many (scaled) units on each drawn state."""
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    x, a = torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(act, dtype=torch.float32)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 64), torch.nn.Tanh(), torch.nn.Linear(64, 64),
                              torch.nn.Tanh(), torch.nn.Linear(64, a.shape[1]))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    rows = np.flatnonzero(train)
    for _ in range(steps):
        b = rng.choice(rows, 256)
        xb = x[b] + noise * torch.as_tensor(rng.standard_normal((len(b), x.shape[1])), dtype=torch.float32)
        loss = (net(xb) - a[b]).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return (float((net(x[train]) - a[train]).pow(2).mean()), float((net(x[test]) - a[test]).pow(2).mean()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+", type=Path)
    ap.add_argument("--noise", type=float, default=0.3, help="the noise variant's std, in demo stds")
    ap.add_argument("--raw-dims", default=None, help="START:STOP, dimensions the last variant leaves raw")
    ap.add_argument("--median-floor", action="store_true",
                    help="add a variant whose stds are floored as --obs-std-floor 1 floors them")
    ap.add_argument("--steps", type=int, default=3000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    print("| demos | inputs | MSE, fitted episodes | MSE, held-out episodes | ratio |")
    print("|---|---|---|---|---|")
    for path in args.files:
        d = load_demos(path)
        obs = d.obs.astype(np.float64)
        mean, std = obs.mean(0), np.maximum(obs.std(0, ddof=1), 1e-3)
        variants = [("normalised", (obs - mean) / std, 0.0), ("raw", obs, 0.0),
                    (f"normalised, noise {args.noise:g}", (obs - mean) / std, args.noise)]
        if args.raw_dims:
            lo, hi = (int(v) for v in args.raw_dims.split(":"))
            part = (obs - mean) / std
            part[:, lo:hi] = obs[:, lo:hi]
            variants.append((f"normalised but dims {lo}:{hi} raw", part, 0.0))
        if args.median_floor:
            floor = median_std_floor(std, 1.0)  # discover's --obs-std-floor 1 (std: already floored at 1e-3)
            variants.append(("normalised, stds floored at their median", (obs - mean) / np.maximum(std, floor), 0.0))
        for name, x, noise in variants:
            scores = []
            split = np.random.default_rng(0)
            for k in np.unique(d.labels):
                eps = np.unique(d.episode[d.labels == k])
                split.shuffle(eps)
                train, test = np.isin(d.episode, eps[: len(eps) // 2]), np.isin(d.episode, eps[len(eps) // 2:])
                scores.append(fit_and_score(x, d.actions, train, test, steps=args.steps, noise=noise))
            tr, te = np.mean(scores, 0)
            print(f"| {path.name} | {name} | {tr:.4f} | {te:.4f} | {te / tr:.2f} |", flush=True)


if __name__ == "__main__":
    main()
