"""Minari datasets (the Farama Foundation's standard for offline data) in and out, beside hirl's HDF5 files.

A dataset is a directory ``ROOT/NAME-vN`` (Minari's layout: ``data/metadata.json`` and the episodes); it is
named by a path to that directory, or by its Minari id alone (``NAME-vN``, ``NAMESPACE/NAME-vN``), looked
up where Minari keeps datasets (``$MINARI_DATASETS_PATH``, default ``~/.minari/datasets``). Nothing is
downloaded.

Each demo is one episode: observations (T+1, the last one after the final action), actions, the env's
rewards, a truncation at the end; the hidden skill label of each step travels in the episode's infos
(``infos["skill"]``, for scoring only). The dataset's metadata records the env spec (Minari's own), and
hirl's skill names and env kwargs (``hirl_skill_names``, ``hirl_env_kwargs``). A dataset hirl did not write
is read too: its skills are then unknown (labels -1).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hirl.errors import DemoFileError, HirlError

DATASET_ID = re.compile(r"([\w.-]+/)?[\w.-]+-v\d+")
"""A Minari dataset id: ``NAME-vN`` or ``NAMESPACE/NAME-vN``."""


def is_minari_dataset(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a Minari dataset's directory."""
    return (Path(path) / "data" / "metadata.json").is_file()


def _where(target: str | os.PathLike[str]) -> tuple[Path, str]:
    """(datasets root, dataset id): of a dataset's directory, or of a bare id under Minari's own root."""
    p = Path(target)
    if not p.is_dir() and DATASET_ID.fullmatch(str(target)):
        from minari.storage import get_dataset_path

        return get_dataset_path().resolve(), str(target)
    return p.parent.resolve(), p.name


@contextlib.contextmanager
def _root(root: Path) -> Iterator[None]:
    """Minari reads its datasets' root from the environment; set it for the duration."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def check_dataset_dir(target: str | os.PathLike[str]) -> None:
    """Refuse a directory to write a dataset into that is not named as a Minari id (``NAME-vN``)."""
    p = Path(target)
    if not DATASET_ID.fullmatch(p.name):
        raise HirlError(f"--out {p}: a Minari dataset's directory is named NAME-vN (its dataset id), e.g. "
                        f"{p.parent / (p.stem + '-v0')}")


def write_minari(target: str | os.PathLike[str], demos: list[dict[str, Any]], *, env_id: str,
                 env_kwargs: dict[str, Any] | None = None, force: bool = False) -> Path:
    """Write ``demos`` (as :func:`hirl.demos.collect_demos` returns them) as the Minari dataset at ``target``
    (``ROOT/NAME-vN``), with the env's skill names; returns its directory."""
    import minari
    from minari.data_collector import EpisodeBuffer

    from hirl.envs import make_env
    from hirl.envs.base import skill_info

    check_dataset_dir(target)
    p = Path(target)
    root, name = p.parent.resolve(), p.name
    if p.exists():
        if not force:
            raise HirlError(f"--out {p} exists; pass --force to overwrite it")
        with _root(root):
            minari.delete_dataset(name)
    kw = dict(env_kwargs or {})
    buffers = []
    for i, d in enumerate(demos):
        t = len(d["actions"])
        labels = np.asarray(d["labels"] if "labels" in d else np.full(t, int(d["skill"])), np.int64)
        truncated = np.zeros(t, bool)
        truncated[-1] = True
        buffers.append(EpisodeBuffer(
            id=i, seed=int(d["seed"]),
            observations=list(np.concatenate([d["obs"], d["next_obs"][-1:]]).astype(np.float32)),
            actions=list(np.asarray(d["actions"], np.float32)),
            rewards=[float(np.sum(r)) for r in np.asarray(d["rewards"], float).reshape(t, -1)],
            terminations=[False] * t, truncations=list(truncated),
            infos={"skill": np.concatenate([labels, labels[-1:]])}))
    env = make_env(env_id, **kw)
    skill_names = tuple(skill_info(env).skill_names)
    try:
        with _root(root), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r".*is set to None.*", category=UserWarning)
            ds = minari.create_dataset_from_buffers(
                name, buffers, env=env, algorithm_name="hirl scripted experts (hirl demos)", author="hirl",
                description=f"Unlabelled expert demos of {env_id}'s skills {list(skill_names)}, written by "
                            "`hirl demos --format minari`; infos['skill'] holds each step's hidden skill.",
                data_format="hdf5")
            ds.storage.update_metadata({"hirl_skill_names": json.dumps(list(skill_names)),
                                        "hirl_env_kwargs": json.dumps(kw)})
    finally:
        env.close()
    return root / name


