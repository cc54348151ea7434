"""Demonstration files: write expert demos (collected by :mod:`hirl.collect`), read and validate them.

Layout (compatible with robomimic's HDF5 convention)::

    /                     attrs: hirl_format (int), skill_names (JSON), observation_space (JSON),
                                 action_space (JSON), demo_skills (JSON: the skills demonstrated,
                                 all by default, a subset with ``hirl demos --skills``)
    /data                 attrs: env_args (JSON: {"env_name", "env_kwargs", "type"}), total (int)
    /data/demo_0/obs      (T, obs_dim) float  -- or a robomimic group of per-key datasets, see below
    /data/demo_0/next_obs (T, obs_dim)
    /data/demo_0/actions  (T, act_dim) float
    /data/demo_0/rewards  (T,)   /data/demo_0/dones (T,)
    /data/demo_0/labels   (T,)   optional: the hidden skill of every step (demos that chain skills)
    /data/demo_0          attrs: num_samples, skill (hidden label, scoring only), skill_name, seed

robomimic writes ``obs`` as a group ``obs/<key>``; such files are read by concatenating the keys named
in ``data`` attr ``obs_keys`` (JSON list) or, failing that, in sorted order. A file whose ``env_name`` is a
robosuite env that hirl defines (``GripperPusher``: e.g. teleoperated demos converted by robomimic) is read
for its gymnasium id, with the env's own observation keys and its robosuite kwargs translated
(:func:`hirl.envs.robosuite_alias`).

Training sees the state-action pairs and which demo each came from (``episode``: pairs follow each other in
time within a demo, which the E-step of :mod:`hirl.options.segmentation` uses), never a label: the hidden
skill labels stay in the :class:`DemoSet` for scoring. The paper's configuration uses the pairs alone.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import h5py
import numpy as np

from hirl.checkpoint import atomic_target
from hirl.collect import collect_demos
from hirl.envs import make_env, robosuite_alias
from hirl.envs.base import skill_info
from hirl.errors import DemoFileError
from hirl.minari_io import DATASET_ID, is_minari_dataset, read_minari
from hirl.spaces import describe_space, space_str, spaces_match

FORMAT_VERSION = 1


@dataclass(frozen=True)
class DemoSet:
    """Expert state-action pairs read from a demo file (validated on construction)."""

    obs: np.ndarray
    """(N, obs_dim) float32 observations."""
    actions: np.ndarray
    """(N, act_dim) float32 actions."""
    labels: np.ndarray
    """(N,) int hidden skill label of each pair (-1 if unknown); for scoring only."""
    episode: np.ndarray
    """(N,) int index of the demo each pair came from (pairs of one demo are contiguous, in time order)."""
    skill_names: tuple[str, ...]
    env_id: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    path: str = "<memory>"

    def __post_init__(self) -> None:
        n = len(self.obs)
        for name in ("actions", "labels", "episode"):
            if len(getattr(self, name)) != n:
                raise DemoFileError(self.path, f"{name} has {len(getattr(self, name))} rows, obs has {n}",
                                    key=name)
        if self.obs.ndim != 2 or self.actions.ndim != 2:
            raise DemoFileError(self.path, "obs and actions must be 2-D (pairs x features)")

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def num_episodes(self) -> int:
        return len(np.unique(self.episode))

    def unlabelled(self) -> DemoSet:
        """The same demos with every hidden label -1: what discovery is handed (it may learn from the states,
        actions and episode order only; the labels are for scoring, :mod:`hirl.options.imitation`)."""
        return dataclasses.replace(self, labels=np.full(len(self), -1, np.int64))

    @property
    def labelled(self) -> bool:
        """Whether every pair has its hidden skill label (scoring the segmentation needs them)."""
        return bool(len(self)) and bool((self.labels >= 0).all())

    def shuffled_pairs(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """All (s, a) pairs in a random order: what the discovery stage trains on."""
        idx = rng.permutation(len(self))
        return self.obs[idx], self.actions[idx]

    @functools.cached_property
    def _sha256(self) -> str:
        import hashlib

        h = hashlib.sha256(np.ascontiguousarray(self.obs).tobytes())
        h.update(np.ascontiguousarray(self.actions).tobytes())
        h.update(np.ascontiguousarray(self.episode).tobytes())
        return h.hexdigest()

    def sha256(self) -> str:
        """A hash of the pairs and their episode structure (what training read; labels and metadata left out),
        computed once per demo set (every checkpoint records it)."""
        return self._sha256

    def check_env(self, env: gym.Env) -> None:
        """Raise a :class:`DemoFileError` unless the demos fit ``env``'s spaces."""
        obs_space, act_space = env.observation_space, env.action_space
        assert isinstance(obs_space, gym.spaces.Box) and isinstance(act_space, gym.spaces.Box)
        if self.obs.shape[1:] != obs_space.shape:
            raise DemoFileError(
                self.path, f"observations have shape {self.obs.shape[1:]} but the env's observation space is "
                f"{obs_space}", key="obs", fix="pass the --env/--env-kwargs the demos were made with "
                f"(the file says {self.env_id} {json.dumps(self.env_kwargs)})")
        if self.actions.shape[1:] != act_space.shape:
            raise DemoFileError(
                self.path, f"actions have shape {self.actions.shape[1:]} but the env's action space is "
                f"{act_space}", key="actions", fix="use demos recorded on this env")
        low, high = act_space.low - 1e-6, act_space.high + 1e-6
        bad = np.where(np.any((self.actions < low) | (self.actions > high), axis=1))[0]
        if bad.size:
            ep = int(self.episode[bad[0]])
            raise DemoFileError(
                self.path, f"{bad.size} actions lie outside the action space {act_space} "
                f"(first: {self.actions[bad[0]].tolist()})", demo=f"demo_{ep}", key="actions",
                fix="clip the actions to the env's bounds or record them on the right env")


