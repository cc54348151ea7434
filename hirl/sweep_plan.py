"""The plan of a sweep: its file read into trials (:class:`Trial`), each trial's configs, and where a trial
marks itself done. ``hirl sweep`` (:mod:`hirl.sweep`) runs the plan."""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path
from typing import Any

from hirl.config import ComposeConfig, DiscoverConfig, config_from_dict, read_config_file
from hirl.errors import ConfigError

SECTIONS: dict[str, type] = {"discover": DiscoverConfig, "compose": ComposeConfig}
SET_BY_SWEEP = ("out", "resume", "force", "progress", "progress_position", "torch_threads", "parallel")
"""Run options each trial gets from the sweep (its own directory, resume, no bar, one torch thread)."""
PLAN = "sweep.json"


@dataclasses.dataclass(frozen=True)
class Trial:
    name: str
    params: dict[str, Any]
    """The values the grid or the list gave this trial, by the key the sweep file used."""
    values: dict[str, dict[str, Any]]
    """Per section (discover, compose): the keys its command gets, run options aside."""


# ---------------------------------------------------------------------------------------------- the plan
def _keys(section: str) -> set[str]:
    return {f.name for f in dataclasses.fields(SECTIONS[section])}


def _target(key: str, sections: list[str], source: str) -> list[tuple[str, str]]:
    """The (section, key) pairs a grid or trial key sets."""
    head, _, rest = key.partition(".")
    if rest and head in SECTIONS:
        if head not in sections:
            raise ConfigError(f"{source}: {key!r} names the {head} section, which the sweep file does not have")
        found = [(head, rest.replace("-", "_"))]
    else:
        k = key.replace("-", "_")
        found = [(s, k) for s in sections if k in _keys(s)]
    for s, k in found:
        if k not in _keys(s):
            raise ConfigError(f"{source}: {s} has no key {k!r}; known keys: {sorted(_keys(s))}")
        if k in SET_BY_SWEEP:
            raise ConfigError(f"{source}: {k!r} is set by the sweep for each trial; remove it")
    if not found:
        raise ConfigError(f"{source}: no section of the sweep ({', '.join(sections)}) has a key {key!r}")
    return found


def _absolute(section: str, values: dict[str, Any]) -> dict[str, Any]:
    """Paths as the user meant them from here: relative ones that exist made absolute (a trial runs elsewhere)."""
    out = dict(values)
    for k in {"discover": ("demos", "config"), "compose": ("library",)}[section]:
        v = out.get(k)
        if isinstance(v, str) and v and Path(v).exists():
            out[k] = str(Path(v).resolve())
    return out


def _fmt(v: Any) -> str:
    return json.dumps(v) if not isinstance(v, str) else v


def load_plan(path: Path) -> list[Trial]:
    """The trials of a sweep file, each checked as its command would check it; a mistake is a
    :class:`ConfigError` naming the file and the key."""
    raw = read_config_file(path)
    src = f"sweep file {path}"
    unknown = sorted(set(raw) - {*SECTIONS, "grid", "trials"})
    if unknown:
        raise ConfigError(f"{src}: unknown table(s) {unknown}; a sweep file has [discover], [compose], [grid], "
                          "[[trials]]")
    sections = [s for s in SECTIONS if s in raw]
    if not sections:
        raise ConfigError(f"{src}: give a [discover] or a [compose] table (the trials' base settings)")
    base: dict[str, dict[str, Any]] = {}
    for s in sections:
        if not isinstance(raw[s], dict):
            raise ConfigError(f"{src}: [{s}] must be a table of {s}'s keys")
        base[s] = {k.replace("-", "_"): v for k, v in raw[s].items()}
        for k in base[s]:
            _target(f"{s}.{k}", sections, f"{src} [{s}]")
    if "compose" in base and "discover" in base and "library" in base["compose"]:
        raise ConfigError(f"{src}: [compose] library: each trial composes its own discovered library; remove it")
    grid = raw.get("grid", {})
    if not isinstance(grid, dict) or any(not isinstance(v, list) or not v for v in grid.values()):
        raise ConfigError(f"{src}: [grid] maps each key to a non-empty list of values, e.g. seed = [0, 1, 2]")
    listed = raw.get("trials", [{}])
    if not isinstance(listed, list) or not listed or any(not isinstance(t, dict) for t in listed):
        raise ConfigError(f"{src}: [[trials]] is a list of tables of keys")
    trials: list[Trial] = []
    for entry, combo in itertools.product(listed, itertools.product(*grid.values())):
        point = dict(zip(grid, combo, strict=True))
        params = {**entry, **point}
        values = {s: dict(v) for s, v in base.items()}
        if "label" in params and not isinstance(params["label"], str):
            raise ConfigError(f"{src}: label: a text that names a [[trials]] entry, got {params['label']!r}")
        for key, v in params.items():
            if key == "label":  # names the entry (a column of the tables), sets nothing
                continue
            for s, k in _target(key, sections, src):
                values[s][k] = v
        # a label stands for its entry's keys in the name
        shown = {**({"label": entry["label"]} if "label" in entry else entry), **point}
        name = ",".join(_fmt(v) if k == "label" else f"{k}={_fmt(v)}" for k, v in shown.items())
        name = name.replace("/", "_").replace(" ", "") or "base"
        if any(t.name == name for t in trials):
            raise ConfigError(f"{src}: two trials have the same settings ({name}); make each one different")
        values = {s: _absolute(s, v) for s, v in values.items()}
        trial = Trial(name=name, params=params, values=values)
        _check(trial, src)
        trials.append(trial)
    return trials


def _configs(trial: Trial, root: Path, *, resume: bool = False) -> dict[str, Any]:
    """The trial's configs, for its directory ``root``."""
    cfgs: dict[str, Any] = {}
    if "discover" in trial.values:
        out = root / "discover"
        again = resume and (out / "checkpoint.pt").exists()
        cfgs["discover"] = config_from_dict(DiscoverConfig, {
            **trial.values["discover"], "out": out, "resume": again, "force": not again, "progress": False,
            "torch_threads": 1}, source=f"trial {trial.name}: discover")
    if "compose" in trial.values:
        out = root / "compose"
        again = resume and (out / "checkpoint_hierarchical.pt").exists()
        lib = {"library": root / "discover" / "library"} if "discover" in trial.values else {}
        cfgs["compose"] = config_from_dict(ComposeConfig, {
            **trial.values["compose"], **lib, "out": out, "resume": again, "force": not again, "progress": False,
            "torch_threads": 1, "parallel": False}, source=f"trial {trial.name}: compose")
    return cfgs


def _check(trial: Trial, src: str) -> None:
    try:
        _configs(trial, Path("/nonexistent-sweep-check"))
    except ConfigError as exc:
        raise ConfigError(f"{src}: trial {trial.name}: {exc}") from None
    if "compose" in trial.values and "discover" not in trial.values and "library" not in trial.values["compose"]:
        raise ConfigError(f"{src}: [compose] alone needs library = an option library made by hirl discover")


def done_marker(trial_dir: Path) -> Path:
    """A trial's metrics file, written last: it marks the trial done."""
    return trial_dir / "metrics.json"
