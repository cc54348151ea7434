"""``hirl sweep``: a grid (or a list) of discover and/or compose trials run as Ray Tune trials.

A sweep file names the trials' settings::

    [discover]                 # hirl discover's keys: every trial's base
    demos = "runs/demos.hdf5"
    intentions = 2
    steps = 200000
    [compose]                  # optional: compose each trial's library (compose alone: give `library`)
    steps = 20000
    [grid]                     # every combination; "discover.KEY" or "compose.KEY", or KEY for every section
    seed = [0, 1, 2]           # that has it
    lambda_i = [0.0, 0.2]
    # [[trials]]               # and/or a list, each crossed with the grid
    # label = "paper"          # (optional) names the entry (its trials: paper,seed=0, ...)
    # prior = "uniform"

Each trial is a normal output directory (``OUT/trials/NAME/discover``, ``.../compose``), scorable with ``hirl
evaluate``, that trains with its own checkpoints; Tune keeps the experiment's state in ``OUT/tune``. A killed
sweep goes on with ``--resume``: finished trials are kept, the others continue from their checkpoints. A
failed trial is reported in the table, not fatal. The sweep writes ``results.csv`` (every metric of each
trial), ``summary.csv`` (mean, std and min over seeds), ``results.md`` and ``sweep.png``.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import itertools
import json
import logging
import math
import os
import shutil
from pathlib import Path
from typing import Any

from hirl.checkpoint import atomic_write_bytes
from hirl.commands import _say, cmd_compose, cmd_discover, library_demos, writable_dir
from hirl.config import ComposeConfig, DiscoverConfig, SweepConfig, config_from_dict, read_config_file
from hirl.errors import ConfigError, HirlError, Interrupted

SECTIONS: dict[str, type] = {"discover": DiscoverConfig, "compose": ComposeConfig}
SET_BY_SWEEP = ("out", "resume", "force", "progress", "progress_position", "torch_threads", "parallel")
"""Run options each trial gets from the sweep (its own directory, resume, no bar, one torch thread)."""
PLAN = "sweep.json"
NO_MIN = ("matched_intention", "expert_return", "expert_success", "random_return")
"""Lists of numbers whose minimum means nothing (indices, the references)."""
HEADLINE = {"discover": ("coverage", "num_skills", "min_per_skill_success", "segmentation_nmi", "effective_k",
                         "train_env_steps", "train_wall_time_s"),
            "compose": ("hierarchical.full_task_success", "flat.full_task_success",
                        "manual_switch.manual_switch_success", "hierarchical.env_steps", "hierarchical.wall_time")}
"""The metrics the markdown table and the figure show (results.csv has every one)."""


@dataclasses.dataclass(frozen=True)
class Trial:
    name: str
    params: dict[str, Any]
    """The values the grid or the list gave this trial, by the key the sweep file used."""
    values: dict[str, dict[str, Any]]
    """Per section (discover, compose): the keys its command gets, run options aside."""


# ---------------------------------------------------------------------------------------------- the plan
def _keys(section: str) -> set[str]:
    return {f.name for f in dataclasses.fields(SECTIONS[section])}


def _target(key: str, sections: list[str], source: str) -> list[tuple[str, str]]:
    """The (section, key) pairs a grid or trial key sets."""
    head, _, rest = key.partition(".")
    if rest and head in SECTIONS:
        if head not in sections:
            raise ConfigError(f"{source}: {key!r} names the {head} section, which the sweep file does not have")
        found = [(head, rest.replace("-", "_"))]
    else:
        k = key.replace("-", "_")
        found = [(s, k) for s in sections if k in _keys(s)]
    for s, k in found:
        if k not in _keys(s):
            raise ConfigError(f"{source}: {s} has no key {k!r}; known keys: {sorted(_keys(s))}")
        if k in SET_BY_SWEEP:
            raise ConfigError(f"{source}: {k!r} is set by the sweep for each trial; remove it")
    if not found:
        raise ConfigError(f"{source}: no section of the sweep ({', '.join(sections)}) has a key {key!r}")
    return found


def _absolute(section: str, values: dict[str, Any]) -> dict[str, Any]:
    """Paths as the user meant them from here: relative ones that exist made absolute (a trial runs elsewhere)."""
    out = dict(values)
    for k in {"discover": ("demos", "config"), "compose": ("library",)}[section]:
        v = out.get(k)
        if isinstance(v, str) and v and Path(v).exists():
            out[k] = str(Path(v).resolve())
    return out


def _fmt(v: Any) -> str:
    return json.dumps(v) if not isinstance(v, str) else v


def load_plan(path: Path) -> list[Trial]:
    """The trials of a sweep file, each checked as its command would check it; a mistake is a
    :class:`ConfigError` naming the file and the key."""
    raw = read_config_file(path)
    src = f"sweep file {path}"
    unknown = sorted(set(raw) - {*SECTIONS, "grid", "trials"})
    if unknown:
        raise ConfigError(f"{src}: unknown table(s) {unknown}; a sweep file has [discover], [compose], [grid], "
                          "[[trials]]")
    sections = [s for s in SECTIONS if s in raw]
    if not sections:
        raise ConfigError(f"{src}: give a [discover] or a [compose] table (the trials' base settings)")
    base: dict[str, dict[str, Any]] = {}
    for s in sections:
        if not isinstance(raw[s], dict):
            raise ConfigError(f"{src}: [{s}] must be a table of {s}'s keys")
        base[s] = {k.replace("-", "_"): v for k, v in raw[s].items()}
        for k in base[s]:
            _target(f"{s}.{k}", sections, f"{src} [{s}]")
    if "compose" in base and "discover" in base and "library" in base["compose"]:
        raise ConfigError(f"{src}: [compose] library: each trial composes its own discovered library; remove it")
    grid = raw.get("grid", {})
    if not isinstance(grid, dict) or any(not isinstance(v, list) or not v for v in grid.values()):
        raise ConfigError(f"{src}: [grid] maps each key to a non-empty list of values, e.g. seed = [0, 1, 2]")
    listed = raw.get("trials", [{}])
    if not isinstance(listed, list) or not listed or any(not isinstance(t, dict) for t in listed):
        raise ConfigError(f"{src}: [[trials]] is a list of tables of keys")
    trials: list[Trial] = []
    for entry, combo in itertools.product(listed, itertools.product(*grid.values())):
        point = dict(zip(grid, combo, strict=True))
        params = {**entry, **point}
        values = {s: dict(v) for s, v in base.items()}
        if "label" in params and not isinstance(params["label"], str):
            raise ConfigError(f"{src}: label: a text that names a [[trials]] entry, got {params['label']!r}")
        for key, v in params.items():
            if key == "label":  # names the entry (a column of the tables), sets nothing
                continue
            for s, k in _target(key, sections, src):
                values[s][k] = v
        # a label stands for its entry's keys in the name
        shown = {**({"label": entry["label"]} if "label" in entry else entry), **point}
        name = ",".join(_fmt(v) if k == "label" else f"{k}={_fmt(v)}" for k, v in shown.items())
        name = name.replace("/", "_").replace(" ", "") or "base"
        if any(t.name == name for t in trials):
            raise ConfigError(f"{src}: two trials have the same settings ({name}); make each one different")
        values = {s: _absolute(s, v) for s, v in values.items()}
        trial = Trial(name=name, params=params, values=values)
        _check(trial, src)
        trials.append(trial)
    return trials


def _configs(trial: Trial, root: Path, *, resume: bool = False) -> dict[str, Any]:
    """The trial's configs, for its directory ``root``."""
    cfgs: dict[str, Any] = {}
    if "discover" in trial.values:
        out = root / "discover"
        again = resume and (out / "checkpoint.pt").exists()
        cfgs["discover"] = config_from_dict(DiscoverConfig, {
            **trial.values["discover"], "out": out, "resume": again, "force": not again, "progress": False,
            "torch_threads": 1}, source=f"trial {trial.name}: discover")
    if "compose" in trial.values:
        out = root / "compose"
        again = resume and (out / "checkpoint_hierarchical.pt").exists()
        lib = {"library": root / "discover" / "library"} if "discover" in trial.values else {}
        cfgs["compose"] = config_from_dict(ComposeConfig, {
            **trial.values["compose"], **lib, "out": out, "resume": again, "force": not again, "progress": False,
            "torch_threads": 1, "parallel": False}, source=f"trial {trial.name}: compose")
    return cfgs