def write_demos(
    path: str | os.PathLike[str],
    demos: list[dict[str, Any]],
    *,
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    force: bool = False,
    roughness: dict[str, Any] | None = None,
) -> Path:
    """Write ``demos`` (as from :func:`collect_demos`) to an HDF5 file, atomically (``roughness``: how rough
    the experts acted, recorded as ``attrs["roughness"]``, :mod:`hirl.rough`)."""
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists; pass --force (force=True) to overwrite it")
    path.parent.mkdir(parents=True, exist_ok=True)
    env = make_env(env_id, **(env_kwargs or {}))
    names = skill_info(env).skill_names
    with atomic_target(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["hirl_format"] = FORMAT_VERSION
        if roughness:
            f.attrs["roughness"] = json.dumps(roughness)
        f.attrs["skill_names"] = json.dumps(list(names))
        f.attrs["observation_space"] = json.dumps(describe_space(env.observation_space))
        f.attrs["action_space"] = json.dumps(describe_space(env.action_space))
        chained = any("labels" in d for d in demos)
        f.attrs["demo_skills"] = json.dumps(list(range(len(names))) if chained else
                                            sorted({int(d["skill"]) for d in demos}))
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(
            {"env_name": env_id, "env_kwargs": env_kwargs or {}, "type": "hirl"})
        total = 0
        for i, d in enumerate(demos):
            g = data.create_group(f"demo_{i}")
            for key in ("obs", "next_obs", "actions", "rewards", "dones", "labels"):
                if key in d:
                    g.create_dataset(key, data=d[key], compression="gzip", compression_opts=4)
            g.attrs["num_samples"] = len(d["actions"])
            g.attrs["skill"] = int(d["skill"])
            g.attrs["skill_name"] = str(d["skill_name"])
            g.attrs["seed"] = int(d["seed"])
            g.attrs["success"] = bool(d["success"])
            if "replaced" in d:
                g.attrs["replaced"] = int(d["replaced"])  # failed expert episodes dropped for this one
            total += len(d["actions"])
        data.attrs["total"] = total
        f.flush()
    env.close()
    return path


DEMO_MEMBERS = frozenset({"obs", "next_obs", "actions", "rewards", "dones", "labels", "states", "action_dict"})
"""What a demo group may hold: hirl's datasets and robomimic's (``states``, ``action_dict``: read by neither)."""


def _refuse_links(path: str, group: h5py.Group, where: str = "") -> None:
    """Refuse soft and external links anywhere in the file: a demo file's data is the file's own (an external
    link would train on another file's data, named nowhere on the command line)."""
    for name in group:
        link = group.get(name, getlink=True)
        key = f"{where}/{name}" if where else name
        if isinstance(link, (h5py.SoftLink, h5py.ExternalLink)):
            kind = "an external link to " + link.filename if isinstance(link, h5py.ExternalLink) else "a soft link"
            raise DemoFileError(path, f"{kind}: demo files hold their own datasets, not links", key=key,
                                fix="write the data into the file itself (h5py: copy the dataset)")
        node = group.get(name)
        if isinstance(node, h5py.Group):
            _refuse_links(path, node, key)


def _json_attr(path: str, node: h5py.Group | h5py.File, key: str, kind: type, default: Any) -> Any:
    """A JSON attribute of ``kind`` (list, dict), ``default`` where absent; malformed is a DemoFileError."""
    if key not in node.attrs:
        return default
    try:
        value = json.loads(node.attrs[key])
    except (TypeError, ValueError) as exc:
        raise DemoFileError(path, f"attribute is not valid JSON ({exc})", key=f"attrs['{key}']") from None
    if not isinstance(value, kind):
        raise DemoFileError(path, f"attribute must be a JSON {kind.__name__}, got {type(value).__name__}",
                            key=f"attrs['{key}']")
    return value


def _read_obs(path: str, demo: str, g: h5py.Group, obs_keys: list[str] | tuple[str, ...] | None) -> np.ndarray:
    if "obs" not in g:
        raise DemoFileError(path, "missing dataset", demo=demo, key="obs",
                            fix="every demo needs obs and actions")
    node = g["obs"]
    if isinstance(node, h5py.Dataset):
        arr = node[()]
    else:  # robomimic: a group of per-key datasets
        keys = obs_keys or sorted(node.keys())
        missing = [k for k in keys if k not in node]
        if missing:
            raise DemoFileError(path, f"obs group lacks keys {missing}", demo=demo, key="obs",
                                fix="list the low-dim keys in data attr 'obs_keys'")
        parts = [np.asarray(node[k][()]).reshape(len(node[k]), -1) for k in keys]
        arr = np.concatenate(parts, axis=1) if parts else np.zeros((0, 0))
    return np.asarray(arr)


def load_demos(path: str | os.PathLike[str], env: gym.Env | None = None) -> DemoSet:
    """Read and validate a demo file; with ``env``, also check it against the env's spaces.

    Every problem is a :class:`~hirl.errors.DemoFileError` naming the file, the demo and the key.
    """
    p = str(path)
    if is_minari_dataset(p) or (not os.path.exists(p) and DATASET_ID.fullmatch(p)):
        return _from_minari(read_minari(p), env)
    if not os.path.exists(p):
        raise DemoFileError(p, "no such file", fix="make one with `hirl demos --env ID --episodes N --out FILE`")
    if os.path.isdir(p):
        raise DemoFileError(p, "a directory, not a demo file", fix="name the .hdf5 file `hirl demos` wrote")
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise DemoFileError(p, f"not a readable HDF5 file ({exc})",
                            fix="the file is truncated or not a demo file; re-create it with `hirl demos`") from None
    with f:
        if "data" not in f:
            raise DemoFileError(p, "no 'data' group", key="data", fix="demo files hold data/demo_k groups")
        _refuse_links(p, f)
        data = f["data"]
        if "env_args" not in data.attrs:
            raise DemoFileError(p, "missing env metadata", key="data.attrs['env_args']",
                                fix="add a JSON env_args attribute {\"env_name\": ID, \"env_kwargs\": {...}}")
        try:
            env_args = json.loads(data.attrs["env_args"])
            env_id = str(env_args["env_name"])
            env_kwargs = dict(env_args.get("env_kwargs", {}))
        except (ValueError, KeyError, TypeError) as exc:
            raise DemoFileError(p, f"env_args is not valid JSON with env_name ({exc})",
                                key="data.attrs['env_args']") from None
        alias = robosuite_alias(env_id)
        robomimic_keys: tuple[str, ...] | None = None
        if alias is not None:  # a robosuite/robomimic file of a hirl scene (e.g. teleoperated demos)
            try:
                env_id, robomimic_keys, env_kwargs = alias[0], alias[1], alias[2](env_kwargs)
            except ValueError as exc:
                raise DemoFileError(p, str(exc), key="data.attrs['env_args']",
                                    fix="collect the demos with the settings hirl's env uses") from None
        try:
            version = int(f.attrs.get("hirl_format", FORMAT_VERSION))
        except (TypeError, ValueError):
            raise DemoFileError(p, f"format version {f.attrs['hirl_format']!r} is not an integer",
                                key="hirl_format") from None
        if version > FORMAT_VERSION:
            raise DemoFileError(p, f"format version {version} is newer than this hirl reads ({FORMAT_VERSION})",
                                key="hirl_format", fix="upgrade hirl")
        names = tuple(str(n) for n in _json_attr(p, f, "skill_names", list, []))
        obs_keys = _json_attr(p, data, "obs_keys", list, None) or robomimic_keys
        demo_names = sorted((k for k in data.keys() if k.startswith("demo_")), key=lambda s: int(s.split("_")[1]))
        if not demo_names:
            raise DemoFileError(p, "the file holds no demos", key="data",
                                fix="re-create it with `hirl demos ... --episodes N` (N >= 1)")
        obs_l: list[np.ndarray] = []
        act_l: list[np.ndarray] = []
        lab_l: list[np.ndarray] = []
        ep_l: list[np.ndarray] = []
        for i, name in enumerate(demo_names):
            g = data[name]
            if not isinstance(g, h5py.Group):
                raise DemoFileError(p, "a demo must be a group of datasets", demo=name,
                                    fix="store obs, actions, ... under data/demo_k/")
            unknown = sorted(set(g.keys()) - DEMO_MEMBERS)
            if unknown:
                raise DemoFileError(p, f"unknown member(s) {unknown}", demo=name,
                                    fix=f"a demo holds only {', '.join(sorted(DEMO_MEMBERS))} (hirl's and robomimic's "
                                    "layout); drop the others")
            obs = _read_obs(p, name, g, obs_keys)
            if "actions" not in g:
                raise DemoFileError(p, "missing dataset", demo=name, key="actions")
            act = np.asarray(g["actions"][()])
            for key, arr in (("obs", obs), ("actions", act)):
                if arr.ndim != 2 or len(arr) == 0:
                    raise DemoFileError(p, f"expected a non-empty (T, dim) array, got shape {arr.shape}",
                                        demo=name, key=key)
                if not np.issubdtype(arr.dtype, np.floating):
                    raise DemoFileError(p, f"expected floats, got dtype {arr.dtype}", demo=name, key=key,
                                        fix="store observations and actions as float32/float64")
                if not np.all(np.isfinite(arr)):
                    row = int(np.where(~np.all(np.isfinite(arr), axis=1))[0][0])
                    raise DemoFileError(p, f"non-finite value (NaN/inf) at step {row}", demo=name, key=key,
                                        fix="drop or re-record this demo")
            if len(obs) != len(act):
                raise DemoFileError(p, f"{len(obs)} observations but {len(act)} actions", demo=name, key="actions")
            if obs_l and (obs.shape[1] != obs_l[0].shape[1] or act.shape[1] != act_l[0].shape[1]):
                raise DemoFileError(p, f"shape {obs.shape[1:]}/{act.shape[1:]} differs from the first demo's "
                                    f"{obs_l[0].shape[1:]}/{act_l[0].shape[1:]}", demo=name, key="obs")
            try:
                skill = int(g.attrs.get("skill", -1))
            except (TypeError, ValueError):
                raise DemoFileError(p, f"skill label {g.attrs['skill']!r} is not an integer", demo=name,
                                    key="attrs['skill']") from None
            if names and not -1 <= skill < len(names):
                raise DemoFileError(p, f"skill label {skill} outside 0..{len(names) - 1}", demo=name,
                                    key="attrs['skill']")
            if "labels" in g:  # a chained demo: its hidden skill per step
                step_labels = np.asarray(g["labels"][()])
                if step_labels.shape != (len(act),) or not np.issubdtype(step_labels.dtype, np.integer) or (
                        names and not ((step_labels >= -1) & (step_labels < len(names))).all()):
                    raise DemoFileError(p, f"expected {len(act)} integer skill labels in -1..{len(names) - 1}, got "
                                        f"shape {step_labels.shape} dtype {step_labels.dtype}", demo=name, key="labels",
                                        fix="store one hidden skill index per step, or drop the labels dataset")
            else:
                step_labels = np.full(len(act), skill, dtype=np.int64)
            obs_l.append(obs.astype(np.float32))
            act_l.append(act.astype(np.float32))
            lab_l.append(step_labels.astype(np.int64))
            ep_l.append(np.full(len(act), i, dtype=np.int64))
        labels = np.concatenate(lab_l)
        if names and np.all(labels >= 0):
            counts = np.bincount(labels, minlength=len(names))
            declared = "demo_skills" in f.attrs  # files before demo_skills hold demos of every skill
            key = "demo_skills" if declared else "skill_names"
            shown = _json_attr(p, f, "demo_skills", list, list(range(len(names))))
            empty = [names[k] for k in shown if 0 <= k < len(names) and counts[k] == 0]
            if empty:
                raise DemoFileError(p, f"declares demos of skills {[names[k] for k in shown]} but holds none of "
                                    f"{empty}", key=key, fix=f"collect demos of every skill, or drop it from {key}")
        if env is not None:
            _check_spaces(p, {key: _json_attr(p, f, key, dict, None) for key in ("observation_space", "action_space")
                              if key in f.attrs}, env, env_id, env_kwargs)
    demos = DemoSet(
        obs=np.concatenate(obs_l), actions=np.concatenate(act_l), labels=labels, episode=np.concatenate(ep_l),
        skill_names=names, env_id=env_id, env_kwargs=env_kwargs, path=p,
    )
    if env is not None:
        demos.check_env(env)
    return demos


def _check_spaces(path: str, described: dict[str, Any], env: gym.Env, env_id: str, env_kwargs: dict[str, Any]) -> None:
    """Refuse demos whose recorded spaces (``described``: key -> :func:`describe_space`) the env's do not match."""
    for key, desc in described.items():
        space = env.observation_space if key == "observation_space" else env.action_space
        if not spaces_match(desc, space):
            raise DemoFileError(path, f"made for {key} {space_str(desc)}, but the env has {space}", key=key,
                                fix=f"use --env {env_id} --env-kwargs '{json.dumps(env_kwargs)}'")


def _from_minari(d: dict[str, Any], env: gym.Env | None) -> DemoSet:
    """A :class:`DemoSet` of what :func:`~hirl.minari_io.read_minari` read, checked as a demo file is."""
    if env is not None:
        _check_spaces(d["path"], {"observation_space": describe_space(d["spaces"][0]),
                                  "action_space": describe_space(d["spaces"][1])}, env, d["env_id"], d["env_kwargs"])
    demos = DemoSet(obs=d["obs"], actions=d["actions"], labels=d["labels"], episode=d["episode"],
                    skill_names=d["skill_names"], env_id=d["env_id"], env_kwargs=d["env_kwargs"], path=d["path"])
    if env is not None:
        demos.check_env(env)
    return demos


__all__ = ["DEMO_MEMBERS", "FORMAT_VERSION", "DemoSet", "collect_demos", "load_demos", "write_demos"]
