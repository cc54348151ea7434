"""A run owns its output folder: a second run into it is refused with one line naming the owner (with
--resume and --force too), a lock left by a process that is gone is taken over and said so."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from hirl.cli import main
from hirl.run_lock import LOCK_NAME, lock_path, owned


def _hold(lock, seconds=60):
    """A real process that takes the lock ``lock`` and sleeps (killed by the test)."""
    code = ("import sys, time; from pathlib import Path; from hirl.run_lock import owned\n"
            f"with owned(Path({str(lock)!r}), 'hirl discover --out X'):\n"
            "    print('held', flush=True); time.sleep(%d)\n" % seconds)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


@pytest.mark.parametrize("extra", [[], ["--resume"], ["--force"]])
def test_a_second_run_into_a_live_runs_folder_is_refused_naming_the_owner(pm_demos, tmp_path, capsys, extra):
    out = tmp_path / "run"
    proc = _hold(lock_path(out))
    try:
        rc = main(["discover", "--demos", str(pm_demos), "--out", str(out), "--steps", "256", "--no-progress",
                   *extra])
        err = capsys.readouterr().err
        assert rc == 2 and f"pid {proc.pid}" in err and "in use by" in err, err
        assert len(err.strip().splitlines()) == 1, err
        assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]  # nothing read or written there
    finally:
        proc.kill()
        proc.wait()


def test_a_lock_left_by_a_killed_run_is_taken_over_and_said(tmp_path, capsys):
    lock = lock_path(tmp_path / "out")
    proc = _hold(lock)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert json.loads(lock.read_text())["pid"] == proc.pid  # the file stays; its flock went with the process
    notes: list[str] = []
    with owned(lock, "hirl compose", say=notes.append):
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    assert len(notes) == 1 and f"pid {proc.pid}" in notes[0] and "no longer running" in notes[0]
    assert not lock.exists()  # released: removed


def test_demos_lock_beside_their_file_and_the_lock_goes_when_the_run_ends(tmp_path, capsys):
    out = tmp_path / "d.hdf5"
    proc = _hold(lock_path(out, is_file=True))
    try:
        rc = main(["demos", "--env", "hirl/PointMass-v0", "--episodes", "2", "--out", str(out), "--no-progress"])
        assert rc == 2 and "in use by" in capsys.readouterr().err
        assert not out.exists()
    finally:
        proc.kill()
        proc.wait()
    t = time.time()
    assert main(["demos", "--env", "hirl/PointMass-v0", "--episodes", "2", "--out", str(out), "--no-progress"]) == 0
    assert out.exists() and not lock_path(out, is_file=True).exists() and time.time() - t < 60
