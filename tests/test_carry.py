"""benchmarks/carry.py: a run stopped mid-way, exported into a checkpoints folder, its run folder and demos
gone (a fresh clone), continued from the export alone: the run that was interrupted, bit for bit."""

from __future__ import annotations

import importlib.util
import json
import shlex
import shutil
import sys
from pathlib import Path

import pytest
import torch
from test_run_checkpoint import _stop_at

from hirl.checkpoint import load_checkpoint
from hirl.demos import load_demos
from hirl.options.run_checkpoint import CHECKPOINT_KIND
from hirl.options.structure import ESTEP_FILE
from hirl.options.trainer import IntentionGAN

ROOT = Path(__file__).resolve().parents[1]


def _carry():
    spec = importlib.util.spec_from_file_location("carry", ROOT / "benchmarks" / "carry.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _trained(path: Path) -> dict:
    ck = load_checkpoint(path, kind=CHECKPOINT_KIND)
    # what the run trained: every weight, optimiser state, history entry, step count, label and prior (not
    # the run's out, its wall time or the random state at the end, which a finished CLI run writes after its
    # last rollout and the API run here after learn() returns)
    return {k: v for k, v in ck.items() if k not in ("config", "wall_time", "rng")}


@pytest.mark.timeout(300)
@pytest.mark.heavy
def test_a_run_continued_from_its_exported_checkpoint_on_a_fresh_clone_is_the_run_left_alone(tmp_path,
                                                                                               monkeypatch):
    from discover_configs import default_config

    carry = _carry()
    monkeypatch.chdir(tmp_path)
    # the command as a user records it: `hirl`, which need not be on the PATH (a venv not activated)
    make = "hirl demos --env hirl/PointMass-v0 --episodes 20 --seed 0 --no-progress --out runs/pm/demos.hdf5"
    monkeypatch.setenv("PATH", str(Path(sys.executable).parent.parent / "nowhere"))
    demos_path = Path("runs/pm/demos.hdf5")
    demos_path.parent.mkdir(parents=True)
    from hirl.cli import main
    assert main(shlex.split(make)[1:]) == 0
    demos = load_demos(demos_path)

    def config(out: str):
        return default_config(Path(out), demos_path, steps=512, n_steps=64, seed=3)  # rollouts of 128 env steps

    whole = IntentionGAN(config=config("runs/whole"), demos=demos).learn()
    Path("runs/part").mkdir()
    shutil.copy(Path("runs/whole") / ESTEP_FILE, "runs/part")  # the same E-step, read from its cache
    part = IntentionGAN(config=config("runs/part"), demos=demos)
    part.learn(callback=_stop_at(part, 200))
    assert part.stopped and 200 <= part.stopped_at < 512
    dest = carry.export(Path("runs/part"), "pm_run", make, root=tmp_path / "checkpoints")
    meta = json.loads((dest / "run.json").read_text())
    assert meta["steps_done"] == part.stopped_at and meta["steps"] == 512
    shutil.rmtree("runs")  # the fresh clone: no run folder, no demos
    assert carry.resume("pm_run", root=tmp_path / "checkpoints", extra=["--no-progress"]) == 0
    assert Path("runs/pm/demos.hdf5").exists()  # made again, by the recorded command
    resumed = _trained(Path("runs/part/checkpoint.pt"))
    assert resumed["num_timesteps"] == whole.learner.num_timesteps
    _same(resumed, _trained(whole.save_checkpoint(tmp_path / "whole.pt")))
    # and it continued, not started over (a fresh run is the same run too): the resumed process logged no step
    # before the one the export was made at
    assert min(_logged_steps(Path("runs/part/tb"))) > part.stopped_at


def _logged_steps(tb: Path) -> list[int]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (run,) = tb.iterdir()
    ea = EventAccumulator(str(run))
    ea.Reload()
    return [e.step for tag in ea.Tags()["scalars"] for e in ea.Scalars(tag)]


def _same(a, b, where: str = "") -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True, msg=where)
    else:
        assert a == b, where


def test_an_export_over_the_size_bound_is_refused_and_leaves_the_old_one(tmp_path, monkeypatch, capsys):
    carry = _carry()
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.pt").write_bytes(b"\0" * int((carry.LIMIT_MB + 0.1) * 2**20))
    old = tmp_path / "checkpoints" / "big"
    old.mkdir(parents=True)
    (old / "checkpoint.pt").write_bytes(b"old")
    with pytest.raises(SystemExit) as exc:
        carry.export(run, "big", "hirl demos ...", root=tmp_path / "checkpoints")
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {run / 'checkpoint.pt'}: 5.1 MB, over the 5 MB") and "\n" not in err
    assert (old / "checkpoint.pt").read_bytes() == b"old"
