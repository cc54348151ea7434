"""``hirl sweep``: the plan a sweep file makes, the tables, and real sweeps on a local Ray (a sweep's scores are
the ones its trials give when run one by one; a killed sweep resumes and finishes; a failed trial is reported)."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from discover_configs import TINY_BC_STEPS
from written import stray

from hirl.commands import cmd_discover
from hirl.errors import ConfigError, HirlError
from hirl.options.library import OptionLibrary
from hirl.sweep import Trial, code_version, collect, flatten, load_plan, summarize

SMALL = {"steps": 2048, "n_steps": 256, "batch_size": 64, "eval_episodes": 10, "checkpoint_every": 1024,
         "prior": "uniform", "bc_steps": TINY_BC_STEPS}
"""The trials' discover settings: a tiny budget, and the paper's configuration (no E-step: what a sweep does with
a trial does not depend on it, and the E-step has its own tests)."""


def _sweep_file(path, text):
    path.write_text(text)
    return path


def _toml(demos, extra=""):
    body = "\n".join(f"{k} = {json.dumps(v)}" for k, v in SMALL.items())
    return f'[discover]\ndemos = "{demos}"\n{body}\n{extra}'


def test_the_plan_crosses_the_list_with_the_grid(tmp_path, pm_demos):
    f = _sweep_file(tmp_path / "s.toml", _toml(pm_demos, """
