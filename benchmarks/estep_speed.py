"""The E-step's time beside the E-step of an earlier commit, side by side in one process, on demo files: each case
runs both E-steps (as a run calls them: from 2N intentions, merge threshold 1) ``--repeat`` times, in turn and
in alternating order (this machine's speed drifts from minute to minute), and prints the median wall clock of
each, the median and range of the ratios of the pairs, and whether the two labellings are the same.

    python benchmarks/estep_speed.py FILE:N [FILE:N ...] [--seeds 0] [--before REV] [--repeat 1]

``--before``: the commit whose ``hirl/options/estep.py`` is the baseline (default 0388078, whose policies use
torch's tanh and a foreach Adam); the rest of hirl is this tree's. Also prints the activation alone: torch's
tanh against the E-step's on a (12, 256, 64) batch, the shape of a Reacher-6 fit's hidden layer.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np
import torch

from hirl.demos import load_demos
from hirl.options import estep as now

ROOT = Path(__file__).resolve().parent.parent


def _module_at(rev: str) -> ModuleType:
    """``hirl/options/estep.py`` as it was at ``rev``, imported under another name."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:hirl/options/estep.py"], check=True,
                         capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / f"estep_{rev}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(f"estep_{rev}", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _per_call(fn, x: torch.Tensor, n: int = 500) -> float:
    fn(x)
    t = time.perf_counter()
    for _ in range(n):
        fn(x)
    return (time.perf_counter() - t) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cases", nargs="+", help="FILE:N, a demo file and its number of skills")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--before", default="0388078")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    before = _module_at(args.before)
    x = torch.randn(12, 256, 64)
    t_torch, t_now = _per_call(torch.tanh, x), _per_call(now.tanh, x)
    print(f"activation on (12, 256, 64): torch.tanh {t_torch:.0f} us, the E-step's {t_now:.0f} us "
          f"({t_torch / t_now:.1f}x); largest difference {float((torch.tanh(x) - now.tanh(x)).abs().max()):.1e}")
    print(f"| demos | N | seed | E-step at {args.before} (s) | E-step here (s) | ratio (median, range) | same labels |")
    print("|---|---|---|---|---|---|---|")
    for case in args.cases:
        path, n = case.rsplit(":", 1)
        d = load_demos(path)
        for seed in args.seeds:
            times: dict[str, list[float]] = {"before": [], "now": []}
            labels: dict[str, np.ndarray] = {}
            for r in range(args.repeat):
                for name, mod in (("before", before), ("now", now))[:: 1 if r % 2 == 0 else -1]:
                    t = time.perf_counter()
                    e = mod.EStep(d.obs, d.actions, d.episode, 2 * int(n), seed=seed, merge_threshold=1.0,
                                  merge_floor=int(n))
                    labels[name] = e.run().labels
                    times[name].append(time.perf_counter() - t)
            tb, tn = float(np.median(times["before"])), float(np.median(times["now"]))
            ratios = np.array(times["before"]) / np.array(times["now"])
            same = "yes" if np.array_equal(labels["before"], labels["now"]) else (
                f"no ({int((labels['before'] != labels['now']).sum())} pairs differ)")
            spread = f"{np.median(ratios):.2f} ({ratios.min():.2f}-{ratios.max():.2f})"
            print(f"| {Path(path).name} | {n} | {seed} | {tb:.1f} | {tn:.1f} | {spread} | {same} |", flush=True)


if __name__ == "__main__":
    sys.exit(main())
