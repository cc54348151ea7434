from __future__ import annotations

import json
import shutil

import gymnasium as gym
import h5py
import numpy as np
import pytest

from hirl.demos import collect_demos, load_demos, write_demos
from hirl.errors import DemoFileError


def test_roundtrip_and_hidden_labels(pm_demos):
    d = load_demos(pm_demos, env=gym.make("hirl/PointMass-v0"))
    assert d.num_episodes == 40 and len(d) == 40 * 30
    assert d.env_id == "hirl/PointMass-v0" and d.skill_names == ("goal0", "goal1")
    assert set(np.unique(d.labels)) == {0, 1}
    obs, act = d.shuffled_pairs(np.random.default_rng(0))
    assert obs.shape == d.obs.shape and act.shape == d.actions.shape
    assert not np.array_equal(obs, d.obs)  # shuffled: no time order


def test_layout_is_robomimic_style(pm_demos):
    with h5py.File(pm_demos) as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        assert env_args["env_name"] == "hirl/PointMass-v0"
        g = f["data/demo_0"]
        for key in ("obs", "next_obs", "actions", "rewards", "dones"):
            assert key in g
        assert g.attrs["num_samples"] == len(g["actions"])
        assert "skill" in g.attrs


def test_same_seed_same_demos(tmp_path):
    a = collect_demos("hirl/PointMass-v0", episodes=4, seed=3, progress=False)
    b = collect_demos("hirl/PointMass-v0", episodes=4, seed=3, progress=False)
    c = collect_demos("hirl/PointMass-v0", episodes=4, seed=4, progress=False)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x["actions"], y["actions"])
    assert not np.allclose(a[0]["actions"], c[0]["actions"])


def test_end_on_success_stops_a_skills_demos_once_done():
    full = collect_demos("hirl/PointMass-v0", episodes=4, seed=0, progress=False)
    cut = collect_demos("hirl/PointMass-v0", episodes=4, seed=0, end_on_success=(0,), progress=False)
    # the first demo is the same episode, cut where goal 0 is reached (later ones draw other expert noise)
    np.testing.assert_array_equal(cut[0]["actions"], full[0]["actions"][: len(cut[0]["actions"])])
    for c in cut:
        if c["skill"] == 0:
            assert len(c["actions"]) < 30 and c["success"]
        else:
            assert len(c["actions"]) == 30
    with pytest.raises(ValueError, match="out of range"):
        collect_demos("hirl/PointMass-v0", episodes=2, end_on_success=(5,), progress=False)


def test_no_overwrite_without_force(pm_demos, tmp_path):
    p = tmp_path / "d.hdf5"
    shutil.copy(pm_demos, p)
    demos = collect_demos("hirl/PointMass-v0", episodes=2, seed=0, progress=False)
    with pytest.raises(FileExistsError, match="--force"):
        write_demos(p, demos, env_id="hirl/PointMass-v0")
    write_demos(p, demos, env_id="hirl/PointMass-v0", force=True)
    assert load_demos(p).num_episodes == 2


def test_robomimic_obs_group_is_read(tmp_path, pm_demos):
    p = tmp_path / "robomimic.hdf5"
    with h5py.File(pm_demos) as src, h5py.File(p, "w") as dst:
        src.copy("data", dst)
        for name in list(dst["data"].keys()):
            g = dst["data"][name]
            obs = g["obs"][()]
            del g["obs"]
            og = g.create_group("obs")
            og["a_pos"] = obs[:, :4]
            og["b_goals"] = obs[:, 4:]
        dst["data"].attrs["obs_keys"] = json.dumps(["a_pos", "b_goals"])
    d0, d1 = load_demos(pm_demos), load_demos(p)
    np.testing.assert_array_equal(d0.obs, d1.obs)


def _corrupt(src, dst, fn):
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        fn(f)
    return dst


