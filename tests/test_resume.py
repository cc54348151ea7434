"""What a resume may change (hirl.options.resume): the run options only, never a setting."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import pytest
from discover_configs import default_config

from hirl.config import DiscoverConfig
from hirl.config.discover import RUN_OPTIONS, SETTINGS
from hirl.demos import load_demos
from hirl.errors import CheckpointError, ConfigError
from hirl.options.resume import check_resume_config
from hirl.options.trainer import IntentionGAN


def test_a_resume_refuses_what_would_change_the_run(tmp_path, pm_demos, pm_estep, demo_file_factory):
    """A resume continues the same run: a changed lambda_I, prior or seed, other demos, or a budget below the
    steps already done is refused with the key and the fix, before any E-step (as the CLI's --resume builds the
    trainer); the budget itself may grow."""
    from hirl.errors import CheckpointError, ConfigError

    demos = load_demos(pm_demos)
    IntentionGAN(config=default_config(pm_estep(tmp_path), pm_demos, steps=1024, lambda_i=0.2), demos=demos).learn()
    estep_written = (tmp_path / "estep.npz").stat().st_mtime_ns
    for change, key in (({"lambda_i": 0.0}, "lambda_i"), ({"prior": "uniform"}, "prior"), ({"seed": 3}, "seed")):
        cfg = default_config(tmp_path, pm_demos, steps=1024, resume=True, **{"lambda_i": 0.2, **change})
        with pytest.raises(CheckpointError, match=f"{key}=.*pass --{key.replace('_', '-')}"):
            IntentionGAN(config=cfg, demos=demos).learn(resume=True)
    other = load_demos(demo_file_factory("pm_other.hdf5", "hirl/PointMass-v0", 12))
    with pytest.raises(CheckpointError, match="other demonstrations"):
        IntentionGAN(config=default_config(tmp_path, pm_demos, steps=1024, lambda_i=0.2, resume=True),
                     demos=other).learn(resume=True)
    with pytest.raises(ConfigError, match="past --steps 256"):
        IntentionGAN(config=default_config(tmp_path, pm_demos, steps=256, lambda_i=0.2, resume=True),
                     demos=demos).learn(resume=True)
    assert (tmp_path / "estep.npz").stat().st_mtime_ns == estep_written  # no refused resume ran an E-step
    # a run that finished a rollout past its --steps (e.g. stopped while scoring) resumes with the same --steps
    at = IntentionGAN(config=default_config(tmp_path, pm_demos, steps=1000, lambda_i=0.2, resume=True), demos=demos)
    assert at.learn(resume=True).learner.num_timesteps == 1024
    gan = IntentionGAN(config=default_config(tmp_path, pm_demos, steps=1536, lambda_i=0.2, resume=True),
                       demos=demos).learn(resume=True)
    assert gan.learner.num_timesteps >= 1536


def _changed(value: typing.Any, hint: typing.Any) -> typing.Any:
    """Another valid-looking value of a config field's type."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    literals = [v for a in [hint, *args] if typing.get_origin(a) is typing.Literal for v in typing.get_args(a)]
    if literals:
        return next(v for v in literals if v != value)
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 0.5 if value > 0 else 0.05
    if isinstance(value, tuple):
        return (*value, 8)
    if isinstance(value, Path):
        return value / "other"
    if value is None:
        return 0.5 if float in args else (2 if int in args else "x")
    return f"{value}_other"


def test_a_resume_refuses_every_setting_that_changes_the_run(tmp_path):
    """Every setting (DiscoverSettings' keys): changed, the resume check refuses it by name; every run option
    may change."""
    base = DiscoverConfig(demos=tmp_path / "d.hdf5", out=tmp_path)
    saved = base.to_dict()
    hints = typing.get_type_hints(DiscoverConfig)
    refused, invalid = [], []
    assert set(SETTINGS) | set(RUN_OPTIONS) == {f.name for f in dataclasses.fields(DiscoverConfig)}
    for f in dataclasses.fields(DiscoverConfig):
        if f.name in ("env", "env_kwargs", "resume"):  # the env is checked against the checkpoint's env itself
            continue
        try:
            cfg = dataclasses.replace(base, **{f.name: _changed(getattr(base, f.name), hints[f.name])})
        except ConfigError:
            invalid.append(f.name)
            continue
        if f.name in RUN_OPTIONS:
            check_resume_config(cfg, saved, "ck.pt")  # may change
            continue
        with pytest.raises(CheckpointError, match=f"trained with {f.name}="):
            check_resume_config(cfg, saved, "ck.pt")
        refused.append(f.name)
    assert {"lambda_i", "seed", "intentions", "prior", "segment", "switch_cost", "policy_hidden"} <= set(refused)
    assert len(refused) >= 40 and len(invalid) <= 3, (len(refused), invalid, refused)


def test_a_checkpoint_from_before_the_start_cache_resumes_where_the_cache_does_nothing(tmp_path):
    """A checkpoint whose settings lack start_cache ran with every start set up: on the gripper-pusher a resume
    must ask for --start-cache 0; on an env without the cache (point mass, Reacher) the key does not matter."""
    import hirl.envs  # noqa: F401  (registers the envs)

    base = DiscoverConfig(demos=tmp_path / "d.hdf5", out=tmp_path)
    old = {k: v for k, v in base.to_dict().items() if k != "start_cache"}
    for env_id in ("hirl/PointMass-v0", "hirl/MultiReacher-v0"):
        check_resume_config(base, old, "ck.pt", env_id=env_id)
    with pytest.raises(CheckpointError, match=r"start_cache=0.*--start-cache 0"):
        check_resume_config(base, old, "ck.pt", env_id="hirl/GripperPusher-v0")
    check_resume_config(dataclasses.replace(base, start_cache=0), old, "ck.pt", env_id="hirl/GripperPusher-v0")
