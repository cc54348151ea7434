"""The configs' own checks (hirl.config): values out of range, combinations refused."""

from __future__ import annotations

import pytest

from hirl.config import DiscoverConfig
from hirl.errors import ConfigError


@pytest.mark.parametrize(("kw", "match"), [({"lambda_i": -1}, "lambda_i"), ({"intentions": 0}, "intentions"),
                                           ({"steps": 0}, "steps"), ({"generator": "dqn"}, "generator"),
                                           ({"env_kwargs": "{bad"}, "env_kwargs")])
def test_config_out_of_range(kw, match):
    with pytest.raises(ConfigError, match=match):
        DiscoverConfig(**kw)


def test_gmm_segment_needs_categories():
    with pytest.raises(ConfigError, match="segment"):
        DiscoverConfig(segment="gmm", continuous=True)


@pytest.mark.parametrize("kw", [{"doubtful": "drop"}, {"doubtful": "skip", "prior": "uniform"},
                                {"doubtful": "relabel", "segment": "switches"}])
def test_doubtful_needs_a_known_value_and_the_episodes_estep(kw):
    with pytest.raises(ConfigError, match="doubtful"):
        DiscoverConfig(**kw)
    DiscoverConfig(doubtful=kw["doubtful"] if kw["doubtful"] != "drop" else "keep")  # with the default E-step


def test_bc_term_refused_for_trpo():
    with pytest.raises(ConfigError, match="bc_coef"):
        DiscoverConfig(generator="trpo", bc_coef=0.5)


def test_settings_are_frozen_and_apart_from_the_run_options(tmp_path):
    import dataclasses

    from hirl.config import ComposeConfig, DiscoverSettings
    from hirl.config import compose as compose_config
    from hirl.config import discover as discover_config

    cfg = DiscoverConfig(demos=tmp_path / "d.hdf5", lambda_i=0.5, seed=3, steps=1000, progress=False)
    hp = cfg.settings
    assert type(hp) is DiscoverSettings and hp == DiscoverSettings(lambda_i=0.5, seed=3)
    assert not hasattr(hp, "steps") and not hasattr(hp, "demos")  # the run options are not settings
    with pytest.raises(dataclasses.FrozenInstanceError):
        hp.lambda_i = 0.1  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seed = 1  # type: ignore[misc]
    for mod, cls in ((discover_config, DiscoverConfig), (compose_config, ComposeConfig)):
        assert not set(mod.SETTINGS) & set(mod.RUN_OPTIONS)
        assert set(mod.SETTINGS) | set(mod.RUN_OPTIONS) == {f.name for f in dataclasses.fields(cls)}
        assert {"out", "resume", "progress", "steps"} <= set(mod.RUN_OPTIONS) and "seed" in mod.SETTINGS