[compose]
steps = 512
[grid]
seed = [0, 1]
"discover.lambda_i" = [0.0, 0.2]
[[trials]]
label = "paper"
prior = "uniform"
[[trials]]
prior = "state"
"""))
    trials = load_plan(f)
    assert len(trials) == 8
    t = trials[0]
    assert t.name == "paper,seed=0,discover.lambda_i=0.0" and t.params["label"] == "paper"
    assert t.values["discover"]["prior"] == "uniform" and t.values["discover"]["lambda_i"] == 0.0
    assert t.values["discover"]["seed"] == 0 and t.values["compose"]["seed"] == 0  # a bare key: every section
    assert "lambda_i" not in t.values["compose"] and t.values["compose"]["steps"] == 512
    assert os.path.isabs(t.values["discover"]["demos"])
    assert len({t.name for t in trials}) == 8


@pytest.mark.parametrize(("extra", "says"), [
    ("[grid]\nout = ['a', 'b']\n", "'out' is set by the sweep"),
    ("[grid]\nlambda = [0.1]\n", "has a key 'lambda'"),
    ("[grid]\nseed = []\n", "non-empty list"),
    ("[grid]\n\"compose.steps\" = [1]\n", "does not have"),
    ("[grid]\nlambda_i = [-1.0]\n", "lambda_i"),
    ("[[trials]]\nseed = 0\n[[trials]]\nseed = 0\n", "the same settings"),
    ("[extra]\na = 1\n", "unknown table"),
])
def test_a_bad_sweep_file_is_refused_naming_the_key(tmp_path, pm_demos, extra, says):
    f = _sweep_file(tmp_path / "s.toml", _toml(pm_demos, extra))
    with pytest.raises(ConfigError, match="sweep file") as exc:
        load_plan(f)
    assert says in str(exc.value)


def test_flatten_and_the_summary_over_seeds():
    row = flatten({"discover": {"coverage": 2, "per_skill_success": [1.0, 0.5], "env_id": "x",
                                "success_matrix": [[1.0]], "env_kwargs": {"n": 2}}})
    assert row == {"coverage": 2.0, "per_skill_success_0": 1.0, "per_skill_success_1": 0.5,
                   "min_per_skill_success": 0.5}
    both = flatten({"discover": {"coverage": 2}, "compose": {"hierarchical": {"success": 0.75}}})
    assert both == {"discover.coverage": 2.0, "compose.hierarchical.success": 0.75}
    trials = [Trial(name=f"lambda_i={lam},seed={s}", params={"lambda_i": lam, "seed": s}, values={"discover": {}})
              for lam in (0.0, 0.2) for s in (0, 1)]
    rows = [{"trial": t.name, **t.params, "status": "ok", "coverage": float(c)}
            for t, c in zip(trials, (1, 2, 2, 2), strict=True)]
    rows[3] = {"trial": trials[3].name, **trials[3].params, "status": "boom"}
    s = summarize(trials, rows)
    assert [x["lambda_i"] for x in s] == [0.0, 0.2]
    assert s[0]["coverage_mean"] == 1.5 and s[0]["coverage_min"] == 1.0
    assert abs(s[0]["coverage_std"] - 0.7071) < 1e-3
    assert s[1]["failed"] == 1 and s[1]["coverage_mean"] == 2.0 and s[1]["coverage_std"] == 0.0


def test_a_metric_named_like_another_trials_key_does_not_split_the_summary(tmp_path):
    """The paper's entry sets no lambda_i, GAIL's does; the paper's scored trials (whose metrics hold their
    lambda_i) and its unfinished one are one group."""
    trials = [Trial(name=f"{label},seed={s}", params={"label": label, **extra, "seed": s}, values={"discover": {}})
              for label, extra in (("paper", {}), ("gail", {"lambda_i": 0.0})) for s in (0, 1)]
    for t in trials[:1] + trials[2:3]:
        (tmp_path / "trials" / t.name).mkdir(parents=True)
        (tmp_path / "trials" / t.name / "metrics.json").write_text(json.dumps(
            {"discover": {"coverage": 2, "lambda_i": 0.2 if t.params["label"] == "paper" else 0.0}}))
    rows = collect(tmp_path, trials, {})
    assert rows[0]["metrics.lambda_i"] == 0.2 and "lambda_i" not in rows[0]
    s = summarize(trials, rows)
    assert [(x["label"], x["trials"], x["coverage_mean"]) for x in s] == [("paper", 2, 2.0), ("gail", 2, 2.0)]


def _hirl(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, "-m", "hirl.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=600, env=None if env is None else {**os.environ, **env})


def _scored_as_alone(metrics_file, demos, out, **kw):
    """Check a trial's scores (seed 0) are those of the same run made alone in ``out``; that run's metrics."""
    got = json.loads(metrics_file.read_text())["discover"]
    want = OptionLibrary.load(cmd_discover(load_plan_config(demos, out, 0, **kw))).metrics
    for key in set(want) - {"train_wall_time_s"}:
        assert got[key] == want[key], key
    return want


def _rows(out):
    with open(out / "results.csv") as f:
        return {r["trial"]: r for r in csv.DictReader(f)}


@pytest.mark.xdist_group("ray")
@pytest.mark.heavy
def test_a_sweep_on_a_local_ray_scores_its_trials_as_run_alone_and_reports_a_failed_one(tmp_path, pm_demos):
    """One local Ray sweep to its end: a trial's scores are those of the same run made alone, a trial whose
    demos are of another env fails and is reported while the other finishes (exit 1), and the sweep's folder is
    not swept over again without --resume. (Killing a sweep and resuming it on Ray: the slow test below; what a
    resume hands Tune: the in-process test after it.)"""
    f = _sweep_file(tmp_path / "s.toml", _toml(pm_demos, """
