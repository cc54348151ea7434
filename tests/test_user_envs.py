"""Envs hirl did not write, named as gymnasium names them (``module:EnvId``): the example adapter of
docs/envs.md (examples/slider_env.py) through demos, discover and evaluate (demos and evaluate each a fresh
process that imports the module from the id alone); an env with no ground truth trains a library and says
there is nothing to score."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from discover_configs import TINY_BC_STEPS

ROOT = Path(__file__).resolve().parents[1]
SLIDER = "slider_env:slider/Slider-v0"


@pytest.fixture
def cli(monkeypatch, capsys):
    """hirl's main() in this process, with the example and the tests' env modules importable."""
    from hirl.cli import main

    monkeypatch.syspath_prepend(str(ROOT / "examples"))
    monkeypatch.syspath_prepend(str(ROOT / "tests"))

    def call(*args):
        rc = main([str(a) for a in args])
        return rc, capsys.readouterr().err
    return call


def run_cli(*args):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "examples"), str(ROOT / "tests")])}
    return subprocess.run([sys.executable, "-m", "hirl.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=600)


@pytest.mark.heavy
def test_the_example_adapter_end_to_end_by_its_module_id(tmp_path, cli):
    demos, out = tmp_path / "slider.hdf5", tmp_path / "run"
    r = run_cli("demos", "--env", SLIDER, "--episodes", 16, "--out", demos, "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "16 passed" in r.stderr
    tiny = ["--steps", 2048, "--n-steps", 256, "--batch-size", 64, "--no-progress", "--bc-steps", TINY_BC_STEPS]
    rc, err = cli("discover", "--demos", demos, "--intentions", 2, "--eval-episodes", 4, "--out", out, *tiny)
    assert rc == 0, err
    lib = json.loads((out / "library" / "library.json").read_text())
    assert lib["env_id"] == SLIDER  # recorded as given, resolved the same way on load
    r = run_cli("evaluate", out, "--episodes", 4, "--json")
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout.strip().splitlines()[-1])
    assert m["env_id"] == SLIDER and m["num_skills"] == 2 and "segmentation_nmi" in m
    # an env with no ground truth: discovery trains and writes its library, scoring says why it cannot score
    rc, err = cli("discover", "--demos", demos, "--env", "user_envs:usertest/TruthlessSlider-v0", "--intentions", 2,
                  "--prior", "uniform", "--segment", "none", "--eval-episodes", 4, "--out", tmp_path / "truthless",
                  *tiny)
    assert rc == 0, err
    assert "not scored: user_envs:usertest/TruthlessSlider-v0 reports no skill_success" in err
    assert (tmp_path / "truthless" / "library" / "library.json").exists()
    rc, err = cli("evaluate", tmp_path / "truthless", "--episodes", 2)
    assert rc == 2 and "no ground truth" in err and "Traceback" not in err


def test_an_unknown_module_or_id_is_one_line(cli, tmp_path):
    for env_id, said in (("no_such_module:x/Y-v0", "cannot import module 'no_such_module'"),
                         ("slider_env:slider/Nope-v0", "module slider_env imported")):
        rc, err = cli("demos", "--env", env_id, "--episodes", 2, "--out", tmp_path / "never.hdf5")
        assert rc == 2 and said in err, err
        assert len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("how, says", [("raise", "step() raised RuntimeError at step"),
                                       ("nan", "step() returned a non-finite observation (NaN or inf) at step"),
                                       ("shape", "step() returned an observation of shape (7,) at step")])
def test_an_env_that_fails_is_named_its_checkpoint_kept_and_the_run_resumes_once_fixed(cli, pm_demos, tmp_path,
                                                                                       how, says):
    import user_envs

    flaky = user_envs.FlakyPointMass
    out = tmp_path / "run"
    args = ["discover", "--demos", pm_demos, "--env", "user_envs:usertest/FlakyPointMass-v0", "--steps", 1024,
            "--n-steps", 128, "--checkpoint-every", 256, "--prior", "uniform", "--segment", "none", "--bc-steps", 0,
            "--eval-episodes", 0, "--out", out, "--no-progress"]
    flaky.steps, flaky.FAIL_AT, flaky.FAIL_HOW = 0, 700, how
    try:
        rc, err = cli(*args)
        assert rc == 2 and "--env user_envs:usertest/FlakyPointMass-v0: " + says in err, err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        import torch

        kept = torch.load(out / "checkpoint.pt", weights_only=True)["num_timesteps"]
        assert 256 <= kept < 700
        flaky.FAIL_AT = None  # the env fixed
        rc, err = cli(*args, "--resume")
        assert rc == 0, err
        assert (out / "library" / "library.json").exists()
    finally:
        flaky.FAIL_AT = None
