"""The tables of a sweep: each trial's metrics as one flat row, the summary over seeds, ``results.csv``,
``summary.csv``, ``results.md`` and ``sweep.png``."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from hirl.checkpoint import atomic_write_bytes
from hirl.sweep_plan import PLAN, SECTIONS, Trial, done_marker

NO_MIN = ("matched_intention", "expert_return", "expert_success", "random_return")
"""Lists of numbers whose minimum means nothing (indices, the references)."""
HEADLINE = {"discover": ("coverage", "num_skills", "min_per_skill_success", "segmentation_nmi", "effective_k",
                         "train_env_steps", "train_wall_time_s"),
            "compose": ("hierarchical.full_task_success", "flat.full_task_success",
                        "manual_switch.manual_switch_success", "hierarchical.env_steps", "hierarchical.wall_time")}
"""The metrics the markdown table and the figure show (results.csv has every one)."""


def flatten(metrics: dict[str, Any]) -> dict[str, float]:
    """The numbers of a trial's metrics as one flat row: nested keys joined by '.', a list of numbers as
    KEY_0, KEY_1, ... and min_KEY; texts, matrices and the env's kwargs left out. One section: no prefix."""
    row: dict[str, float] = {}

    def walk(prefix: str, v: Any) -> None:
        if isinstance(v, bool):
            row[prefix] = float(v)
        elif isinstance(v, int | float):
            row[prefix] = float(v)
        elif isinstance(v, dict):
            for k, x in v.items():
                if k != "env_kwargs":
                    walk(f"{prefix}.{k}" if prefix else k, x)
        elif isinstance(v, list) and v and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v):
            head, _, last = prefix.rpartition(".")
            for i, x in enumerate(v):
                row[f"{prefix}_{i}"] = float(x)
            if last not in NO_MIN:
                row[f"{head}.min_{last}" if head else f"min_{last}"] = float(min(v))

    metrics = {k: v for k, v in metrics.items() if k in SECTIONS}
    walk("", metrics if len(metrics) != 1 else next(iter(metrics.values())))
    return row


# ---------------------------------------------------------------------------------------------- the tables
def collect(out: Path, trials: list[Trial], statuses: dict[str, str]) -> list[dict[str, Any]]:
    """One row per trial: its name, status, grid values and every metric (from its own metrics.json)."""
    rows = []
    keys = {k for t in trials for k in t.params}  # a metric of that name is prefixed, not taken for the key
    for t in trials:
        done = done_marker(out / "trials" / t.name)
        row: dict[str, Any] = {"trial": t.name, **t.params}
        if done.exists():
            row["status"] = "ok"
            metrics = json.loads(done.read_text())
            row["code"] = metrics.pop("code", "")
            for k, v in flatten(metrics).items():
                row[f"metrics.{k}" if k in keys else k] = v  # e.g. the scoring's own seed, its lambda_i
        else:
            row["status"] = statuses.get(t.name, "unfinished")
            if row["status"] == "ok":  # Tune stopped it (a signal) before it wrote its metrics
                row["status"] = "unfinished"
        rows.append(row)
    return rows


def _is_seed(key: str) -> bool:
    return key.rpartition(".")[2] == "seed"