[[trials]]
seed = 0
[[trials]]
seed = 2
env = "hirl/MultiReacher-v0"
"""))
    out = tmp_path / "sw"
    temp = Path(tempfile.mkdtemp(prefix="hirlt"))  # the sweep's temp dir: short, as Ray's sockets need
    try:
        r = _hirl("sweep", f, "--out", out, "--concurrent", "1", "--no-progress", env={"TMPDIR": str(temp)})
        assert stray(temp) == []  # Ray's session files went with the sweep
    finally:
        shutil.rmtree(temp, ignore_errors=True)
    assert r.returncode == 1, r.stderr  # the other env's trial fails, the other finishes
    assert "trial seed=2,env=hirl_MultiReacher-v0 failed" in r.stderr
    rows = _rows(out)
    assert list(rows) == ["seed=0", "seed=2,env=hirl_MultiReacher-v0"]
    assert rows["seed=0"]["status"] == "ok" and rows["seed=0"]["code"] == code_version() != ""
    assert "observation_space" in rows["seed=2,env=hirl_MultiReacher-v0"]["status"]  # the trial's own error
    assert float(rows["seed=0"]["train_env_steps"]) == 2048
    want = _scored_as_alone(out / "trials" / "seed=0" / "metrics.json", pm_demos, tmp_path / "one")
    with open(out / "summary.csv") as fh:
        groups = {g["env"]: g for g in csv.DictReader(fh)}
    assert (groups[""]["trials"], groups[""]["failed"]) == ("1", "0")
    assert float(groups[""]["coverage_mean"]) == want["coverage"]
    assert (groups["hirl/MultiReacher-v0"]["trials"], groups["hirl/MultiReacher-v0"]["failed"]) == ("1", "1")
    assert (out / "sweep.png").stat().st_size > 0
    md = (out / "results.md").read_text()
    assert "| 1/1 |" in md and "| 0/1 |" in md
    r = _hirl("sweep", f, "--out", out, "--no-progress")
    assert r.returncode == 2 and "--resume" in r.stderr  # not over a sweep by accident


@pytest.mark.slow  # two local Ray sweeps, ~80 s; the default suite runs one (above) and checks resumes in-process
@pytest.mark.xdist_group("ray")
def test_a_sweep_scores_as_its_trials_run_one_by_one_and_a_killed_one_resumes(tmp_path, pm_demos):
    """On a local Ray (two sweeps, the second a resume): a sweep killed with SIGKILL during a trial's run is
    refused without --resume or with a changed setting, and resumes to the end; the trial done before the kill
    is kept as it was, the one under way goes on from its checkpoint. A trial's scores are those of the same run
    made alone; a trial whose demos are of another env fails and is reported while the others finish (exit 1)."""
    f = _sweep_file(tmp_path / "s.toml", _toml(pm_demos, """
