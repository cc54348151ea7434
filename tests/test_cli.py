"""The command line: the documented commands work end to end; user mistakes are one clear line."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest
from discover_configs import TINY_BC_STEPS
from written import stray

from hirl.cli import main


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hirl.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def test_demos_discover_evaluate_report(tmp_path, capsys, monkeypatch):
    """The documented commands end to end: the first as a real process (the installed entry point's path),
    the rest through the same main() in this process (no interpreter start-up per command). They write only
    where they are told: nothing in the working directory or the temp directory, nothing beside their files."""
    import tempfile

    cwd, tmp = tmp_path / "cwd", tmp_path / "tmp"
    cwd.mkdir()
    tmp.mkdir()
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))

    def cli(*args):
        rc = main([str(a) for a in args])
        out, err = capsys.readouterr()
        return rc, out, err

    demos = tmp_path / "d.hdf5"
    r = run_cli("demos", "--env", "hirl/MultiReacher-v0", "--env-kwargs", '{"num_targets": 2}', "--episodes", 6,
                "--out", demos, "--no-progress", cwd=cwd)
    assert r.returncode == 0, r.stderr
    assert "wrote 6 demos" in r.stderr
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('n_steps = 256\nbatch_size = 64\neval_episodes = 2\nlambda_i = 0.3\nbc_steps = 300\n')
    out = tmp_path / "run"
    rc, _, err = cli("discover", "--demos", demos, "--intentions", 2, "--steps", 1024, "--out", out, "--config", cfg,
                     "--no-progress")
    assert rc == 0, err
    assert (out / "library" / "library.json").exists() and (out / "tb").exists()
    assert json.loads((out / "config.json").read_text())["lambda_i"] == 0.3  # from the config file
    rc, stdout, err = cli("evaluate", out, "--episodes", 2, "--json")
    assert rc == 0, err
    m = json.loads(stdout.strip().splitlines()[-1])
    for key in ("coverage", "per_skill_success", "min_normalized_return", "segmentation_nmi",
                "segmentation_accuracy", "generation_nmi"):
        assert key in m
    rc, stdout, _ = cli("evaluate", out, "--episodes", 2)
    assert "coverage" in stdout and "segmentation" in stdout
    rc, _, err = cli("report", out, "--out", tmp_path / "rep", "--episodes", 2)
    assert rc == 0, err
    for f in ("final_positions.png", "rewards_per_intention.png", "heatmap.png", "training.png", "report.md"):
        assert (tmp_path / "rep" / f).stat().st_size > 0
    # a finished run is not overwritten without --force; --resume continues it
    rc, _, err = cli("discover", "--demos", demos, "--steps", 1024, "--out", out, "--no-progress")
    assert rc == 2 and "--force" in err and "Traceback" not in err
    rc, _, err = cli("discover", "--demos", demos, "--steps", 2048, "--out", out, "--config", cfg, "--resume",
                     "--no-progress")
    assert rc == 0, err
    assert json.loads((out / "library" / "library.json").read_text())["config"]["steps"] == 2048
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cfg.toml", "cwd", "d.hdf5", "rep", "run", "tmp"]
    assert list(cwd.iterdir()) == [] and stray(tmp) == []


@pytest.mark.parametrize(("args", "match"), [
    (["frobnicate"], "unknown command"),
    (["discover", "--demos", "/nonexistent/d.hdf5", "--out", "/tmp/x"], "no such file"),
    (["discover", "--demos", "x.hdf5", "--lambda-i", "-1"], "lambda_i"),
    (["discover", "--demos", "x.hdf5", "--intentions", "0"], "intentions"),
    (["evaluate", "/nonexistent/lib"], "not an option library"),
    (["discover", "--config", "/nonexistent.toml"], "no such file"),
    (["demos", "--env-kwargs", "{oops", "--out", "/tmp/x.hdf5"], "env_kwargs"),
    (["demos", "--env", "hirl/PointMass-v0", "--out", "/proc/hirl-nope/d.hdf5"], "cannot write there"),
    (["report", "/nonexistent/lib", "--out", "/proc/hirl-nope"], "cannot write there"),
    (["compose", "/nonexistent/lib", "--out", "/proc/hirl-nope"], "cannot write there"),
    (["compose", "/nonexistent/lib", "--out", "/tmp/hirl-test-compose", "--option-steps", "0"], "option_steps"),
])
def test_user_mistakes_are_one_line(args, match, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err


def test_unknown_config_key(tmp_path, capsys):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"lambda_i": 0.1, "lamda_i": 2}))
    assert main(["discover", "--config", str(cfg)]) == 2
    assert "unknown key(s) ['lamda_i']" in capsys.readouterr().err


def test_help_explains_options():
    r = run_cli("discover", "--help")
    assert r.returncode == 0
    for opt in ("--lambda-i", "--intentions", "--continuous", "--resume", "--generator", "--noise-start"):
        assert opt in r.stdout


@pytest.mark.heavy
def test_sigkill_then_resume(tmp_path, kill_after_checkpoint, pm_demos, pm_estep):
    """A discover run killed with SIGKILL resumes from its last checkpoint and finishes (the E-step's labels
    from the pytest run's cache)."""
    import torch

    demos = pm_demos
    out = pm_estep(tmp_path / "run")
    args = [sys.executable, "-m", "hirl.cli", "discover", "--demos", str(demos), "--out", str(out), "--steps",
            "8192", "--n-steps", "256", "--checkpoint-every", "1024", "--eval-episodes", "1", "--no-progress",
            "--bc-steps", "300"]
    ck = out / "checkpoint.pt"
    done = kill_after_checkpoint(args, ck, "num_timesteps", settle=1.5)
    assert 0 < done < 8192
    r = subprocess.run([*args, "--resume"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert int(torch.load(ck, weights_only=True)["num_timesteps"]) >= 8192
    assert (out / "library" / "library.json").exists()


@pytest.mark.heavy
def test_sigterm_stops_discover_at_a_rollout_boundary_and_resumes(tmp_path, sigterm_once_learning, pm_demos, pm_estep):
    """SIGTERM stops a discover run at the next rollout boundary with its checkpoint written there (not the
    last periodic one, which never came: --checkpoint-every is beyond the run), exits 130 naming --resume,
    and --resume finishes the run (the E-step's labels from the pytest run's cache)."""
    import torch

    demos = pm_demos
    out = pm_estep(tmp_path / "run")
    args = [sys.executable, "-m", "hirl.cli", "discover", "--demos", str(demos), "--out", str(out), "--steps",
            "10000000", "--n-steps", "256", "--checkpoint-every", "100000000", "--eval-episodes", "0",
            "--no-progress", "--bc-steps", "300"]
    rc, err = sigterm_once_learning(args, out / "tb" / "discover_1")
    assert rc == 130, err
    assert "stopped by a signal" in err and "--resume" in err
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    n = int(ck["num_timesteps"])
    assert n > 0 and n % (256 * 2) == 0, n  # a rollout boundary (2 envs x 256 steps)
    assert f"env step {n} of" in err
    assert not (out / "library").exists()
    args[args.index("--steps") + 1] = str(n + 1024)
    r = subprocess.run([*args, "--resume"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert int(torch.load(out / "checkpoint.pt", weights_only=True)["num_timesteps"]) == n + 1024
    assert (out / "library" / "library.json").exists()


def test_the_readme_python_snippet_runs(tmp_path, monkeypatch, capsys):
    """The README's Python section, as written, on a smaller budget (the same calls)."""
    import re
    from pathlib import Path

    readme = (Path(__file__).parent.parent / "README.md").read_text()
    code = re.search(r"## Python.*?```python\n(.*?)```", readme, re.S).group(1)
    small = code.replace("steps=30_000", "steps=1024").replace("episodes=100", "episodes=20").replace(
        "bc_steps=1000", "bc_steps=50").replace("episodes=20, demos", "episodes=2, demos")
    assert small != code  # the budget is still set where the test expects it
    monkeypatch.chdir(tmp_path)
    exec(compile(small, "README.md", "exec"), {})
    assert "coverage" in capsys.readouterr().out


@pytest.mark.heavy
def test_sigterm_stops_the_main_jobs_discovery_pair_and_resume_finishes(tmp_path, sigterm_once_learning):
    """`hirl run` trains its two discovery runs as two `hirl discover` processes: a SIGTERM to it reaches both,
    each writes its checkpoint and stops, the job exits 130 naming --resume, and `hirl run --resume` finishes
    the whole job on a tiny budget: both libraries, the report, and the composition with its baselines."""
    out = tmp_path / "main"
    args = [sys.executable, "-m", "hirl.cli", "run", "--env", "hirl/PointMass-v0", "--env-kwargs", "{}", "--episodes",
            "4", "--steps", "8000", "--eval-episodes", "1", "--compose-steps", "400", "--bc-steps", str(TINY_BC_STEPS),
            "--out", str(out)]
    # the state run starts learning last; 8000 env steps take it ~4 s here, so the signal comes soon after
    rc, err = sigterm_once_learning(args, out / "discover_state" / "tb" / "discover_1", settle=0.5)
    assert rc == 130, err
    assert "stopped during discovery" in err and "--resume" in err
    # the state run was learning: it stopped at a rollout boundary; the paper's (quicker) may have finished
    assert (out / "discover_state" / "checkpoint.pt").exists() and not (out / "discover_state" / "library").exists()
    assert (out / "discover_paper" / "checkpoint.pt").exists()
    r = subprocess.run([*args, "--resume"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    # its last line: the job's wall clock and each stage's, which add up to it (to the rounding)
    last = r.stderr.strip().splitlines()[-1]
    m = re.fullmatch(r"hirl run: (\d+) min (\d+) s \(demos (\d+) s, discovery (\d+) s, composition (\d+) s, "
                     r"report (\d+) s\)", last)
    assert m, last
    total, stages = 60 * int(m[1]) + int(m[2]), [int(x) for x in m.groups()[2:]]
    assert stages[1] > 0 and stages[2] > 0 and abs(sum(stages) - total) <= 2, last
    summary = json.loads((out / "report" / "summary.json").read_text())
    assert [s["lambda_i"] for s in summary] == [0.5, 0.5]  # state-dependent intentions, the paper's beside
    assert (out / "discover_state" / "library" / "library.json").exists()
    assert (out / "discover_paper" / "library" / "library.json").exists()
    # both runs scored against the reference returns the job measured once
    ref = json.loads((out / "reference_returns.json").read_text())
    for run in ("discover_state", "discover_paper"):
        metrics = json.loads((out / run / "library" / "library.json").read_text())["metrics"]
        assert metrics["expert_return"] == ref["expert"] and metrics["random_return"] == ref["random"]
    assert (out / "report" / "final_positions.png").exists()
    # the point mass has a chained full task: the main job composes its options too, with both baselines
    comp = json.loads((out / "compose" / "summary.json").read_text())
    assert {"hierarchical", "flat", "manual_switch", "learned_switch"} <= set(comp)
    assert comp["hierarchical"]["env_steps"] >= 400 and comp["flat"]["env_steps"] >= 400
    report = (out / "report" / "report.md").read_text()
    assert "Composition" in report and (out / "report" / "agent_episode.gif").exists()