def read_minari(target: str | os.PathLike[str]) -> dict[str, Any]:
    """The pairs of a Minari dataset (a directory or an id) as plain arrays and metadata: ``obs``, ``actions``,
    ``labels``, ``episode``, ``skill_names``, ``env_id``, ``env_kwargs``, ``spaces`` (observation, action)
    and ``path`` (its directory). A problem is a :class:`DemoFileError` naming the dataset."""
    import minari

    root, name = _where(target)
    where = str(root / name)
    if not is_minari_dataset(root / name):
        raise DemoFileError(str(target), "no such demo file or Minari dataset",
                            fix="make one with `hirl demos --env ID --episodes N --out FILE` (add --format minari "
                                "and --out ROOT/NAME-v0 for a Minari dataset)")
    try:
        with _root(root), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ds = minari.load_dataset(name)
            meta = ds.storage.metadata
            episodes = list(ds.iterate_episodes())
    except Exception as exc:  # minari raises several kinds on a broken dataset
        raise DemoFileError(where, f"not a readable Minari dataset ({type(exc).__name__}: {exc})",
                            fix="re-create it with `hirl demos --format minari`") from None
    spec = ds.spec.env_spec
    if spec is None:
        raise DemoFileError(where, "the dataset records no env spec", key="env_spec",
                            fix="write it with the env it was collected on (minari's env= argument)")
    try:
        names = tuple(json.loads(meta.get("hirl_skill_names", "[]")))
        env_kwargs = dict(json.loads(meta["hirl_env_kwargs"])) if "hirl_env_kwargs" in meta else dict(spec.kwargs)
    except (TypeError, ValueError) as exc:
        raise DemoFileError(where, f"hirl's metadata is not valid JSON ({exc})", key="hirl_skill_names") from None
    if not episodes:
        raise DemoFileError(where, "the dataset holds no episodes", fix="re-create it with --episodes N (N >= 1)")
    obs, act, lab, ep = [], [], [], []
    for i, e in enumerate(episodes):
        o, a = np.asarray(e.observations), np.asarray(e.actions)
        if o.ndim != 2 or a.ndim != 2 or len(o) != len(a) + 1:
            raise DemoFileError(where, f"expected T+1 observations and T actions as 2-D arrays, got {o.shape} and "
                                f"{a.shape}", demo=f"episode_{e.id}")
        skill = (e.infos or {}).get("skill")
        labels = np.asarray(skill[: len(a)], np.int64) if skill is not None else np.full(len(a), -1, np.int64)
        if names and not ((labels >= -1) & (labels < len(names))).all():
            raise DemoFileError(where, f"skill labels outside -1..{len(names) - 1}", demo=f"episode_{e.id}",
                                key="infos['skill']")
        obs.append(o[:-1].astype(np.float32))
        act.append(a.astype(np.float32))
        lab.append(labels)
        ep.append(np.full(len(a), i, np.int64))
    return {"obs": np.concatenate(obs), "actions": np.concatenate(act), "labels": np.concatenate(lab),
            "episode": np.concatenate(ep), "skill_names": names, "env_id": spec.id, "env_kwargs": env_kwargs,
            "spaces": (ds.observation_space, ds.action_space), "path": where}


__all__ = ["DATASET_ID", "check_dataset_dir", "is_minari_dataset", "read_minari", "write_minari"]
