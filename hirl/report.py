"""Figures that mirror the paper's, and a markdown report, from one or more option libraries.

- ``final_positions.png`` (Fig. 3): for a few seeded scenes, the targets (crosses) and where each
  intention's stochastic rollouts end (circles, one colour per intention); one column per library, so
  a run with the intention cost and its lambda_I = 0 baseline sit side by side.
- ``rewards_per_intention.png`` (Fig. 4 left, 5): each skill's true return of the episodes run under
  each intention during training (scoring only; training never saw it).
- ``heatmap.png`` (Fig. 4 right): where the effector went, per intention, in one scene.
- ``training.png``: the paper's two instability signs, discriminator accuracy and posterior loss.
- ``time_lapse.png`` and ``switch.gif`` (Fig. 6, chained tasks such as the gripper-pusher): the manual
  switch -- the grasp intention until grasped, then the push intention -- and its success rate.
- ``report.md``: the metrics table of each library and the figures.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import itertools

import matplotlib.pyplot as plt
import numpy as np
import torch

from hirl.checkpoint import atomic_write_bytes
from hirl.config import HELD_OUT_SEED
from hirl.evaluate import format_table
from hirl.options.library import OptionLibrary, library_dir
from hirl.report_video import agent_video, time_lapse
from hirl.rollouts import EnvPool, run_policy_batch
from hirl.spawn import start

COLORS = list(plt.get_cmap("tab10").colors)  # type: ignore[attr-defined]


def _label(lib: OptionLibrary) -> str:
    c = lib.config
    prior = "g(i|s)" if lib.prior is not None else "uniform p(i)"
    parts = [f"λ_I={c.get('lambda_i')} ({lib.generator}, {prior})"]
    if c.get("bc_steps"):
        seg = c.get("segment", "none")
        parts.append(f"warm start {c['bc_steps']}" + (f" ({seg})" if seg != "none" else ""))
    if c.get("bc_codes"):
        parts.append(f"BC codes: {c['bc_codes']}")
    return ", ".join(parts)


def _codes(lib: OptionLibrary) -> list[np.ndarray]:
    """Every category, or 5 codes of a continuous intention (-1, -0.5, 0, 0.5, 1: the BC term's, which hold
    the anchors of 2 groups)."""
    return lib.intention.evaluation_points(per_dim=5 if not lib.intention.categorical else 11)


def _code_color(lib: OptionLibrary, i: int, code: np.ndarray):
    if lib.intention.categorical:
        return COLORS[i % len(COLORS)]
    return plt.get_cmap("coolwarm")((float(code[0]) + 1) / 2)


def _stochastic(lib: OptionLibrary):
    return lambda o, c: lib.act_codes(o, c, deterministic=False)


def _square(ax, pts: np.ndarray, pad: float = 0.1) -> None:
    """Equal, square limits around ``pts``."""
    lo, hi = pts.min(0), pts.max(0)
    c, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) * (1 + pad) + 1e-3
    ax.set_xlim(c[0] - half, c[0] + half)
    ax.set_ylim(c[1] - half, c[1] + half)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _pools(libs: list[OptionLibrary]) -> dict[int, EnvPool]:
    """One pool of envs per env spec (id and kwargs), for every library on it: a robosuite env costs ~0.2 s to
    build and as much to close, and the figures run a dozen batches. Exact: each episode starts from a seeded
    reset."""
    by_spec: dict[str, EnvPool] = {}
    pools: dict[int, EnvPool] = {}
    for lib in libs:
        spec = json.dumps([lib.env_id, lib.env_kwargs], sort_keys=True, default=str)
        pools[id(lib)] = by_spec.setdefault(spec, EnvPool(lib.make_env))
    return pools


def final_positions(libs: list[OptionLibrary], path: Path, *, scenes: int = 3, episodes: int = 8,
                    seed: int = 20_000, pools: dict[int, EnvPool] | None = None) -> Path:
    fig, axes = plt.subplots(scenes, len(libs), figsize=(3.2 * len(libs), 3.2 * scenes), squeeze=False)
    for col, lib in enumerate(libs):
        codes = _codes(lib)
        for row in range(scenes):
            ax = axes[row, col]
            r = run_policy_batch(pools[id(lib)] if pools else lib.make_env, _stochastic(lib), codes, episodes,
                                 seed + row, same_scene=True)
            tg = np.asarray(r.scenes[0].get("targets", []))
            for j, t in enumerate(tg):
                ax.scatter(t[0], t[1], marker="x", s=90, color="k", zorder=3)
                ax.annotate(str(j), (t[0], t[1]), textcoords="offset points", xytext=(4, 4), fontsize=8)
            for p, code in enumerate(codes):
                end = r.effector[p, :, -1]
                ax.scatter(end[:, 0], end[:, 1], s=22, alpha=0.8, color=_code_color(lib, p, code),
                           label=f"i={p}" if lib.intention.categorical else f"i={code[0]:+.1f}")
            pts = np.concatenate([r.effector[:, :, -1].reshape(-1, 2), tg.reshape(-1, 2)])
            pts = pts[np.isfinite(pts).all(-1)]
            _square(ax, pts)
            if row == 0:
                ax.set_title(_label(lib), fontsize=9)
        axes[0, col].legend(fontsize=6, loc="lower left", ncol=2)
    sep = "\n" if len(libs) == 1 else " "  # one column is too narrow for the title on one line
    fig.suptitle(f"final effector position per intention{sep}(crosses: targets)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def rewards_per_intention(libs: list[OptionLibrary], path: Path, bins: int = 30) -> Path | None:
    usable = [lib for lib in libs if lib.history.get("episode_returns") and lib.intention.categorical]
    if not usable:
        return None
    k = len(usable[0].skill_names)
    fig, axes = plt.subplots(1, len(usable), figsize=(4.5 * len(usable), 3.3), squeeze=False)
    for col, lib in enumerate(usable):
        h = lib.history
        steps = np.asarray(h["episode_steps"])
        code = np.asarray(h["episode_code"]).argmax(1)
        ret = np.asarray(h["episode_returns"])
        edges = np.linspace(0, steps.max() + 1, bins + 1)
        mid = 0.5 * (edges[1:] + edges[:-1])
        ax = axes[0, col]
        for i in range(lib.intention.num_intentions):
            for s in range(k):
                vals = [ret[(code == i) & (steps >= a) & (steps < b), s].mean()
                        if np.any((code == i) & (steps >= a) & (steps < b)) else np.nan
                        for a, b in itertools.pairwise(edges)]
                ax.plot(mid, vals, color=COLORS[i % 10], ls=["-", "--", ":", "-."][s % 4],
                        label=f"i={i}, {lib.skill_names[s]}")
        ax.set_xlabel("env steps")
        ax.set_ylabel("true return of skill (scoring only)")
        ax.set_title(_label(lib), fontsize=9)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def heatmap(lib: OptionLibrary, path: Path, *, episodes: int = 40, seed: int = 20_000,
            pool: EnvPool | None = None) -> Path:
    codes = lib.intention.evaluation_points(per_dim=3)
    r = run_policy_batch(pool or lib.make_env, _stochastic(lib), codes, episodes, seed, same_scene=True)
    eff = r.effector
    finite = eff[np.isfinite(eff).all(-1)]
    lo, hi = finite.min(0) - 0.02, finite.max(0) + 0.02
    fig, axes = plt.subplots(1, len(codes), figsize=(3.2 * len(codes), 3.2), squeeze=False)
    tg = np.asarray(r.scenes[0].get("targets", []))
    for p, _code in enumerate(codes):
        pts = eff[p].reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(-1)]
        ax = axes[0, p]
        ax.hist2d(pts[:, 0], pts[:, 1], bins=40, range=[[lo[0], hi[0]], [lo[1], hi[1]]], cmap="magma")
        for t in tg:
            ax.scatter(t[0], t[1], marker="x", color="cyan", s=60)
        ax.set_title(f"intention {p}", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"visited effector positions, one scene, {episodes} stochastic rollouts each", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def training_curves(libs: list[OptionLibrary], path: Path) -> Path | None:
    usable = [lib for lib in libs if lib.history.get("steps")]
    if not usable:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for i, lib in enumerate(usable):
        h = lib.history
        axes[0].plot(h["steps"], h["disc_accuracy"], color=COLORS[i], label=_label(lib))
        axes[1].plot(h["steps"], h["posterior_loss"], color=COLORS[i], label=_label(lib))
    axes[0].set_title("discriminator accuracy (high = D wins)", fontsize=9)
    axes[1].set_title("posterior loss (high/rising = collapse)", fontsize=9)
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def library_figures(libs: list[OptionLibrary], out: Path, *, episodes: int = 10,
                    seed: int = 20_000) -> list[tuple[str, Path | None]]:
    """The report's figures of the libraries (the first is the main one): paper Fig. 3 and 4, the instability
    signs and, for chained tasks, the manual switch's time lapse and video; [(title, file or None)]."""
    pools = _pools(libs)
    # the figures' stochastic rollouts draw from torch's RNG: seeded here (the caller's state kept), so the
    # same libraries give the same figures
    try:
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            figs: list[tuple[str, Path | None]] = [
                ("Final positions per intention (paper Fig. 3)",
                 final_positions(libs, out / "final_positions.png", episodes=episodes, seed=seed, pools=pools)),
                ("True reward per intention over training (paper Fig. 4 left)",
                 rewards_per_intention(libs, out / "rewards_per_intention.png")),
                ("Effector heatmap per intention (paper Fig. 4 right)",
                 heatmap(libs[0], out / "heatmap.png", seed=seed, pool=pools[id(libs[0])])),
                ("Instability signs", training_curves(libs, out / "training.png")),
            ]
    finally:
        for pool in set(pools.values()):  # (libraries on one env spec share theirs)
            pool.close()
    from hirl.switching import full_task_kwargs, matched_intentions

    if full_task_kwargs(libs[0]) is not None and libs[0].metrics:
        title = "Manual switch, " + " then ".join(libs[0].skill_names) + " (paper Fig. 6); video: switch.gif"
        try:
            matched_intentions(libs[0])
        except ValueError as exc:  # a skill no intention does: there is no switch to show
            print(f"report: no manual-switch figure: {exc}", file=sys.stderr)
            figs.append((title, None))
        else:
            figs.append((title, time_lapse(libs[0], out / "time_lapse.png", out / "switch.gif",
                                           seed=seed + HELD_OUT_SEED)))
    return figs


