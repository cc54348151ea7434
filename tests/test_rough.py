"""Rough demos (hirl.rough, `hirl demos --rough`): the expert pauses, takes detours and acts noisily, the same
way from the same seed; the file says how rough; the E-step keeps the intentions asked for on rough demos, and a
run that ends with fewer says so at its end."""

from __future__ import annotations

import json
import re

import h5py
import numpy as np
import pytest

from hirl.cli import main
from hirl.errors import ConfigError
from hirl.rough import ROUGH, STRESS, Roughness, roughen


def _steer(_obs):
    return np.array([0.5, -0.5], np.float32)


def test_a_rough_expert_pauses_detours_and_is_noisy_the_same_way_from_the_same_seed():
    low, high = -np.ones(2), np.ones(2)
    rough = Roughness(pause=0.2, pause_steps=(3, 3), detour=0.0)
    acts = [roughen(_steer, rough, np.random.default_rng(0), low, high) for _ in range(2)]
    a, b = (np.stack([f(None) for _ in range(200)]) for f in acts)
    np.testing.assert_array_equal(a, b)
    paused = np.all(a == 0, axis=1)
    assert 0.3 < paused.mean() < 0.6  # pauses of 3 steps, starting at 20 % of the others
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, paused.astype(int), 0])))[::2]
    assert set(runs[:-1].tolist()) <= {3, 6, 9}  # whole pauses (one may start as another ends; the last cut off)
    noisy_expert = roughen(_steer, Roughness(noise=0.3), np.random.default_rng(1), low, high)
    noisy = np.stack([noisy_expert(None) for _ in range(500)])
    assert abs(noisy[:, 0].std() - 0.3) < 0.05 and np.all(np.abs(noisy) <= 1)
    assert roughen(_steer, Roughness(), np.random.default_rng(0), low, high) is _steer  # none: the expert itself
    with pytest.raises(ConfigError, match="pause_steps"):
        Roughness(pause_steps=(5, 2))


def test_rough_demos_keep_the_intentions_asked_for_and_a_run_that_ends_with_fewer_says_so(tmp_path, capsys):
    """A two-skill scene where the state decides the skill, 25 rough demos per skill. Asked for 2, the E-step
    keeps 2 and splits them by skill (the merge by an absolute threshold took the four groups for one
    behaviour: one intention, NMI 0). Asked for 3, it ends with 2, and the run says so, with the merge and
    what to try."""
    demos = tmp_path / "rough.hdf5"
    assert main(["demos", "--env", "hirl/PointMass-v0", "--env-kwargs", '{"start": "staged"}', "--episodes", "50",
                 "--roughness", '{"noise": 0.6, "pause": 0.1}', "--out", str(demos), "--no-progress"]) == 0
    with h5py.File(demos) as f:
        assert json.loads(f.attrs["roughness"])["noise"] == 0.6
    capsys.readouterr()

    def discover(k: int) -> str:
        assert main(["discover", "--demos", str(demos), "--intentions", str(k), "--steps", "512", "--n-steps", "256",
                     "--eval-episodes", "4", "--out", str(tmp_path / f"run{k}"), "--no-progress",
                     "--bc-steps", "300"]) == 0
        return capsys.readouterr().err

    two = discover(2)
    assert "the policy has 2 intentions (--intentions 2)" in two
    nmi = float(re.search(r"NMI vs their hidden labels ([0-9.]+) \(scoring only\)", two).group(1))
    assert nmi >= 0.8, two  # measured 0.88
    three = discover(3)
    assert "the policy has 2 intentions (--intentions 3)" in three
    assert ("warning: the split looks incomplete: the policy has 2 intentions for --intentions 3: the E-step merged "
            "its groups ") in three and "lower --merge-threshold" in three


def test_the_rough_presets_are_what_the_help_says():
    assert (ROUGH.noise, ROUGH.pause, ROUGH.pause_steps, ROUGH.epsilon, ROUGH.detour, ROUGH.detour_steps) == (
        0.06, 0.006, (3, 9), 0.01, 0.004, (5, 10))
    assert (STRESS.noise, STRESS.pause, STRESS.pause_steps, STRESS.epsilon, STRESS.detour, STRESS.detour_steps) == (
        0.3, 0.03, (3, 9), 0.05, 0.02, (5, 10))


def test_demos_of_an_expert_that_often_fails_say_how_often_it_passed(tmp_path, capsys):
    """Failed expert episodes are replaced, so a file of rough demos that all pass hides how often the rough
    expert failed (Reacher-2 at the stress level: about 1 in 4 passes). The file records, per demo, the failed episodes
    dropped before it, and `hirl demos` prints the pass rate. Episode e resets with seed + e, so each demo's
    seed tells how many episodes were tried before it, whatever the code counts."""
    out = tmp_path / "rough.hdf5"
    assert main(["demos", "--env", "hirl/MultiReacher-v0", "--env-kwargs", '{"num_targets": 2}', "--episodes", "6",
                 "--seed", "5", "--roughness", json.dumps(STRESS.to_dict()), "--out", str(out),
                 "--no-progress"]) == 0
    err = capsys.readouterr().err
    with h5py.File(out) as f:
        seeds = [int(f[f"data/demo_{i}"].attrs["seed"]) for i in range(6)]
        replaced = [int(f[f"data/demo_{i}"].attrs["replaced"]) for i in range(6)]
    assert replaced == [s - prev - 1 for s, prev in zip(seeds, [4, *seeds[:-1]], strict=True)]
    tried = seeds[-1] - 5 + 1
    assert tried > 6  # the rough expert failed some episodes
    assert f"{tried - 6} failed episodes replaced: the experts passed 6 of {tried} ({100 * 6 / tried:.0f} %: " in err
    clean = tmp_path / "clean.hdf5"
    assert main(["demos", "--env", "hirl/MultiReacher-v0", "--env-kwargs", '{"num_targets": 2}', "--episodes", "4",
                 "--out", str(clean), "--no-progress"]) == 0
    assert "replaced" not in capsys.readouterr().err  # every episode passed: nothing to say


def test_the_rough_demonstrator_passes_most_of_its_episodes_and_the_stress_one_few(tmp_path, capsys):
    """`--rough` is a person who mostly does the skill (Reacher-2, 40 demos, seed 0: 80 % of its episodes pass;
    86 % over 200), STRESS five times rougher (28 %): what the robustness table's rough and stress columns
    stand for."""
    def pass_rate(*how: str) -> float:
        out = tmp_path / "d.hdf5"
        assert main(["demos", "--env", "hirl/MultiReacher-v0", "--env-kwargs", '{"num_targets": 2}', "--episodes",
                     "40", "--seed", "0", *how, "--out", str(out), "--force", "--no-progress"]) == 0
        return float(re.search(r"the experts passed 40 of \d+ \((\d+) %", capsys.readouterr().err).group(1))

    assert pass_rate("--rough") >= 75
    assert pass_rate("--roughness", json.dumps(STRESS.to_dict())) <= 40