[[trials]]
seed = 0
[[trials]]
seed = 2
env = "hirl/MultiReacher-v0"
[[trials]]
seed = 1
""").replace("steps = 2048", "steps = 4096"))
    out = tmp_path / "sw"
    # one trial at a time, in the file's order: seed=0 is done and seed=1 under way when the sweep is killed
    proc = subprocess.Popen([sys.executable, "-m", "hirl.cli", "sweep", str(f), "--out", str(out), "--concurrent",
                             "1", "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    done_0 = out / "trials" / "seed=0" / "metrics.json"
    ckpt = out / "trials" / "seed=1" / "discover" / "checkpoint.pt"
    deadline = time.time() + 300
    while not (done_0.exists() and ckpt.exists()):
        assert proc.poll() is None and time.time() < deadline, "the sweep ended before seed=1's first checkpoint"
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "trials" / "seed=1" / "metrics.json").exists()  # killed during its run
    done = done_0.stat().st_mtime_ns
    r = _hirl("sweep", f, "--out", out, "--no-progress")
    assert r.returncode == 2 and "--resume" in r.stderr  # not over a sweep by accident
    changed = _sweep_file(tmp_path / "s3.toml", f.read_text().replace("4096", "3072"))
    r = _hirl("sweep", changed, "--out", out, "--resume", "--no-progress")
    assert r.returncode == 2 and "discover.steps" in r.stderr, r.stderr
    r = _hirl("sweep", f, "--out", out, "--resume", "--no-progress")
    assert r.returncode == 1, r.stderr  # the other env's trial fails, the others finish
    assert "trial seed=2,env=hirl_MultiReacher-v0 failed" in r.stderr
    rows = _rows(out)
    assert list(rows) == ["seed=0", "seed=2,env=hirl_MultiReacher-v0", "seed=1"]
    assert [rows[n]["status"] for n in ("seed=0", "seed=1")] == ["ok", "ok"]
    assert "observation_space" in rows["seed=2,env=hirl_MultiReacher-v0"]["status"]  # the trial's own error
    assert rows["seed=0"]["code"] == code_version() != ""  # which hirl ran it
    assert all(float(rows[n]["train_env_steps"]) == 4096 for n in ("seed=0", "seed=1"))
    assert done_0.stat().st_mtime_ns == done  # kept, not run again
    want = _scored_as_alone(done_0, pm_demos, tmp_path / "one", steps=4096)
    assert float(rows["seed=0"]["coverage"]) == want["coverage"]
    assert [r["status"] for r in collect(out, load_plan(f), {})][::2] == ["ok", "ok"]
    with open(out / "summary.csv") as fh:
        groups = {g["env"]: g for g in csv.DictReader(fh)}  # over the seeds: the point mass's two, the failed one
    assert (groups[""]["trials"], groups[""]["failed"]) == ("2", "0")
    both = [float(rows[f"seed={s}"]["coverage"]) for s in (0, 1)]
    assert float(groups[""]["coverage_mean"]) == sum(both) / 2
    assert (groups["hirl/MultiReacher-v0"]["trials"], groups["hirl/MultiReacher-v0"]["failed"]) == ("1", "1")
    assert (out / "sweep.png").stat().st_size > 0
    md = (out / "results.md").read_text()
    assert "| 2/2 |" in md and "| 0/1 |" in md


def test_a_resume_that_adds_trials_runs_those_not_done_as_a_new_experiment(tmp_path, pm_demos, monkeypatch):
    """A resume whose sweep file adds a trial hands Tune, as a new experiment, every trial not done (the added
    one, one killed or failed), never one done; a plain resume restores the old experiment (Tune itself runs
    in the tests above)."""
    import hirl.sweep as sweep
    from hirl.config import SweepConfig

    handed = []

    def fake_tune(cfg, out, trials, names, *, restore):
        handed.append((list(names), restore))
        for t in trials:
            if t.name in names and t.name != "seed=1":  # seed=1 "killed" again: unfinished
                sweep.run_trial(t, out / "trials" / t.name)
        return {n: "ok" for n in names}

    monkeypatch.setattr(sweep, "_run_on_tune", fake_tune)
    f = _sweep_file(tmp_path / "s.toml", _toml(pm_demos, "[grid]\nseed = [0, 1]\n").replace("2048", "512"))
    out = tmp_path / "sw"
    with pytest.raises(HirlError, match="stopped with 1 of 2 trials unfinished"):
        sweep.cmd_sweep(SweepConfig(sweep=f, out=out))
    done = sweep.done_marker(out / "trials" / "seed=0").stat().st_mtime_ns
    with pytest.raises(HirlError, match="unfinished"):
        sweep.cmd_sweep(SweepConfig(sweep=f, out=out, resume=True))
    more = _sweep_file(tmp_path / "s2.toml", f.read_text().replace("[0, 1]", "[0, 1, 2]"))
    with pytest.raises(HirlError, match="unfinished"):
        sweep.cmd_sweep(SweepConfig(sweep=more, out=out, resume=True))
    assert handed == [(["seed=0", "seed=1"], False), (["seed=0", "seed=1"], True), (["seed=1", "seed=2"], False)]
    assert sweep.done_marker(out / "trials" / "seed=0").stat().st_mtime_ns == done
    assert sweep.done_marker(out / "trials" / "seed=2").exists()


def load_plan_config(demos, out, seed, **kw):
    from hirl.config import DiscoverConfig

    return DiscoverConfig(demos=demos, out=out, seed=seed, progress=False, **{**SMALL, **kw})


def test_every_hirl_error_survives_pickling():
    """A trial's error travels from its Ray worker to the driver pickled."""
    import pickle

    from hirl import errors

    made = [errors.DemoFileError("d.hdf5", "no skill labels", demo="demo_0", key="skill", fix="re-make it"),
            *(cls("msg") for cls in (errors.HirlError, errors.ConfigError, errors.CheckpointError,
                                     errors.NonFiniteError, errors.Interrupted))]
    for e in made:
        again = pickle.loads(pickle.dumps(e))
        assert type(again) is type(e) and str(again) == str(e)


