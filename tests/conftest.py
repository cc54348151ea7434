from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import warnings

import numpy as np
import pytest
import torch

import hirl  # noqa: F401

warnings.filterwarnings("ignore", message=".*Box observation space.*infinity.*")
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def pm_demos(tmp_path_factory):
    """A small point-mass demo file (2 goals), made once per session."""
    from hirl.demos import collect_demos, write_demos

    path = tmp_path_factory.mktemp("demos") / "pm.hdf5"
    write_demos(path, collect_demos("hirl/PointMass-v0", episodes=40, seed=0, progress=False),
                env_id="hirl/PointMass-v0")
    return path


@pytest.fixture(scope="session")
def reacher_demos(tmp_path_factory):
    from hirl.demos import collect_demos, write_demos

    path = tmp_path_factory.mktemp("demos") / "reacher2.hdf5"
    kw = {"num_targets": 2}
    write_demos(path, collect_demos("hirl/MultiReacher-v0", env_kwargs=kw, episodes=20, seed=0, progress=False),
                env_id="hirl/MultiReacher-v0", env_kwargs=kw)
    return path


@pytest.fixture
def rng():
    return np.random.default_rng(0)
