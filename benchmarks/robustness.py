"""The robustness table: discovery on Reacher-N with N = 2..6 targets, ``--intentions N``, every other setting
at its default, 3 seeds, and one extra column with half the demos.

    python benchmarks/robustness.py --out runs/robustness            # runs (or continues) every cell
    python benchmarks/robustness.py --out runs/robustness --table    # only the table of the cells done
    python benchmarks/robustness.py --out runs/robustness --targets 5 6 --seeds 1 --columns all   # some cells

Budget rule: ``--steps-per-target`` (default 500k) env steps per target, i.e. 1M for Reacher-2, as the
docs' Reacher-2 row. Demos: ``--demos-per-target`` (default 100) per target, made once per N by ``hirl
demos`` (seed 0); the half-demos column uses the first half of them. Each cell is an ordinary ``hirl
discover`` output directory run with ``--resume`` where it has a checkpoint, so a killed run continues
where it stopped and a finished cell is skipped; cells run one after the other (one core).

By default the E-step starts from 2N intentions and the policy gets one per behaviour it keeps (the
``intentions`` column); ``--estep-at-n`` passes ``--estep-clusters N`` (the E-step at N, the policy at N).

Writes ``OUT/robustness.md`` and ``OUT/robustness.csv``: per cell the policy's intentions, coverage, min
per-target success (by the matched intention, and where a target has several intentions by g's pick among
them at each start: ``hirl.evaluate``), segmentation NMI, env steps and wall time, and the run's own end-of-run warnings
(``hirl.diagnose``).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

ENV = "hirl/MultiReacher-v0"


def _hirl(*args: str, log: Path) -> int:
    with log.open("a") as f:
        return subprocess.call([sys.executable, "-m", "hirl.cli", *args], stdout=f, stderr=subprocess.STDOUT)


def _half(src: Path, dst: Path) -> None:
    """The first half of each skill's demos of ``src`` (hirl's own HDF5 layout: one group per demo)."""
    with h5py.File(src, "r") as f, h5py.File(dst, "w") as g:
        for k, v in f.attrs.items():
            g.attrs[k] = v
        names = sorted(f["data"].keys(), key=lambda n: int(n.split("_")[-1]))
        by_skill: dict[int, list[str]] = {}
        for n in names:
            by_skill.setdefault(int(f["data"][n].attrs["skill"]), []).append(n)
        keep = [n for ns in by_skill.values() for n in ns[: len(ns) // 2]]
        grp = g.create_group("data")
        for k, v in f["data"].attrs.items():
            grp.attrs[k] = v
        for i, n in enumerate(sorted(keep, key=lambda n: int(n.split("_")[-1]))):
            f.copy(f["data"][n], grp, name=f"demo_{i}")
        grp.attrs["total"] = int(sum(int(f["data"][n].attrs["num_samples"]) for n in keep))


def cells(args: argparse.Namespace) -> list[dict]:
    out = []
    for n in args.targets:
        if "all" in args.columns:
            out += [{"targets": n, "seed": seed, "demos": "all"} for seed in args.seeds]
        if "half" in args.columns:
            out.append({"targets": n, "seed": args.seeds[0], "demos": "half"})
    return out


def run_cell(c: dict, args: argparse.Namespace) -> None:
    root = Path(args.out)
    n = c["targets"]
    demos = root / f"demos_n{n}.hdf5"
    log = root / "robustness.log"
    if not demos.exists():
        _hirl("demos", "--env", ENV, "--env-kwargs", json.dumps({"num_targets": n}), "--episodes",
              str(args.demos_per_target * n), "--seed", "0", "--out", str(demos), "--no-progress", log=log)
    if c["demos"] == "half":
        half = root / f"demos_n{n}_half.hdf5"
        if not half.exists():
            _half(demos, half)
        demos = half
    run = root / f"n{n}_{c['demos']}_s{c['seed']}"
    if (run / "library" / "library.json").exists():
        return
    args_ = ["discover", "--demos", str(demos), "--intentions", str(n), "--steps", str(args.steps_per_target * n),
             "--seed", str(c["seed"]), "--eval-episodes", "50", "--out", str(run), "--no-progress"]
    if args.estep_at_n:
        args_ += ["--estep-clusters", str(n)]
    if (run / "checkpoint.pt").exists():
        args_.append("--resume")
    else:
        args_.append("--force")
    with log.open("a") as f:
        f.write(f"== {run.name}\n")
    _hirl(*args_, log=log)


def table(args: argparse.Namespace) -> None:
    from hirl.demos import load_demos
    from hirl.diagnose import split_warnings
    from hirl.options.library import OptionLibrary

    root = Path(args.out)
    rows = []
    for c in cells(args):
        run = root / f"n{c['targets']}_{c['demos']}_s{c['seed']}"
        if not (run / "library" / "library.json").exists():
            continue
        lib = OptionLibrary.load(run / "library")
        m = lib.metrics
        demos = load_demos(lib.config["demos"])
        rows.append({**c, "intentions": lib.num_options, "coverage": f"{m['coverage']}/{m['num_skills']}",
                     "min_success": round(min(m["per_skill_success"]), 2),
                     "min_success_by_prior": round(min(m.get("per_skill_success_by_prior", m["per_skill_success"])),
                                                   2),
                     "segmentation_nmi": round(m["segmentation_nmi"], 2),
                     "env_steps": m["train_env_steps"], "wall_time_min": round(m["train_wall_time_s"] / 60, 1),
                     "warnings": " / ".join(split_warnings(lib, demos)) or "-"})
    if not rows:
        print("no cell has finished yet")
        return
    with (root / "robustness.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    head = ("| targets | demos | seed | intentions | coverage | min success | min success, g's pick "
            "| segmentation NMI | env steps | wall time (min) | warnings |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        lines.append(f"| {r['targets']} | {r['demos']} | {r['seed']} | {r['intentions']} | {r['coverage']} | "
                     f"{r['min_success']:.2f} | {r['min_success_by_prior']:.2f} | "
                     f"{r['segmentation_nmi']:.2f} | {r['env_steps']} | {r['wall_time_min']} | {r['warnings']} |")
    lines.append("")
    for key, what in (("min_success", "the matched intention's"), ("min_success_by_prior", "g's pick")):
        ok: dict[int, list[bool]] = {}
        for r in rows:
            if r["demos"] == "all":
                n = r["targets"]
                ok.setdefault(n, []).append(r["coverage"] == f"{n}/{n}" and r[key] >= 0.8
                                            and r["segmentation_nmi"] >= 0.9)
        lines.append(f"target met (coverage N/N, min success >= 0.8 by {what}, NMI >= 0.9) on: "
                     + ", ".join(f"N={n}: {sum(v)}/{len(v)} seeds" for n, v in sorted(ok.items())))
    (root / "robustness.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/robustness")
    ap.add_argument("--targets", type=int, nargs="+", default=[2, 3, 4, 5, 6])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--columns", nargs="+", default=["all", "half"], choices=["all", "half"],
                    help="which demo columns to run or tabulate: all the demos (each seed), half (the first seed)")
    ap.add_argument("--steps-per-target", type=int, default=500_000)
    ap.add_argument("--demos-per-target", type=int, default=100)
    ap.add_argument("--estep-at-n", action="store_true", help="the E-step at N intentions (--estep-clusters N)")
    ap.add_argument("--table", action="store_true", help="only write the table of the cells done")
    args = ap.parse_args()
    Path(args.out).mkdir(parents=True, exist_ok=True)
    if not args.table:
        for c in sorted(cells(args), key=lambda c: (c["seed"] if c["demos"] == "all" else 9, c["targets"])):
            run_cell(c, args)
    table(args)


if __name__ == "__main__":
    np.set_printoptions(precision=2)
    main()
