"""Keep a sweep's measured results in the repository: each finished trial's metrics.json (a few KB: success
matrix, coverage, NMI, composition, timings; ``code``: the hirl commit it ran at) copied from the sweep's folder into
``benchmarks/results/sweeps/NAME/<trial>.json``, so the tables in docs/ survive a fresh checkout.

    python benchmarks/keep_metrics.py SWEEP_OUT NAME

``SWEEP_OUT`` is a ``hirl sweep --out`` folder. A trial without its metrics.json (not finished) is left out
and named. A kept file is replaced in place; trials kept earlier and not in this sweep stay.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hirl.checkpoint import atomic_write_bytes

ROOT = Path(__file__).resolve().parent / "results" / "sweeps"


def keep(sweep: Path, name: str, root: Path = ROOT) -> tuple[list[str], list[str]]:
    """(the trials kept, those left out: not finished)."""
    trials = sweep / "trials"
    if not trials.is_dir():
        print(f"error: {sweep}: not a hirl sweep folder (no trials/); pass the sweep's --out", file=sys.stderr)
        raise SystemExit(2)
    dest = root / name
    dest.mkdir(parents=True, exist_ok=True)
    kept, left = [], []
    for trial in sorted(p for p in trials.iterdir() if p.is_dir()):
        m = trial / "metrics.json"
        if not m.exists():
            left.append(trial.name)
            continue
        json.loads(m.read_text())  # a whole file, not one cut off mid-write
        atomic_write_bytes(dest / f"{trial.name}.json", m.read_bytes())
        kept.append(trial.name)
    return kept, left


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sweep", type=Path)
    ap.add_argument("name")
    args = ap.parse_args()
    kept, left = keep(args.sweep, args.name)
    print(f"kept {len(kept)} trials in {ROOT / args.name}" + (f"; not finished: {', '.join(left)}" if left else ""))


if __name__ == "__main__":
    main()
