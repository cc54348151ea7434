from __future__ import annotations

import os
import shutil

os.environ.setdefault("MUJOCO_GL", "egl")
# one BLAS thread per test worker (set before numpy loads; the CLI's subprocesses inherit it): with two
# workers on two cores, numpy's default of a thread per core made the least-squares E-step tests 5x slower
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import warnings

import numpy as np
import pytest
import torch

import hirl  # noqa: F401

warnings.filterwarnings("ignore", message=".*Box observation space.*infinity.*")
torch.set_num_threads(1)


def _kill_after_checkpoint(args, checkpoint, counter: str, *, settle: float = 1.0, timeout: float = 120.0) -> int:
    """Start ``args`` as a real process, SIGKILL it ``settle`` s after ``checkpoint`` first appears, and
    return the checkpoint's ``counter`` (the steps it had saved)."""
    import signal
    import subprocess
    import time

    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + timeout
    while time.time() < deadline and not checkpoint.exists():
        time.sleep(0.2)
    time.sleep(settle)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert checkpoint.exists(), "no checkpoint was written before the kill"
    return int(torch.load(checkpoint, weights_only=True)[counter])


def _sigterm_once_learning(args, started, *, settle: float = 3.0, timeout: float = 120.0):
    """Start ``args`` as a real process, SIGTERM it ``settle`` s after ``started`` (a path SB3's logger makes
    inside learn(), once the signal handler is set) appears; return (exit code, stderr)."""
    import signal
    import subprocess
    import time

    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONWARNINGS": "ignore"})
    deadline = time.time() + timeout
    while not started.exists():
        assert proc.poll() is None and time.time() < deadline, proc.communicate()
        time.sleep(0.2)
    time.sleep(settle)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


@pytest.fixture
def sigterm_once_learning():
    """``stop(args, started, settle=3.0)``: run a real process, SIGTERM it once it is learning -> (rc, stderr)."""
    return _sigterm_once_learning


@pytest.fixture
def kill_after_checkpoint():
    """``kill(args, checkpoint, counter, settle=1.0)``: run a real process, SIGKILL it once it checkpointed."""
    return _kill_after_checkpoint


def make_demo_file(path, env_id, episodes, env_kwargs=None, end_on_success=(), after_success=0, chain=False):
    """Expert demos of ``env_id`` (seed 0) written to ``path``."""
    from hirl.demos import collect_demos, write_demos

    write_demos(path, collect_demos(env_id, env_kwargs=env_kwargs, episodes=episodes, seed=0, progress=False,
                                    end_on_success=tuple(end_on_success), after_success=after_success,
                                    chain=chain),
                env_id=env_id, env_kwargs=env_kwargs)
    return path


@pytest.fixture(scope="session")
def demo_file_factory(tmp_path_factory):
    """``factory(name, env_id, episodes, env_kwargs=None, end_on_success=(), after_success=0, chain=False)`` -> a
    demo file in a session temp dir."""
    return lambda name, *args, **kw: make_demo_file(tmp_path_factory.mktemp("demos") / name, *args, **kw)


@pytest.fixture(scope="session")
def pm_demos(demo_file_factory):
    """A small point-mass demo file (2 goals), made once per session."""
    return demo_file_factory("pm.hdf5", "hirl/PointMass-v0", 40)


@pytest.fixture(scope="session")
def pm_estep_file(pm_demos, tmp_path_factory, worker_id):
    """The E-step cache of ``pm_demos`` at the default settings and seed 0 (``estep.npz``), made once per
    pytest run, in the temp dir the xdist workers share (the first to need it makes it, under a file lock; the
    workers' demo files hold the same demos): a run whose ``--out`` holds it reads those labels instead of
    running the E-step again, as a rerun of the same command does (hirl.options.structure). For tests whose
    subject is not the E-step."""
    from discover_configs import default_config
    from filelock import FileLock

    from hirl.demos import load_demos
    from hirl.options.structure import ESTEP_FILE, label_episodes

    base = tmp_path_factory.getbasetemp()
    shared = base if worker_id == "master" else base.parent
    out = shared / "pm_estep"
    with FileLock(str(shared / "pm_estep.lock")):
        if not (out / ESTEP_FILE).exists():
            out.mkdir(exist_ok=True)
            label_episodes(default_config(out, pm_demos).settings, load_demos(pm_demos), out)
    return out / ESTEP_FILE


@pytest.fixture(scope="session")
def pm_estep(pm_estep_file):
    """``pm_estep(out)``: put the default E-step's cache of ``pm_demos`` (seed 0) in ``out``."""
    def put(out):
        out.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(pm_estep_file, out / pm_estep_file.name)
        return out
    return put


@pytest.fixture(scope="session")
def reacher_demos(demo_file_factory):
    return demo_file_factory("reacher2.hdf5", "hirl/MultiReacher-v0", 20, {"num_targets": 2})


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def pytest_collection_modifyitems(config, items):
    """The ``heavy`` tests first (a stable sort, so the rest keep their order): xdist hands the next test to
    whichever worker is free, so a minute-long test collected last leaves the other worker idle meanwhile."""
    items.sort(key=lambda item: item.get_closest_marker("heavy") is None)


def pytest_collection_finish(session):
    """What the imports and the collection made lives as long as the worker: out of the garbage collector's
    reach (:func:`gc.freeze`), as the ``hirl`` command does, since robosuite runs a full collection at each env
    close."""
    import gc

    gc.freeze()
