"""The main job (``hirl run``): the expert demos, discovery with the default beside the paper's
configuration (two ``hirl discover`` processes, one core each), composition on the env's full task, and the report."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from hirl.commands import _say, cmd_compose, cmd_demos, cmd_discover, cmd_report, writable_dir
from hirl.config import (
    ComposeConfig,
    DemosConfig,
    DiscoverConfig,
    ReportConfig,
    RunConfig,
    config_from_dict,
    read_config_file,
)
from hirl.errors import HirlError, Interrupted
from hirl.evaluate import read_reference_returns, write_reference_returns
from hirl.spawn import start, stop


def run_main_job(cfg: RunConfig) -> Path:
    """``hirl run``: demos -> discover (the main run beside its baseline, side by side) -> compose -> report;
    each step reused where its output exists (``--force`` redoes, ``--resume`` continues)."""
    from hirl.config import MAIN_JOB_KWARGS, parse_env_kwargs
    from hirl.envs import full_task_of

    out = writable_dir(cfg.out, "--out")
    kw = parse_env_kwargs(cfg.env_kwargs) if cfg.env_kwargs is not None else dict(MAIN_JOB_KWARGS.get(cfg.env, {}))
    clock = _StageClock()
    demos, reference = _demos_stage(cfg, out, kw)
    clock.lap("demos")
    libs, todo = _discover_plan(cfg, out, kw, demos, reference)
    composed = cfg.compose and full_task_of(cfg.env) is not None  # the env has a full task to compose on
    ccfg = _compose_plan(cfg, out, libs[0]) if composed else None
    flat = _discover_stage(cfg, out, kw, todo, ccfg)
    clock.lap("discovery")
    report = ReportConfig(libraries=tuple(libs), out=out / "report", compose=out / "compose" if composed else None)
    figures = _compose_stage(cfg, ccfg, flat, libs, report) if ccfg is not None else []
    clock.lap("composition")
    path = cmd_report(report, figures=figures[0] if figures else None)
    clock.lap("report")
    _say(clock.summary())
    return path


class _StageClock:
    """Wall clock per stage of the main job, each from the end of the one before (a stage reused from an earlier
    run takes ~0 s); work that runs beside a stage (flat PPO beside discovery) counts in the stage it ends in."""

    def __init__(self) -> None:
        self._start = self._last = time.perf_counter()
        self.laps: list[tuple[str, float]] = []

    def lap(self, name: str) -> None:
        t = time.perf_counter()
        self.laps.append((name, t - self._last))
        self._last = t

    def summary(self) -> str:
        total = round(self._last - self._start)  # whole seconds first: 59.7 s is "1 min 0 s", not "0 min 60 s"
        parts = ", ".join(f"{name} {secs:.0f} s" for name, secs in self.laps)
        return f"hirl run: {total // 60} min {total % 60} s ({parts})"


def _demos_stage(cfg: RunConfig, out: Path, kw: dict[str, Any]) -> tuple[Path, Path]:
    """The expert demos (unless they exist), and beside them, on the other core, the experts' and random actions'
    reference returns that both discover runs score against; -> (demo file, reference file)."""
    from hirl.envs import full_task_of

    demos, reference = out / "demos.hdf5", out / "reference_returns.json"
    measuring = None
    if cfg.eval_episodes and (cfg.force or read_reference_returns(reference, cfg.env, kw,
                                                                   eval_episodes=cfg.eval_episodes) is None):
        # (a run that finds no file there measures the returns itself)
        measuring = start(write_reference_returns, reference, cfg.env, kw, eval_episodes=cfg.eval_episodes,
                          name="hirl-reference-returns")
    try:
        if not demos.exists() or cfg.force:
            chained = full_task_of(cfg.env) is not None
            cmd_demos(DemosConfig(env=cfg.env, out=demos, episodes=cfg.episodes, env_kwargs=json.dumps(kw),
                                  seed=cfg.seed, end_on_success=tuple(cfg.end_on_success) if chained else (),
                                  after_success=cfg.after_success,
                                  force=True))
    finally:
        if measuring is not None:
            measuring.join()
    return demos, reference


def _discover_plan(cfg: RunConfig, out: Path, kw: dict[str, Any], demos: Path, reference: Path
                   ) -> tuple[list[Path], list[dict[str, Any]]]:
    """The discover runs (the main one first, then its baseline): every run's library, and the config values of
    those still to train."""
    base = read_config_file(cfg.config) if cfg.config else {}
    libs: list[Path] = []
    todo: list[dict[str, Any]] = []
    runs = [(cfg.prior, cfg.lambda_i, cfg.prior)] + {"paper": [("paper", cfg.lambda_i, "uniform")],
                                                      "gail": [("gail", 0.0, "uniform")], "none": []}[cfg.baseline]
    for pos, (tag, lam, prior) in enumerate(runs):
        run_dir = out / f"discover_{tag}"
        resume = cfg.resume and (run_dir / "checkpoint.pt").exists()
        values = {**base, "demos": str(demos), "out": str(run_dir), "env": cfg.env, "env_kwargs": json.dumps(kw),
                  "intentions": cfg.intentions, "lambda_i": lam, "prior": prior, "steps": cfg.steps, "seed": cfg.seed,
                  "generator": cfg.generator, "eval_episodes": cfg.eval_episodes, "resume": resume,
                  "bc_steps": cfg.bc_steps, "reference_returns": str(reference) if reference.exists() else None,
                  "force": True if not resume else cfg.force, "progress_position": pos}
        if cfg.generator == "trpo" and "bc_coef" not in base:
            values["bc_coef"] = 0.0  # TRPO's actor moves by line search: no BC term
        libs.append(run_dir / "library")
        if (run_dir / "library" / "library.json").exists() and not (cfg.force or cfg.resume):
            _say(f"{run_dir}/library exists; reusing it (--force retrains, --resume continues)")
            continue
        todo.append(values)
    return libs, todo


def _compose_plan(cfg: RunConfig, out: Path, library: Path) -> ComposeConfig | None:
    """The composition over the main run's library, where it is still to train."""
    compose_dir = out / "compose"
    if (compose_dir / "summary.json").exists() and not (cfg.force or cfg.resume):
        _say(f"{compose_dir} exists; reusing it (--force retrains, --resume continues)")
        return None
    return ComposeConfig(library=library, out=compose_dir, steps=cfg.compose_steps, option_steps=cfg.option_steps,
                         seed=cfg.seed, flat_baseline=cfg.flat_baseline, eval_episodes=cfg.eval_episodes, force=True,
                         resume=cfg.resume and any(compose_dir.glob("checkpoint_*.pt")))