def test_a_resume_may_add_trials_and_names_the_first_it_drops_or_changes(tmp_path, pm_demos):
    from hirl.errors import HirlError
    from hirl.sweep import _added_trials

    def plan(grid):
        trials = load_plan(_sweep_file(tmp_path / "p.toml", _toml(pm_demos, grid)))
        return json.loads(json.dumps({"sweep_file": "p.toml", "trials": [t.__dict__ for t in trials]}, default=str))

    old = plan("[grid]\nseed = [0, 1]\n")
    assert _added_trials(old, plan("[grid]\nseed = [0, 1]\n"), tmp_path / "sweep.json") == []  # the same
    assert _added_trials(old, plan("[grid]\nseed = [0, 1, 2]\n"), tmp_path / "sweep.json") == ["seed=2"]
    with pytest.raises(HirlError, match="drops trial 'seed=1'"):
        _added_trials(old, plan("[grid]\nseed = [0, 2]\n"), tmp_path / "sweep.json")
    with pytest.raises(HirlError, match=r"changes discover.steps \(2048 -> 1024\)"):
        _added_trials(old, json.loads(json.dumps(plan("[grid]\nseed = [0, 1]\n")).replace(
            '"steps": 2048', '"steps": 1024')), tmp_path / "sweep.json")


def test_the_tables_of_a_sweep_still_running(tmp_path, pm_demos):
    """--table writes the tables of the trials done so far, without Ray; the others are listed as unfinished."""
    import dataclasses

    from hirl.config import SweepConfig
    from hirl.sweep import PLAN, cmd_sweep

    f = _sweep_file(tmp_path / "s.toml", _toml(pm_demos, "[grid]\nseed = [0, 1]\n"))
    out = tmp_path / "sw"
    with pytest.raises(HirlError, match="holds no sweep"):
        cmd_sweep(SweepConfig(sweep=f, out=out, table=True))
    trials = load_plan(f)
    out.mkdir(exist_ok=True)
    (out / PLAN).write_text(json.dumps({"sweep_file": str(f), "trials": [dataclasses.asdict(t) for t in trials]},
                                       default=str))
    (out / "trials" / "seed=0").mkdir(parents=True)
    (out / "trials" / "seed=0" / "metrics.json").write_text(json.dumps(
        {"discover": {"coverage": 2, "num_skills": 2, "per_skill_success": [1.0, 0.9]}, "code": "abc"}))
    result = cmd_sweep(SweepConfig(sweep=f, out=out, table=True))
    assert [r["status"] for r in result["trials"]] == ["ok", "unfinished"]
    assert _rows(out)["seed=0"]["min_per_skill_success"] == "0.9" and _rows(out)["seed=0"]["code"] == "abc"
    assert "| seed=0 | ok |" in (out / "results.md").read_text()


def test_an_address_with_no_ray_there_is_one_line_within_the_bound(tmp_path, pm_demos, capsys):
    from hirl.cli import main

    f = _sweep_file(tmp_path / "s.toml", _toml(pm_demos, "[grid]\nseed = [0]\n"))
    t = time.time()
    rc = main(["sweep", str(f), "--out", str(tmp_path / "sw"), "--address", "127.0.0.1:1", "--connect-timeout", "5"])
    err = capsys.readouterr().err
    assert rc == 2 and time.time() - t < 20, err
    assert "--address 127.0.0.1:1: no Ray cluster answered within 5 s" in err and len(err.strip().splitlines()) == 1


