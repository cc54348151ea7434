"""Typed configurations. One dataclass per command; one docstring line per field (shown by ``--help``).

A config file (TOML or JSON) gives defaults, command-line flags override them; unknown keys and values
out of range are a :class:`~hirl.errors.ConfigError` naming the key.
"""

from __future__ import annotations

from hirl.config.commands import (
    MAIN_JOB_KWARGS,
    DemosConfig,
    EvaluateConfig,
    ExpertsConfig,
    ReportConfig,
    RunConfig,
    SweepConfig,
)
from hirl.config.compose import ComposeConfig, ComposeSettings
from hirl.config.discover import DiscoverConfig, DiscoverSettings
from hirl.config.rules import HELD_OUT_SEED, check_fields, config_from_dict, parse_env_kwargs, read_config_file

__all__ = ["HELD_OUT_SEED", "MAIN_JOB_KWARGS", "ComposeConfig", "ComposeSettings", "DemosConfig", "DiscoverConfig",
           "DiscoverSettings", "EvaluateConfig", "ExpertsConfig", "ReportConfig", "RunConfig", "SweepConfig",
           "check_fields", "config_from_dict", "parse_env_kwargs", "read_config_file"]
