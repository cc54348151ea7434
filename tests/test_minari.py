"""Minari datasets in and out (hirl.minari_io): the same pairs and hidden labels as the HDF5 file, the same
checks against the env, and discover reading them. Made locally; nothing is downloaded."""

from __future__ import annotations

import numpy as np
import pytest

from hirl.cli import main
from hirl.demos import collect_demos, load_demos, write_demos
from hirl.envs import make_env
from hirl.errors import DemoFileError
from hirl.minari_io import is_minari_dataset, write_minari


@pytest.fixture(scope="module")
def pm_minari(tmp_path_factory):
    d = tmp_path_factory.mktemp("minari")
    demos = collect_demos("hirl/PointMass-v0", episodes=6, seed=0, progress=False)
    write_demos(d / "pm.hdf5", demos, env_id="hirl/PointMass-v0")
    path = write_minari(d / "pm-v0", demos, env_id="hirl/PointMass-v0")
    return d / "pm.hdf5", path


def test_a_minari_dataset_round_trips_the_pairs_and_the_hidden_labels(pm_minari, monkeypatch):
    h5, path = pm_minari
    assert is_minari_dataset(path)
    a, b = load_demos(h5), load_demos(path)
    for key in ("obs", "actions", "labels", "episode"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    assert b.skill_names == a.skill_names == ("goal0", "goal1") and b.env_id == "hirl/PointMass-v0"
    assert set(np.unique(b.labels)) == {0, 1}
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path.parent))  # by its name, where Minari keeps datasets
    np.testing.assert_array_equal(load_demos("pm-v0").obs, a.obs)


def test_a_dataset_of_another_env_is_refused_as_a_demo_file_is(pm_minari):
    _, path = pm_minari
    with pytest.raises(DemoFileError, match="observation_space"):
        load_demos(path, env=make_env("hirl/MultiReacher-v0", num_targets=2))
    with pytest.raises(DemoFileError, match="no such demo file or Minari dataset"):
        load_demos("nowhere-v0")


def test_demos_writes_minari_and_discover_reads_it(tmp_path, capsys):
    out = tmp_path / "pm-v0"
    assert main(["demos", "--env", "hirl/PointMass-v0", "--episodes", "6", "--format", "minari", "--out", str(out),
                 "--no-progress"]) == 0
    assert is_minari_dataset(out)
    assert main(["discover", "--demos", str(out), "--steps", "1024", "--n-steps", "256", "--eval-episodes", "0",
                 "--out", str(tmp_path / "run"), "--no-progress", "--bc-steps", "300"]) == 0
    assert (tmp_path / "run" / "library" / "library.json").exists()
    capsys.readouterr()
    # the library records the dataset, so scoring finds the demos again
    assert main(["evaluate", str(tmp_path / "run"), "--episodes", "2", "--json"]) == 0
    assert "segmentation_nmi" in capsys.readouterr().out
    # a Minari dataset is a directory named by its id; another env's spaces are refused by name
    assert main(["demos", "--env", "hirl/PointMass-v0", "--episodes", "2", "--format", "minari", "--out",
                 str(tmp_path / "plain"), "--no-progress"]) == 2
    assert "NAME-vN" in capsys.readouterr().err
    assert main(["discover", "--demos", str(out), "--env", "hirl/MultiReacher-v0", "--out", str(tmp_path / "r"),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "observation" in err[0], err