def test_a_local_ray_that_does_not_start_is_one_line_saying_to_rerun(tmp_path, pm_demos, capsys, monkeypatch):
    """Ray's local node can time out on a busy machine (a bare Exception from ray.init): one line, exit 2,
    saying to rerun (with --resume where the sweep had begun)."""
    import ray

    from hirl.cli import main

    def timed_out(*a, **kw):
        raise Exception("The current node timed out during startup.")

    f = _sweep_file(tmp_path / "s.toml", _toml(pm_demos, "[grid]\nseed = [0]\n"))
    monkeypatch.setattr(ray, "init", timed_out)
    rc = main(["sweep", str(f), "--out", str(tmp_path / "sw"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith("hirl: error: Ray's local node did not start (The current node timed out during startup.)")
    assert "--resume" in err


def test_a_trial_past_its_timeout_is_killed_whatever_it_does_and_named_in_the_table(tmp_path, pm_demos):
    """--trial-timeout: a trial whose env hangs inside a step (never back in Python's checks) is killed once its
    seconds are up, and the sweep's table names it as timed out, not by the bare error its dead worker gives Tune
    (Tune itself runs in the tests above; here the trial's own process, as a Tune worker runs it)."""
    from hirl.sweep import _first_line, trial_status

    root_dir = Path(__file__).resolve().parents[1]
    f = _sweep_file(tmp_path / "s.toml", _toml(pm_demos, """
[[trials]]
seed = 0
env = "user_envs:usertest/HangingPointMass-v0"
env_kwargs = '{"hang_at": 5}'
"""))
    out = tmp_path / "sw"
    script = f"""
import sys
sys.path[:0] = [{str(root_dir / 'examples')!r}, {str(root_dir / 'tests')!r}]
from pathlib import Path
import hirl, hirl.sweep as sw
trials = {{t.name: t for t in sw.load_plan(Path({str(f)!r}))}}
(name,) = trials
sw._trainable({{"trial": name}}, trials, {str(out)!r}, str(Path(hirl.__file__).resolve().parent), timeout=5)
"""
    t = time.time()
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=90)
    assert r.returncode == -signal.SIGKILL, r.stderr
    assert time.time() - t < 60
    (root,) = (out / "trials").iterdir()
    dead = RuntimeError("The actor died unexpectedly before finishing this task.")
    assert trial_status(root, dead).startswith("timed out: still running after --trial-timeout 5 s"), root
    assert trial_status(tmp_path, dead) == _first_line(dead)  # another trial's error, as it is
    assert trial_status(root, None) == "ok"


@pytest.mark.slow  # a local Ray sweep that waits out a trial's timeout, ~70 s
@pytest.mark.xdist_group("ray")
def test_a_hung_trial_is_named_timed_out_on_ray_while_the_other_finishes(tmp_path, pm_demos):
    from pathlib import Path

    root_dir = Path(__file__).resolve().parents[1]
    f = _sweep_file(tmp_path / "s.toml", _toml(pm_demos, """
[[trials]]
seed = 0
[[trials]]
seed = 1
env = "user_envs:usertest/HangingPointMass-v0"
env_kwargs = '{"hang_at": 5}'
"""))
    out = tmp_path / "sw"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root_dir / "examples"), str(root_dir / "tests")])}
    r = subprocess.run([sys.executable, "-m", "hirl.cli", "sweep", str(f), "--out", str(out), "--concurrent", "2",
                        "--trial-timeout", "45", "--no-progress"], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 1, r.stderr
    rows = _rows(out)
    (hung,) = [n for n in rows if n != "seed=0"]
    assert rows["seed=0"]["status"] == "ok"
    assert rows[hung]["status"].startswith("timed out: still running after --trial-timeout 45 s"), rows[hung]
    assert f"trial {hung} failed: timed out" in r.stderr
