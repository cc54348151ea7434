"""What a ``--resume`` may change: the run options (where things go, how long to train, how to report),
never the settings (what is trained).

A resume continues the same run, so the checkpoint's settings (:class:`~hirl.config.DiscoverSettings`, frozen)
are compared with the resuming run's, key by key; any difference is refused, naming the key, both values and
the fix. The env id and kwargs are checked against the checkpoint's by the checkpoint itself.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hirl.config import DiscoverConfig
from hirl.config.discover import RUN_OPTIONS
from hirl.config.rules import refuse_changed_settings
from hirl.envs.start_cache import offers_start_cache

LEGACY_VALUES: dict[str, Any] = {"prior": "uniform", "termination": 0.1, "explore": 0.0, "switch_cost": 20.0,
                                 "option_networks": None, "start_cache": 0, "doubtful": "keep",
                                 "bc_obs_noise": 0.0, "obs_std_floor": 0.0}
"""What a checkpoint from before a setting existed ran with (the paper's configuration)."""


def check_resume_config(config: DiscoverConfig, saved: dict[str, Any], path: Path | str,
                        env_id: str | None = None) -> None:
    """Refuse a resume of the checkpoint at ``path`` (trained with the settings ``saved``, on ``env_id``) by
    ``config`` where their settings differ: a :class:`~hirl.errors.CheckpointError` naming the key. A checkpoint
    from before ``start_cache`` ran with every start set up, which only matters on an env that offers the cache:
    on any other the key counts as unchanged."""
    legacy = dict(LEGACY_VALUES)
    if env_id is not None and not offers_start_cache(env_id):
        del legacy["start_cache"]
    refuse_changed_settings(config.settings.to_dict(), saved, path, RUN_OPTIONS, legacy)
