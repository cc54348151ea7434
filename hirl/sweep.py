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
import dataclasses
import json
import logging
import os
import shutil
import signal
import tempfile
from pathlib import Path
from typing import Any

from hirl.checkpoint import atomic_write_bytes
from hirl.commands import _say, cmd_compose, cmd_discover, library_demos, writable_dir
from hirl.config import SweepConfig
from hirl.errors import HirlError, Interrupted
from hirl.sweep_plan import PLAN, SECTIONS, SET_BY_SWEEP, Trial, _configs, done_marker, load_plan
from hirl.sweep_tables import collect, flatten, summarize, write_tables

__all__ = ["PLAN", "SECTIONS", "SET_BY_SWEEP", "Trial", "cmd_sweep", "code_version", "collect", "done_marker",
           "flatten", "load_plan", "reach_cluster", "run_trial", "summarize", "write_tables"]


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


# ---------------------------------------------------------------------------------------------- on Ray Tune
TIMED_OUT = "timed_out.json"
"""Written in a trial's folder when --trial-timeout stopped it (the seconds it was given)."""


def _trainable(config: dict[str, Any], trials: dict[str, Trial], out: str, package: str, timeout: float = 0.0
               ) -> None:
    """A Tune trial: run one of the sweep's trials in ``out/trials/NAME``, its output in a log file there
    (``package``: where the sweep's own hirl is; a trial that imported another one stops before any work).
    ``timeout`` > 0: past that many seconds the trial's process is killed, whatever it is doing (an env that
    hangs never returns to Python's checks), after writing :data:`TIMED_OUT` for the sweep's table."""
    from ray import tune

    import hirl

    here = str(Path(hirl.__file__).resolve().parent)
    if here != package:  # Ray puts the sweep's working directory first on the trials' import path
        raise RuntimeError(f"this trial imported hirl from {here}, the sweep runs the one in {package}; run hirl "
                           "sweep from a directory that holds no other hirl checkout")
    trial = trials[config["trial"]]
    root = Path(out) / "trials" / trial.name
    root.mkdir(parents=True, exist_ok=True)
    (root / TIMED_OUT).unlink(missing_ok=True)  # an earlier attempt's
    watchdog = None
    if timeout > 0:
        import signal
        import threading

        def stop() -> None:
            atomic_write_bytes(root / TIMED_OUT, json.dumps({"trial_timeout_s": timeout}).encode())
            os.kill(os.getpid(), signal.SIGKILL)

        watchdog = threading.Timer(timeout, stop)
        watchdog.daemon = True
        watchdog.start()
    with open(root / "log.txt", "a") as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        try:
            metrics = run_trial(trial, root)
        except Exception as exc:  # the traceback in the trial's log; the driver gets one plain, picklable line
            import traceback

            traceback.print_exc()
            raise RuntimeError(f"{type(exc).__name__}: {exc}") from None
        finally:
            if watchdog is not None:
                watchdog.cancel()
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
    # a local Ray's session files (sockets, logs) in a temp folder of this sweep's own, removed when it ends,
    # not in the temp dir's ray/ that every local Ray adds to and none cleans; kept short, as Ray's sockets are
    session = tempfile.mkdtemp(prefix="hirl-ray-") if local else None
    try:
        _init_ray(cfg.address, num_cpus=cores if local else None, env_vars=env_vars, temp_dir=session)
        # SIGTERM stops the sweep as Ctrl-C does (Tune saves its state); Ray's own handler would end the process
        signal.signal(signal.SIGTERM, lambda *_: os.kill(os.getpid(), signal.SIGINT))
        concurrent = cfg.concurrent or (cores if local else max(1, int(ray.cluster_resources().get("CPU", 1))))
        import hirl

        package = str(Path(hirl.__file__).resolve().parent)
        fn = tune.with_resources(tune.with_parameters(_trainable, trials={t.name: t for t in trials}, out=str(out),
                                                      package=package, timeout=cfg.trial_timeout), {"cpu": 1})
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
            statuses[name] = trial_status(out / "trials" / name, r.error)
        return statuses
    finally:
        ray.shutdown()
        if session is not None:
            shutil.rmtree(session, ignore_errors=True)


def _init_ray(address: str | None, *, num_cpus: int | None, env_vars: dict[str, str], temp_dir: str | None) -> None:
    """``ray.init`` for a sweep: a local node (``address`` None) with ``num_cpus`` and its session files in
    ``temp_dir``, or the cluster at ``address``; Ray's failures to start or connect as one-line HirlErrors."""
    import ray

    local = address is None
    try:
        ray.init(address=address, num_cpus=num_cpus, include_dashboard=False, log_to_driver=False,
                 logging_level=logging.ERROR, runtime_env={"env_vars": env_vars}, _temp_dir=temp_dir)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        if local:
            raise HirlError(f"Ray's local node did not start ({exc}); rerun the same command (with --resume "
                            "where the sweep had begun)") from None
        raise HirlError(f"--address {address}: cannot connect to a Ray cluster there ({exc})") from None
    except Exception as exc:  # Ray raises a bare Exception when its local node times out (an overloaded machine)
        if not local:
            raise
        raise HirlError(f"Ray's local node did not start ({exc}): the machine may be overloaded; rerun the same "
                        "command (with --resume where the sweep had begun) when it is less busy") from None


def trial_status(root: Path, error: BaseException | None) -> str:
    """A trial's line in the sweep's tables: "ok", that it timed out (:data:`TIMED_OUT` in its folder ``root``),
    or its error's first line."""
    if error is None:
        return "ok"
    if (root / TIMED_OUT).exists():
        given = json.loads((root / TIMED_OUT).read_text())["trial_timeout_s"]
        return (f"timed out: still running after --trial-timeout {given:g} s (its log says where it was); "
                "--resume runs it again from its checkpoint")
    return _first_line(error)


def _first_line(exc: BaseException) -> str:
    """The root error of a failed trial, in one line."""
    while getattr(exc, "cause", None) is not None:
        exc = exc.cause  # type: ignore[attr-defined]
    text = str(exc).strip().splitlines()
    last = [ln for ln in text if ln.strip()][-1:] or [type(exc).__name__]
    return last[0].strip()