FIGURES_FILE = "figures.json"
"""Where :func:`start_library_figures`'s process lists the figures it wrote ([[title, file name or null]])."""


def _load_libraries(library_dirs: Sequence[str | os.PathLike[str]]) -> list[OptionLibrary]:
    return [OptionLibrary.load(library_dir(d)) for d in library_dirs]


def start_library_figures(library_dirs: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str], *,
                          episodes: int = 10, seed: int = 20_000, nice: int = 19) -> Any:
    """:func:`library_figures` in a spawned process at a lower priority (``nice``), listed in ``out/figures.json``:
    ``hirl run`` draws them while the composition trains. Pass the process to ``write_report(figures=...)``."""
    return start(_figures_in_process, [str(d) for d in library_dirs], str(out), episodes, seed,
                 name="hirl-report-figures", nice=nice)


def _figures_in_process(library_dirs: list[str], out: str, episodes: int, seed: int) -> None:
    torch.set_num_threads(1)
    path = Path(out)
    path.mkdir(parents=True, exist_ok=True)
    figs = library_figures(_load_libraries(library_dirs), path, episodes=episodes, seed=seed)
    listed = [[title, p.name if p is not None else None] for title, p in figs]
    atomic_write_bytes(path / FIGURES_FILE, json.dumps(listed).encode())


