"""The robustness table from a sweep's kept metrics: discovery on Reacher-N (N = 2..6) in five columns of demos
(all, half, a quarter: ``benchmarks/sweeps/robustness.toml``; rough and stress: ``robustness_rough.toml``) and the
other envs with half the demos (``robustness_envs.toml``), 3 seeds each.

    python benchmarks/robustness.py [KEPT ...]   # default: benchmarks/results/sweeps/robustness{,_rough,_envs}
    python benchmarks/robustness.py KEPT ... --against BASE ...   # each cell as BASE's -> KEPT's

``KEPT`` is a folder of kept trials (``benchmarks/keep_metrics.py``) or a sweep's ``--out`` (its ``trials/``).
Prints one markdown row per trial label: per seed the coverage, the worst skill, segmentation NMI and the
effective K (`hirl evaluate`'s: the intentions the library's labelling of the demos uses,
those that act alike counted once), and how many seeds meet the target: coverage N/N, worst skill >= 0.8, NMI >= 0.9.
With ``--against``, the trials of both sets, each cell the worst skill and NMI of the base's run and then of
this one's (the same trial and seed), and the seeds at the target in each.

The worst skill is each skill's success as the library serves it: by its single matched intention, or, where
the skill has two or more intentions (its demos in two styles: each of those intentions does that skill more
than any other), by g(i|s)'s pick among them at each start (``per_skill_success_by_prior``, ``hirl.evaluate``).
A skill that only g's pick brings to 0.8 is marked.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent / "results" / "sweeps"
TARGET_SUCCESS, TARGET_NMI = 0.8, 0.9
COLUMNS = ("all", "half", "quarter", "rough", "stress")


def trial_metrics(folder: Path) -> dict[str, dict]:
    """{trial name: its discover metrics (with the commit under "code")}."""
    out = {}
    # a sweep's --out holds its trials under trials/ (and its own sweep.json); a kept folder, one file per trial
    files = sorted(folder.glob("trials/*/metrics.json")) if (folder / "trials").is_dir() else sorted(
        folder.glob("*.json"))
    for f in files:
        m = json.loads(f.read_text())
        name = f.stem if f.name != "metrics.json" else f.parent.name
        out[name] = {**m["discover"], "code": m.get("code")}
    return out


def served(m: dict) -> tuple[list[float], list[bool]]:
    """Each skill's success as the library serves it, and whether g's pick among its styles' intentions was
    needed to reach the target (module docstring)."""
    rows = m["success_matrix"]  # intentions x skills
    single = m["per_skill_success"]
    by_prior = m.get("per_skill_success_by_prior") or single
    out, by_pick = [], []
    for k, s in enumerate(single):
        styles = sum(1 for r in rows if max(r) > 0 and max(range(len(r)), key=r.__getitem__) == k)
        v = by_prior[k] if styles > 1 else s
        out.append(v)
        by_pick.append(styles > 1 and s < TARGET_SUCCESS <= v)
    return out, by_pick


def meets(m: dict) -> bool:
    worst = min(served(m)[0])
    return m["coverage"] == m["num_skills"] and worst >= TARGET_SUCCESS and m["segmentation_nmi"] >= TARGET_NMI


def cell(m: dict) -> str:
    vals, by_pick = served(m)
    k = min(range(len(vals)), key=vals.__getitem__)
    worst = f"{vals[k]:.2f}" + (" (g's pick)" if any(by_pick) else "")
    text = f"{m['coverage']}/{m['num_skills']}, {worst}, {m['segmentation_nmi']:.2f}, K {m['effective_k']}"
    return f"**{text}**" if meets(m) else text


def _order(label: str) -> tuple:
    n = re.match(r"n(\d+)-(\w+)", label)
    return (0, COLUMNS.index(n.group(2)), int(n.group(1))) if n else (1, 0, label)


def _by_label(folders: list[Path]) -> tuple[dict[str, dict[int, dict]], set[str]]:
    """{trial label: {seed: metrics}} over the kept folders, and the commits they were trained at."""
    trials: dict[str, dict] = {}
    for folder in folders:
        if folder.exists():
            trials.update(trial_metrics(folder))
    by_label: dict[str, dict[int, dict]] = {}
    for name, m in trials.items():
        label, seed = name.rsplit(",seed=", 1)
        by_label.setdefault(label, {})[int(seed)] = m
    return by_label, {str(m["code"]) for m in trials.values()}


def short(m: dict) -> str:
    """The worst skill as served (marked where only g's pick reaches the target) and the segmentation NMI."""
    vals, by_pick = served(m)
    text = f"{min(vals):.2f}" + (" (g)" if any(by_pick) else "") + f", {m['segmentation_nmi']:.2f}"
    return f"**{text}**" if meets(m) else text


def compare(by_label: dict[str, dict[int, dict]], base: dict[str, dict[int, dict]]) -> None:
    """One row per trial both sets hold: per seed the base's cell -> this one's, and the seeds at the target."""
    seeds = sorted({s for runs in by_label.values() for s in runs})
    print("| trial | " + " | ".join(f"seed {s}" for s in seeds) + " | seeds at the target |")
    print("|---|" + "---|" * len(seeds) + "---|")
    for label in sorted(set(by_label) & set(base), key=_order):
        runs, was = by_label[label], base[label]
        cells = [f"{short(was[s])} → {short(runs[s])}" if s in runs and s in was else "–" for s in seeds]
        both = [s for s in seeds if s in runs and s in was]
        print(f"| {label} | " + " | ".join(cells) + f" | {sum(meets(was[s]) for s in both)} → "
              f"{sum(meets(runs[s]) for s in both)} of {len(both)} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("kept", nargs="*", type=Path, default=[ROOT / "robustness", ROOT / "robustness_rough",
                                                              ROOT / "robustness_envs"])
    ap.add_argument("--against", nargs="+", type=Path, default=None,
                    help="kept folders of the base each cell is compared with")
    args = ap.parse_args()
    by_label, codes = _by_label(args.kept)
    if args.against:
        base, base_codes = _by_label(args.against)
        print("cell: the worst skill and segmentation NMI, the base's -> this one's; **bold**: the target met")
        print(f"base at {', '.join(sorted(base_codes))}; this at {', '.join(sorted(codes))}\n")
        compare(by_label, base)
        return
    seeds = sorted({s for runs in by_label.values() for s in runs})
    print("cell: coverage, worst skill, segmentation NMI, the effective K; **bold**: the target met")
    print(f"hirl at {', '.join(sorted(codes))}\n")
    print("| trial | " + " | ".join(f"seed {s}" for s in seeds) + " | seeds at the target |")
    print("|---|" + "---|" * len(seeds) + "---|")
    for label in sorted(by_label, key=_order):
        runs = by_label[label]
        cells = [cell(runs[s]) if s in runs else "–" for s in seeds]
        print(f"| {label} | " + " | ".join(cells) + f" | {sum(meets(m) for m in runs.values())} of {len(runs)} |")


if __name__ == "__main__":
    main()