def _check(trial: Trial, src: str) -> None:
    try:
        _configs(trial, Path("/nonexistent-sweep-check"))
    except ConfigError as exc:
        raise ConfigError(f"{src}: trial {trial.name}: {exc}") from None
    if "compose" in trial.values and "discover" not in trial.values and "library" not in trial.values["compose"]:
        raise ConfigError(f"{src}: [compose] alone needs library = an option library made by hirl discover")


# ---------------------------------------------------------------------------------------------- one trial
def done_marker(trial_dir: Path) -> Path:
    """A trial's metrics file, written last: it marks the trial done."""
    return trial_dir / "metrics.json"


def run_trial(trial: Trial, root: Path) -> dict[str, Any]:
    """Train and score one trial in ``root`` (resuming what an earlier, interrupted attempt left); its metrics,
    also written to :func:`done_marker` last."""
    done = done_marker(root)
    if done.exists():
        return json.loads(done.read_text())
    root.mkdir(parents=True, exist_ok=True)
    cfgs = _configs(trial, root, resume=True)
    metrics: dict[str, Any] = {}
    if "discover" in cfgs:
        from hirl.evaluate import score
        from hirl.options.library import OptionLibrary

        lib_dir = cmd_discover(cfgs["discover"])
        lib = OptionLibrary.load(lib_dir)
        if not lib.metrics:  # eval_episodes = 0: score as `hirl evaluate` does
            lib.save_metrics(score(lib, episodes=50, demos=library_demos(lib)))
        metrics["discover"] = lib.metrics
    if "compose" in cfgs:
        cmd_compose(cfgs["compose"])
        metrics["compose"] = json.loads((cfgs["compose"].out / "summary.json").read_text())
    metrics["code"] = code_version()
    atomic_write_bytes(done, json.dumps(metrics, indent=1).encode())
    return metrics


