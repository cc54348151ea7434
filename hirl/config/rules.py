"""The rules every hirl config obeys, whatever the command (types, finite numbers, seeds, the first key that
breaks one named), and how configs are read: env kwargs as JSON, a config file as TOML or JSON, a dict of
keys refused where unknown. The value types the configs share are named here too."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import tomllib
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

from hirl.errors import CheckpointError, ConfigError

HELD_OUT_SEED = 10_000
"""The seed of the first evaluation episode, everywhere hirl scores (options, agents, switches, reports):
training and demo collection reset from seeds below it, so evaluation episodes are ones no run trained on."""


def _fits(value: Any, hint: Any) -> bool:
    """Whether ``value`` is of the (resolved) type ``hint``: int, float (an int too), bool, str, Path,
    Literal, ``X | None``, ``tuple[X, ...]``; other hints are not checked."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, a) for a in args)
    if origin is Literal:
        return value in args
    if origin is tuple:
        return isinstance(value, tuple) and all(_fits(v, args[0]) for v in value)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint in (str, Path):
        return isinstance(value, hint)
    return True


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls, include_extras=False)


def _type_name(hint: Any) -> str:
    if typing.get_origin(hint) is Literal:
        return " or ".join(repr(a) for a in typing.get_args(hint))
    return getattr(hint, "__name__", None) or str(hint).replace("pathlib.", "").replace("typing.", "")


def check_fields(cfg: Any) -> None:
    """The rules every config obeys, whatever the command: each value of its declared type (a path may be
    given as text), every number finite, a seed >= 0. Raises a :class:`ConfigError` naming the first key
    that breaks one."""
    hints = _hints(type(cfg))  # type: ignore[arg-type]
    for f in dataclasses.fields(cfg):
        value, hint = getattr(cfg, f.name), hints[f.name]
        if isinstance(value, str) and _fits(Path(value), hint) and not _fits(value, hint):  # a path given as text
            value = Path(value)
            object.__setattr__(cfg, f.name, value)  # (frozen configs too: this is their own check)
        if not _fits(value, hint):
            raise ConfigError(f"{f.name}: must be {_type_name(hint)}, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{f.name}: must be a finite number, got {value}")
        if f.name == "seed" and value < 0:
            raise ConfigError(f"seed: must be >= 0, got {value}")


Generator = Literal["ppo", "trpo", "sac"]
RewardForm = Literal["gail", "logd", "logit"]
TaskReward = Literal["sparse", "shaped"]
VecEnvKind = Literal["dummy", "subproc"]
BCCodes = Literal["posterior", "policy", "segment"]
Segment = Literal["episodes", "switches", "none", "gmm"]
Prior = Literal["state", "uniform"]
OptionNets = Literal["separate", "shared"]
Doubtful = Literal["keep", "skip", "relabel"]


def settings_dict(cfg: Any) -> dict[str, Any]:
    """A config's fields as JSON-able values (paths as text, tuples as lists)."""
    d = dataclasses.asdict(cfg)
    for k, v in d.items():
        if isinstance(v, Path):
            d[k] = str(v)
        elif isinstance(v, tuple):
            d[k] = list(v)
    return d


def refuse_changed_settings(settings: dict[str, Any], saved: dict[str, Any], path: Path | str,
                            run_options: Sequence[str], legacy: dict[str, Any] | None = None) -> None:
    """A resume continues the same run: where the ``settings`` differ from those the checkpoint at ``path`` was
    trained with (``saved``; a key it lacks counts as its ``legacy`` value, else as unchanged), a
    :class:`~hirl.errors.CheckpointError` naming the key, both values and the fix."""
    for key, value in settings.items():
        old = saved.get(key, (legacy or {}).get(key, value))
        if isinstance(old, list):
            old = list(old)
        if old != value:
            raise CheckpointError(
                f"{path}: the checkpoint was trained with {key}={old!r}, this run asks {value!r}; a resume "
                f"continues the same run: pass --{key.replace('_', '-')} {old}, or use a fresh --out (a resume "
                f"may change the run options only: {', '.join(k for k in run_options if k != 'resume')})")


def _need_all(cfg: Any, **least: float) -> None:
    """Each named key at least its given value; the first that is not is a :class:`ConfigError` naming it."""
    for key, low in least.items():
        value = getattr(cfg, key)
        if value < low:
            raise ConfigError(f"{key}: must be >= {low:g}, got {value}")


def parse_env_kwargs(text: str | None) -> dict[str, Any]:
    if text is None or text == "":
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(
            f"env_kwargs: not valid JSON ({exc}); example: --env-kwargs '{{\"num_targets\": 2}}'") from None
    if not isinstance(value, dict):
        raise ConfigError(f"env_kwargs: must be a JSON object, got {type(value).__name__}")
    return value


def read_config_file(path: str | Path) -> dict[str, Any]:
    """Read a TOML (``.toml``) or JSON (``.json``) config file into a dict (keys as in the dataclass, '-' or
    '_'); the suffix says which, any other suffix is refused."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {p}: no such file")
    kind = {".toml": "TOML", ".json": "JSON"}.get(p.suffix.lower())
    if kind is None:
        raise ConfigError(f"config file {p}: the suffix says the format, .toml or .json; rename it")
    try:
        raw = tomllib.loads(p.read_text()) if kind == "TOML" else json.loads(p.read_text())
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {p}: not valid {kind} ({exc})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"config file {p}: the config must be a table/object of keys")
    return {str(k).replace("-", "_"): v for k, v in raw.items()}


def config_from_dict(cls: type, values: dict[str, Any], *, source: str = "config") -> Any:
    """Build ``cls`` from ``values``, refusing unknown keys by name."""
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {unknown}; known keys: {sorted(names)}")
    kwargs = {}
    for k, v in values.items():
        f = names[k]
        if f.type in ("Path", "Path | None") and v is not None:
            v = Path(v)
        elif isinstance(v, list):
            v = tuple(v)
        elif k == "env_kwargs" and isinstance(v, dict):
            v = json.dumps(v)
        kwargs[k] = v
    return cls(**kwargs)