@pytest.mark.parametrize(("mutate", "match"), [
    (lambda f: f["data/demo_3/actions"].__setitem__((5, 0), np.nan), r"demo_3.*'actions'.*non-finite"),
    (lambda f: f["data/demo_2/obs"].__setitem__((0, 1), np.inf), r"demo_2.*'obs'.*non-finite"),
    (lambda f: f["data"].attrs.__delitem__("env_args"), r"env_args.*missing env metadata"),
    (lambda f: (f["data/demo_1"].__delitem__("actions")), r"demo_1.*'actions'.*missing"),
    (lambda f: (f["data/demo_1"].__delitem__("actions"), f["data/demo_1"].create_dataset(
        "actions", data=np.zeros((30, 2), np.int64))), r"demo_1.*'actions'.*floats"),
    (lambda f: (f["data/demo_1"].__delitem__("actions"), f["data/demo_1"].create_dataset(
        "actions", data=np.zeros((29, 2)))), r"demo_1.*30 observations but 29 actions"),
    (lambda f: (f["data/demo_4"].__delitem__("obs"), f["data/demo_4"].create_dataset(
        "obs", data=np.zeros((30, 5)))), r"demo_4.*differs from the first demo"),
    (lambda f: [f["data"].__delitem__(k) for k in list(f["data"].keys())], r"holds no demos"),
    (lambda f: [f[f"data/{k}"].attrs.__setitem__("skill", 0) for k in f["data"].keys()],
     r"none of \['goal1'\]"),
    (lambda f: f["data/demo_0/actions"].__setitem__((0, 0), 5.0), r"demo_0.*outside the action space"),
])
def test_bad_files_are_refused_by_name(tmp_path, pm_demos, mutate, match):
    p = _corrupt(pm_demos, tmp_path / "bad.hdf5", mutate)
    with pytest.raises(DemoFileError, match=match) as info:
        load_demos(p, env=gym.make("hirl/PointMass-v0"))
    assert str(p) in str(info.value)


def test_truncated_and_missing_files(tmp_path, pm_demos):
    p = tmp_path / "trunc.hdf5"
    p.write_bytes(pm_demos.read_bytes()[:2000])
    with pytest.raises(DemoFileError, match="not a readable HDF5"):
        load_demos(p)
    with pytest.raises(DemoFileError, match="no such file"):
        load_demos(tmp_path / "nope.hdf5")
    empty = tmp_path / "empty.hdf5"
    empty.write_bytes(b"")
    with pytest.raises(DemoFileError):
        load_demos(empty)


def test_env_mismatch_names_both(reacher_demos):
    with pytest.raises(DemoFileError, match=r"observation.*MultiReacher-v0") as info:
        load_demos(reacher_demos, env=gym.make("hirl/MultiReacher-v0", num_targets=4))
    assert "num_targets" in str(info.value)


def test_demos_of_some_skills_load_and_say_which(tmp_path):
    """`hirl demos --skills 1` writes a file of one skill's demos that loads (the env's skill names are kept,
    the demonstrated ones recorded); a file whose demonstrated skill then loses its demos is refused."""
    from hirl.cli import main

    p = tmp_path / "goal1.hdf5"
    assert main(["demos", "--env", "hirl/PointMass-v0", "--skills", "1", "--episodes", "4", "--out", str(p),
                 "--no-progress"]) == 0
    d = load_demos(p)
    assert d.skill_names == ("goal0", "goal1") and set(d.labels.tolist()) == {1}
    with h5py.File(p) as f:
        assert json.loads(f.attrs["demo_skills"]) == [1]
    bad = _corrupt(p, tmp_path / "bad.hdf5", lambda f: f.attrs.__setitem__("demo_skills", json.dumps([0, 1])))
    with pytest.raises(DemoFileError, match=r"'demo_skills'.*none of \['goal0'\]"):
        load_demos(bad)


@pytest.mark.parametrize("fmt", ["hdf5", "minari"])
def test_demos_stopped_by_a_signal_leave_a_valid_file_of_those_collected_and_say_so(tmp_path, fmt):
    import re
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / ("d.hdf5" if fmt == "hdf5" else "d-v0")
    proc = subprocess.Popen([sys.executable, "-m", "hirl.cli", "demos", "--env", "hirl/PointMass-v0", "--episodes",
                             "1000000", "--out", str(out), "--format", fmt], stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    deadline = time.time() + 120
    while "ep/s" not in proc.stderr.read(200) and time.time() < deadline:  # the progress bar: collecting
        pass
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    n = int(re.search(r"after (\d+) of 1000000 demos", err).group(1))
    assert f"{out} is a valid demo file of those" in err
    from hirl.demos import load_demos

    assert load_demos(out).num_episodes == n > 0