def _figures_of(proc: Any, out: Path) -> list[tuple[str, Path | None]]:
    """The figures :func:`start_library_figures`'s process ``proc`` drew into ``out`` (waits for it)."""
    from hirl.errors import HirlError

    proc.join()
    listed = out / FIGURES_FILE
    if proc.exitcode != 0 or not listed.exists():
        raise HirlError(f"report {out}: the process drawing the figures failed (exit code {proc.exitcode}; its "
                        "message is above)")
    figs = [(t, out / p if p is not None else None) for t, p in json.loads(listed.read_text())]
    listed.unlink()
    return figs


def write_report(library_dirs: list[str | os.PathLike[str]], out: str | os.PathLike[str], *, episodes: int = 10,
                 seed: int = 20_000, switch_episodes: int = 100,
                 compose: str | os.PathLike[str] | None = None, figures: Any = None) -> Path:
    """report.md with the paper's figures for the libraries (the first is the main one), the manual switch
    for chained tasks and, with ``compose`` (a `hirl compose` output directory), the composition results
    and a video of the composed agent. ``figures``: the process of :func:`start_library_figures` for these
    libraries, ``out``, ``episodes`` and ``seed``, whose figures are taken instead of drawn here."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    libs = _load_libraries(library_dirs)
    figs = _figures_of(figures, out) if figures is not None else library_figures(libs, out, episodes=episodes,
                                                                                 seed=seed)
    from hirl.switching import full_task_kwargs, manual_switch_or_why_not

    switch: dict[str, Any] | None = None
    if full_task_kwargs(libs[0]) is not None and libs[0].metrics:
        # the composition scored the manual switch on its own episodes already: that one, else score it here
        composed = Path(compose) / "summary.json" if compose is not None else None
        done = json.loads(composed.read_text()).get("manual_switch", {}) if composed and composed.exists() else {}
        switch = done if "manual_switch_success" in done or "skipped" in done else manual_switch_or_why_not(
            libs[0], episodes=switch_episodes, seed=seed + HELD_OUT_SEED, progress=True)
    lines = ["# hirl report", ""]
    if switch is not None and "skipped" in switch:
        lines += [f"Manual switch on the full task: not scored ({switch['skipped']}).", ""]
    elif switch is not None:
        lines += [f"Manual switch on the full task ({switch['manual_switch_task']}): success "
                  f"{switch['manual_switch_success']:.2f} over {switch['manual_switch_episodes']} episodes "
                  f"(seeds {switch['manual_switch_seed']}..), intentions {switch['manual_switch_plan']}, "
                  f"switched in {switch['switched_fraction']:.2f} of them.", ""]
    summary: list[dict[str, Any]] = []
    for lib in libs:
        lines += [f"## {lib.path}", ""]
        if lib.metrics:
            lines += ["```", format_table(lib.metrics), "```", ""]
            summary.append({"library": lib.path, **{k: lib.metrics.get(k) for k in (
                "lambda_i", "coverage", "num_skills", "per_skill_success", "min_normalized_return",
                "generation_nmi", "behaviour_nmi", "segmentation_nmi", "pair_nmi", "success_matrix",
                "matched_intention", "train_env_steps", "train_wall_time_s")}, "prior": lib.prior is not None})
        else:
            lines += ["(no metrics stored; run `hirl evaluate`)", ""]
    for title, p in figs:
        if p is not None:
            lines += [f"## {title}", "", f"![{title}]({p.name})", ""]
    if compose is not None:
        lines += compose_section(Path(compose), out)
    if switch is not None and summary:
        summary[0].update(switch)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def compose_section(compose_dir: Path, out: Path) -> list[str]:
    """Markdown lines: the composed agent beside flat PPO and the manual switch (from ``summary.json``),
    and a strip + GIF of one episode of the composed agent."""
    from hirl.hierarchy import Agent

    summary = json.loads((compose_dir / "summary.json").read_text())
    lines = ["## Composition: a PPO high-level policy over the frozen options", "",
             f"Full task of {summary['env_id']} ({summary['env_kwargs']}), reward {summary['reward']}, "
             f"{summary['option_steps']} env steps per decision, budget {summary['budget_env_steps']} env steps, "
             f"seed {summary['seed']}.", "",
             "| agent | full-task success | episodes | env steps trained | wall time |", "|---|---|---|---|---|"]
    for kind in ("hierarchical", "flat"):
        r = summary.get(kind)
        if r and "full_task_success" in r:
            lines.append(f"| {kind} PPO | {r['full_task_success']:.2f} | {r['episodes']} (seeds {r['seed']}..) | "
                         f"{r['env_steps']} | {r['wall_time']:.0f} s |")
    sw = summary.get("manual_switch", {})
    if "manual_switch_success" in sw:
        lines.append(f"| manual switch (intentions {sw['manual_switch_plan']}) | {sw['manual_switch_success']:.2f} | "
                     f"{sw['manual_switch_episodes']} (seeds {sw['manual_switch_seed']}..) | - | - |")
    ls = summary.get("learned_switch", {})
    if "learned_switch_success" in ls:
        lines.append(f"| learned switch (argmax g(i|s), switching where an option ends) | "
                     f"{ls['learned_switch_success']:.2f} | {ls['learned_switch_episodes']} (seeds "
                     f"{ls['learned_switch_seed']}..) | - | - |")
    h = summary.get("hierarchical", {})
    if "option_in_successes" in h:
        lines += ["", "Share of the composed agent's successful episodes that ran each option: "
                  + ", ".join(f"{i}: {u:.2f}" for i, u in enumerate(h["option_in_successes"])) + "."]
    lines.append("")
    if Agent.is_agent_dir(compose_dir / "agent"):
        gif = agent_video(Agent.load(compose_dir / "agent"), out / "agent_episode.gif")
        lines += ["One episode of the composed agent (video: agent_episode.gif)", "",
                  f"![composed agent]({gif.with_suffix('.png').name})", ""]
    return lines