def _discover_stage(cfg: RunConfig, out: Path, kw: dict[str, Any], todo: list[dict[str, Any]],
                    ccfg: ComposeConfig | None) -> Any:
    """Train the discover runs still to train (side by side, one core each); -> the flat baseline's process, which
    needs no options: with discovery side by side it starts first, at a lower priority, and trains on the core
    the quicker discovery run leaves idle (None where it does not)."""
    flat = None
    if ccfg is not None and cfg.flat_baseline and cfg.parallel and len(todo) > 1:
        from hirl.hierarchy import start_flat_baseline

        ccfg.out.mkdir(parents=True, exist_ok=True)
        flat = start_flat_baseline(ccfg, cfg.env, kw)  # the options' env kwargs will be the discover runs' own
    try:
        if cfg.parallel and len(todo) > 1:
            _discover_side_by_side(out, todo)
        else:
            for v in todo:
                _discover_from_values(v)
    except BaseException:
        stop(flat)  # its checkpoint stays for --resume
        raise
    return flat


def _compose_stage(cfg: RunConfig, ccfg: ComposeConfig, flat: Any, libs: list[Path], report: ReportConfig
                   ) -> list[Any]:
    """Compose, and draw the report's figures of the options meanwhile, on the first core that frees (flat
    PPO's or this one's); -> the process drawing them, once started."""
    import threading

    from hirl.report import start_library_figures

    figures: list[Any] = []
    lock = threading.Lock()
    stopped = threading.Event()

    def draw() -> None:
        with lock:
            if not figures and not stopped.is_set():
                figures.append(start_library_figures(libs, report.out, episodes=report.episodes, seed=report.seed))

    def draw_once_ended(proc: Any) -> None:
        from multiprocessing.connection import wait

        wait([proc.sentinel])
        draw()

    if flat is not None:
        threading.Thread(target=draw_once_ended, args=(flat,), daemon=True).start()
    elif cfg.parallel:
        draw()
    try:
        cmd_compose(ccfg, flat=flat, waiting=draw if flat is not None else None)
    except BaseException:
        with lock:
            stopped.set()
            stop(flat, *figures)
        raise
    return figures


def _discover_from_values(values: dict[str, Any]) -> str:
    """One discover run from plain values, in this process."""
    return str(cmd_discover(config_from_dict(DiscoverConfig, values, source="hirl run")))


def _discover_side_by_side(out: Path, todo: list[dict[str, Any]]) -> None:
    """The discover runs at once, each a plain ``hirl discover --config FILE`` process (one core each, its own
    progress bar line). A signal to this process reaches them too: each writes its checkpoint and stops."""
    import signal
    import subprocess
    import sys

    for v in todo:
        config_from_dict(DiscoverConfig, v, source="hirl run")  # every value checked before any process starts
    files = []
    for v in todo:
        f = out / f"{Path(v['out']).name}.json"
        f.write_text(json.dumps(v, indent=1))
        files.append(f)
    procs = [subprocess.Popen([sys.executable, "-m", "hirl.cli", "discover", "--config", str(f)]) for f in files]

    def forward(signum: int, _frame: Any) -> None:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signum)

    old = signal.signal(signal.SIGTERM, forward)
    try:
        try:
            codes = [p.wait() for p in procs]
        except KeyboardInterrupt:  # the terminal's SIGINT reached the runs as well: let them checkpoint
            codes = [p.wait() for p in procs]
    finally:
        signal.signal(signal.SIGTERM, old)
    names = [Path(v["out"]).name for v in todo]
    if any(c in (130, -signal.SIGINT, -signal.SIGTERM) for c in codes):
        raise Interrupted(f"hirl run: stopped during discovery ({', '.join(names)}); each run wrote its checkpoint; "
                          "continue with hirl run --resume")
    failed = [f"{n} (exit {c})" for n, c in zip(names, codes, strict=True) if c != 0]
    if failed:
        raise HirlError(f"hirl run: discovery failed in {', '.join(failed)}; its own message is above")
