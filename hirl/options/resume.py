"""What a ``--resume`` may change: where things go and how long to train, never what is trained.

A resume continues the same run, so a checkpoint's settings are compared with the resuming run's, key by
key; any difference outside :data:`RESUMABLE_KEYS` is refused, naming the key, both values and the fix.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hirl.config import DiscoverConfig
from hirl.errors import CheckpointError

RESUMABLE_KEYS = ("demos", "out", "steps", "progress", "progress_position", "eval_episodes", "checkpoint_every",
                  "torch_threads", "vec_env")
"""Settings a resume may change: where things go and how long to train, not what is trained (the demo file
may move; its content is checked by hash)."""
UNCHECKED_KEYS = ("resume", "force", "env", "env_kwargs")
"""Not compared here: the run's mode, and the env (checked against the checkpoint's env id and kwargs)."""
LEGACY_VALUES: dict[str, Any] = {"prior": "uniform", "termination": 0.1, "explore": 0.0, "switch_cost": 20.0,
                                 "option_networks": None}
"""What a checkpoint from before a setting existed ran with (the paper's configuration)."""


def check_resume_config(config: DiscoverConfig, saved: dict[str, Any], path: Path | str) -> None:
    """Refuse a resume of the checkpoint at ``path`` (trained with the settings ``saved``) by ``config`` where
    they differ in anything but :data:`RESUMABLE_KEYS`: a :class:`CheckpointError` naming the key."""
    for key, value in config.to_dict().items():
        if key in RESUMABLE_KEYS or key in UNCHECKED_KEYS:
            continue
        old = saved.get(key, LEGACY_VALUES.get(key, value))
        if isinstance(old, list):
            old = list(old)
        if old != value:
            raise CheckpointError(
                f"{path}: the checkpoint was trained with {key}={old!r}, this run asks {value!r}; a resume "
                f"continues the same run: pass --{key.replace('_', '-')} {old}, or use a fresh --out (settings "
                f"a resume may change: {', '.join(RESUMABLE_KEYS)})")