def summarize(trials: list[Trial], rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows grouped by their grid values other than the seeds: n, failed, and for each metric its mean, std
    (over the group's finished trials; 0 for one) and min."""
    keys = [k for k in dict.fromkeys(k for t in trials for k in t.params) if not _is_seed(k)]
    metrics = _metric_names(rows)
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(json.dumps([r.get(k) for k in keys], default=str), []).append(r)
    out = []
    for members in groups.values():
        ok = [m for m in members if m["status"] == "ok"]
        s: dict[str, Any] = {k: members[0].get(k) for k in keys}
        s.update(trials=len(members), failed=len(members) - len(ok))
        for m in metrics:
            xs = [r[m] for r in ok if isinstance(r.get(m), float) and math.isfinite(r[m])]
            if xs:
                mean = sum(xs) / len(xs)
                std = math.sqrt(sum((x - mean) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else 0.0
                s.update({f"{m}_mean": mean, f"{m}_std": std, f"{m}_min": min(xs)})
        out.append(s)
    return out


def _metric_names(rows: list[dict[str, Any]]) -> list[str]:
    fixed = {"trial", "status"}
    params = {k for r in rows for k, v in r.items() if not isinstance(v, float)}
    return [k for k in dict.fromkeys(k for r in rows for k in r) if k not in fixed and k not in params]


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    cols = list(dict.fromkeys(k for r in rows for k in r))
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def _num(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.0f}" if abs(v) >= 100 else f"{v:.2f}"
    return "" if v is None else str(v)


def _headline(trials: list[Trial], rows: list[dict[str, Any]]) -> list[str]:
    names = _metric_names(rows)
    two = len(trials[0].values) > 1
    want = [f"{s}.{m}" if two else m for s in trials[0].values for m in HEADLINE[s]]
    return [m for m in want if m in names]


def write_tables(out: Path, trials: list[Trial], rows: list[dict[str, Any]]) -> None:
    """results.csv (every trial, every metric), summary.csv (over seeds), results.md, sweep.png."""
    summary = summarize(trials, rows)
    _write_csv(out / "results.csv", rows)
    _write_csv(out / "summary.csv", summary)
    keys = [k for k in dict.fromkeys(k for t in trials for k in t.params) if not _is_seed(k)]
    head = _headline(trials, rows)
    lines = ["# Sweep results", "", f"Sweep file: `{json.loads((out / PLAN).read_text())['sweep_file']}`; "
             f"{len(rows)} trials, {sum(r['status'] == 'ok' for r in rows)} finished. Every metric of every trial: "
             "`results.csv`; over seeds: `summary.csv`.", "", "## Over seeds: mean ± std (min)", ""]
    lines += ["| " + " | ".join([*keys, "trials", *head]) + " |", "|" + "---|" * (len(keys) + 1 + len(head))]
    for s in summary:
        cells = [_num(s.get(k)) for k in keys] + [f"{s['trials'] - s['failed']}/{s['trials']}"]
        cells += [f"{_num(s[m + '_mean'])} ± {_num(s[m + '_std'])} ({_num(s[m + '_min'])})" if m + "_mean" in s
                  else "" for m in head]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Trials", "", "| " + " | ".join(["trial", "status", *head, "code"]) + " |",
              "|" + "---|" * (3 + len(head))]
    for r in rows:
        lines.append("| " + " | ".join([r["trial"], r["status"], *(_num(r.get(m)) for m in head), r.get("code", "")])
                     + " |")
    atomic_write_bytes(out / "results.md", ("\n".join(lines) + "\n").encode())
    _figure(out / "sweep.png", keys, summary, head)


def _figure(path: Path, keys: list[str], summary: list[dict[str, Any]], head: list[str]) -> None:
    """The first two headline metrics over the first numeric grid key (one line per value of the others), or
    over the groups; mean ± std over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def plotted(m: str) -> str:  # the covered share rather than the count, where the trials report it
        share = m.replace("coverage", "coverage_fraction")
        return share if any(share + "_mean" in s for s in summary) else m

    shown = [plotted(m) for m in head
             if "wall_time" not in m and "env_steps" not in m and not m.endswith("num_skills")][:2]
    fig, axes = plt.subplots(1, max(1, len(shown)), figsize=(5 * max(1, len(shown)), 3.6), squeeze=False)
    xkey = next((k for k in keys if all(isinstance(s.get(k), int | float) and not isinstance(s.get(k), bool)
                                        for s in summary)), None)
    for ax, m in zip(axes[0], shown, strict=False):
        if xkey is not None:
            others = [k for k in keys if k != xkey]
            lines: dict[str, list[dict[str, Any]]] = {}
            for s in summary:
                lines.setdefault(", ".join(f"{k}={_num(s.get(k))}" for k in others), []).append(s)
            for label, ss in lines.items():
                ss = sorted((s for s in ss if m + "_mean" in s), key=lambda s: s[xkey])
                ax.errorbar([s[xkey] for s in ss], [s[m + "_mean"] for s in ss], yerr=[s[m + "_std"] for s in ss],
                            marker="o", capsize=3, label=label or None)
            ax.set_xlabel(xkey)
            if any(lines):
                ax.legend(fontsize=7)
        else:
            ss = [s for s in summary if m + "_mean" in s]
            labels = [", ".join(f"{k}={_num(s.get(k))}" for k in keys) or "all" for s in ss]
            ax.bar(range(len(ss)), [s[m + "_mean"] for s in ss], yerr=[s[m + "_std"] for s in ss], capsize=3)
            ax.set_xticks(range(len(ss)), labels, rotation=30, ha="right", fontsize=7)
        ax.set_ylabel(m)
        ax.set_title(f"{m}: mean ± std over seeds", fontsize=9)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