def code_version() -> str:
    """The hirl that ran a trial: its git commit (``+`` if its tree had changes) where it is a checkout, else
    its package version and path."""
    import subprocess

    import hirl

    where = Path(hirl.__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "-C", str(where), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
        return head + ("+" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return f"hirl {getattr(hirl, '__version__', '?')} at {where}"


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


# ---------------------------------------------------------------------------------------------- on Ray Tune
def _trainable(config: dict[str, Any], trials: dict[str, Trial], out: str, package: str) -> None:
    """A Tune trial: run one of the sweep's trials in ``out/trials/NAME``, its output in a log file there
    (``package``: where the sweep's own hirl is; a trial that imported another one stops before any work)."""
    from ray import tune

    import hirl

    here = str(Path(hirl.__file__).resolve().parent)
    if here != package:  # Ray puts the sweep's working directory first on the trials' import path
        raise RuntimeError(f"this trial imported hirl from {here}, the sweep runs the one in {package}; run hirl "
                           "sweep from a directory that holds no other hirl checkout")
    trial = trials[config["trial"]]
    root = Path(out) / "trials" / trial.name
    root.mkdir(parents=True, exist_ok=True)
    with open(root / "log.txt", "a") as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        try:
            metrics = run_trial(trial, root)
        except Exception as exc:  # the traceback in the trial's log; the driver gets one plain, picklable line
            import traceback

            traceback.print_exc()
            raise RuntimeError(f"{type(exc).__name__}: {exc}") from None
    tune.report({k.replace(".", "/"): v for k, v in flatten(metrics).items()})


@contextlib.contextmanager
def _trial_bar(out: Path, trials: list[Trial], show: bool) -> Any:
    """A bar over the trials, counting those whose metrics.json is written (from a thread of this process, so it
    holds across Tune's restore)."""
    import threading

    from tqdm import tqdm

    stop = threading.Event()
    bar = tqdm(total=len(trials), desc="sweep", unit="trial", disable=not show, dynamic_ncols=True)

    def count() -> int:
        return sum(done_marker(out / "trials" / t.name).exists() for t in trials)

    def watch() -> None:
        while not stop.wait(2.0):
            if count() != bar.n:
                bar.update(count() - bar.n)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        bar.update(count() - bar.n)
        bar.close()


def reach_cluster(address: str, timeout: float) -> None:
    """Raise a :class:`HirlError` within ``timeout`` s unless the Ray head at ``address`` (``HOST:PORT`` or
    ``ray://HOST:PORT``; ``auto`` is left to Ray) accepts a connection: Ray's own client retries for minutes."""
    import socket

    if address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise HirlError(f"--address {address}: expected HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise HirlError(f"--address {address}: no Ray cluster answered within {timeout:g} s ({exc.strerror or exc}); "
                        "start one there (`ray start --head`), or leave --address out to run here") from None


def cmd_sweep(cfg: SweepConfig) -> dict[str, Any]:
    """``hirl sweep``: plan, run the trials on Ray Tune (local or ``--address``), write the tables and the figure.
    Returns {"trials": ..., "failed": [names]}."""
    trials = load_plan(cfg.sweep)
    out = writable_dir(cfg.out, "--out").resolve()
    plan = {"sweep_file": str(cfg.sweep), "trials": [dataclasses.asdict(t) for t in trials]}
    plan_file = out / PLAN
    if cfg.table:  # the trials done so far, no Ray
        if not plan_file.exists():
            raise HirlError(f"--table: {out} holds no sweep (no {PLAN}); run the sweep first")
        _added_trials(json.loads(plan_file.read_text()), plan, plan_file, flag="--table")
        rows = collect(out, trials, {})
        write_tables(out, trials, rows)
        done = sum(r["status"] == "ok" for r in rows)
        _say(f"sweep: {done}/{len(rows)} trials done so far; tables: {out / 'results.md'}, {out / 'results.csv'}")
        return {"trials": rows, "failed": []}
    # the trials of the Tune experiment: all of them; on a resume, the old experiment's (restored); where the
    # resume adds trials, a new experiment over those not done
    tune_trials, restore = [t.name for t in trials], False
    if plan_file.exists():
        if not (cfg.resume or cfg.force):
            raise HirlError(f"{out} holds a sweep; pass --resume to continue it or --force to start over")
        if cfg.resume:
            old = json.loads(plan_file.read_text())
            added = _added_trials(old, plan, plan_file)
            if added:
                _say(f"--resume: the sweep file adds {len(added)} trial(s) ({', '.join(added[:4])}"
                     f"{', ...' if len(added) > 4 else ''}); the trials done are kept, the others run or continue")
                tune_trials = [t.name for t in trials if not done_marker(out / "trials" / t.name).exists()]
            else:
                tune_trials, restore = old.get("tune_trials", tune_trials), True
    plan["tune_trials"] = tune_trials
    if cfg.force:
        for p in ("tune", "trials"):
            shutil.rmtree(out / p, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(plan_file, json.dumps(plan, indent=1, default=str).encode())
    statuses = _run_on_tune(cfg, out, trials, tune_trials, restore=restore)
    rows = collect(out, trials, statuses)
    write_tables(out, trials, rows)
    unfinished = [r["trial"] for r in rows if r["status"] == "unfinished"]
    if unfinished:
        raise Interrupted(f"sweep {out}: stopped with {len(unfinished)} of {len(rows)} trials unfinished (each keeps "
                          f"its checkpoint); continue with hirl sweep {cfg.sweep} --out {cfg.out} --resume")
    failed = [r["trial"] for r in rows if r["status"] != "ok"]
    _say(f"sweep: {len(rows) - len(failed)}/{len(rows)} trials done; results: {out / 'results.md'}, "
         f"{out / 'results.csv'}, {out / 'summary.csv'}, {out / 'sweep.png'}")
    for r in rows:
        if r["status"] != "ok":
            _say(f"  trial {r['trial']} failed: {r['status']} (its log: {out / 'trials' / r['trial'] / 'log.txt'})")
    return {"trials": rows, "failed": failed}


def _added_trials(old: dict[str, Any], new: dict[str, Any], where: Path, flag: str = "--resume") -> list[str]:
    """The names of the trials ``new`` adds to the sweep ``old``; a :class:`HirlError` where it drops one of
    ``old``'s trials or changes a setting of one."""
    new = json.loads(json.dumps(new, default=str))
    if old["trials"] == new["trials"]:
        return []
    by_name = {t["name"]: t for t in new["trials"]}
    for a in old["trials"]:
        b = by_name.get(a["name"])
        if b is None:
            raise HirlError(f"{flag}: the sweep file drops trial {a['name']!r} of the sweep in {where.parent} "
                            f"(a resume may add trials, not remove them); use its own file ({old['sweep_file']}) "
                            "or --force")
        for s in sorted(set(a["values"]) | set(b["values"])):
            va, vb = a["values"].get(s, {}), b["values"].get(s, {})
            for k in sorted(set(va) | set(vb)):
                if va.get(k) != vb.get(k):
                    raise HirlError(f"{flag}: the sweep file changes {s}.{k} ({va.get(k)!r} -> {vb.get(k)!r}) of "
                                    f"the sweep in {where.parent}; a resume continues the same sweep (or --force)")
    planned = {t["name"] for t in old["trials"]}
    return [t["name"] for t in new["trials"] if t["name"] not in planned]


def _run_on_tune(cfg: SweepConfig, out: Path, trials: list[Trial], names: list[str], *, restore: bool
                 ) -> dict[str, str]:
    """Run the trials ``names`` as one Tune experiment (``restore``: continue the one in ``out``, where there is
    one); {name: "ok" or the error's first line} for the trials Tune ran or kept. Every trial continues its own
    checkpoint where it has one."""
    if not names:
        return {}
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no network here, and nothing to report
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    import ray
    from ray import tune

    env_vars = {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                "OPENBLAS_NUM_THREADS": "1", "RAY_USAGE_STATS_ENABLED": "0"}
    if "PYTHONPATH" in os.environ:  # the trials see what this process sees
        env_vars["PYTHONPATH"] = os.environ["PYTHONPATH"]
    local = cfg.address is None
    cores = os.cpu_count() or 1
    if local:  # the local Ray's workers (the trials) at this command's own priority; Ray's default adds 15
        os.environ.setdefault("RAY_worker_niceness", "0")
    if not local:
        reach_cluster(str(cfg.address), cfg.connect_timeout)
    try:
        ray.init(address=cfg.address, num_cpus=cores if local else None, include_dashboard=False,
                 log_to_driver=False, logging_level=logging.ERROR, runtime_env={"env_vars": env_vars})
    except (ConnectionError, ValueError, RuntimeError) as exc:
        raise HirlError(f"--address {cfg.address}: cannot connect to a Ray cluster there ({exc})") from None
    import signal

    # SIGTERM stops the sweep as Ctrl-C does (Tune saves its state); Ray's own handler would end the process
    signal.signal(signal.SIGTERM, lambda *_: os.kill(os.getpid(), signal.SIGINT))
    try:
        concurrent = cfg.concurrent or (cores if local else max(1, int(ray.cluster_resources().get("CPU", 1))))
        import hirl

        package = str(Path(hirl.__file__).resolve().parent)
        fn = tune.with_resources(tune.with_parameters(_trainable, trials={t.name: t for t in trials}, out=str(out),
                                                      package=package), {"cpu": 1})
        path = out / "tune"
        run_config = tune.RunConfig(storage_path=str(out), name="tune", verbose=0,
                                    failure_config=tune.FailureConfig(max_failures=0))
        space = {"trial": tune.grid_search(names)}
        if restore and tune.Tuner.can_restore(str(path)):
            tuner = tune.Tuner.restore(str(path), trainable=fn, resume_unfinished=True, resume_errored=True,
                                       param_space=space)
        else:
            shutil.rmtree(path, ignore_errors=True)
            tuner = tune.Tuner(fn, param_space=space,
                               tune_config=tune.TuneConfig(max_concurrent_trials=concurrent),
                               run_config=run_config)
        with _trial_bar(out, trials, cfg.progress):
            grid = tuner.fit()
        statuses: dict[str, str] = {}
        for i in range(len(grid)):
            r = grid[i]
            name = (r.config or {}).get("trial", "")
            statuses[name] = "ok" if r.error is None else _first_line(r.error)
        return statuses
    finally:
        ray.shutdown()


def _first_line(exc: BaseException) -> str:
    """The root error of a failed trial, in one line."""
    while getattr(exc, "cause", None) is not None:
        exc = exc.cause  # type: ignore[attr-defined]
    text = str(exc).strip().splitlines()
    last = [ln for ln in text if ln.strip()][-1:] or [type(exc).__name__]
    return last[0].strip()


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
