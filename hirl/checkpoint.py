"""Atomic, versioned, weights-only checkpoints.

A checkpoint is one ``torch.save`` file holding only tensors, numbers, strings, lists and dicts, with
``format`` and ``kind`` keys. It is written to a temporary file in the same folder, fsynced, then
``os.replace``d over the old one, so a crash mid-write never leaves a half file in its place. Loading
uses ``torch.load(weights_only=True)``: a file with a pickled object payload is refused, no code runs.
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import random
import re
import signal
import tempfile
import threading
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hirl.errors import CheckpointError

FORMAT_VERSION = 1


def set_learner_parameters(learner: Any, params: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """``learner.set_parameters(params, exact_match=True)`` for an SB3 learner; weights that do not fit
    its networks raise :class:`CheckpointError` naming ``path``."""
    try:
        learner.set_parameters(params, exact_match=True)
    except (RuntimeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{path}: weights do not fit this configuration: {exc}") from None


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_target`)."""
    with atomic_target(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


@contextlib.contextmanager
def atomic_target(path: str | os.PathLike[str]) -> Iterator[str]:
    """Yield a temporary file beside ``path``; when the block succeeds, fsync it and ``os.replace`` it
    over ``path``. On any error the temporary file is removed and ``path`` is untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def save_checkpoint(path: str | os.PathLike[str], payload: dict[str, Any], *, kind: str) -> None:
    """Write ``payload`` (tensors and plain data only) atomically with a format header."""
    with atomic_target(path) as tmp:
        torch.save({"format": FORMAT_VERSION, "kind": kind, **payload}, tmp)


def load_checkpoint(path: str | os.PathLike[str], *, kind: str) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint`; refuse anything else with a clear error."""
    p = Path(path)
    if not p.exists():
        raise CheckpointError(f"{p}: no such checkpoint")
    if not zipfile.is_zipfile(p):
        raise CheckpointError(f"{p}: not a readable checkpoint (not a torch archive: truncated, corrupt or "
                              "another kind of file)")
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"Unsupported global: GLOBAL (\S+)", str(exc))
        what = f" (it names {found.group(1)})" if found else ""
        raise CheckpointError(
            f"{p}: refused: the file holds objects other than tensors and plain data{what}; hirl never "
            "unpickles code, and loading it with torch.load(weights_only=False) would run whatever it holds: do "
            "not, unless you made the file yourself") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        raise CheckpointError(f"{p}: not a readable checkpoint (truncated or corrupt?): {exc}") from None
    if not isinstance(obj, dict) or "format" not in obj or "kind" not in obj:
        raise CheckpointError(f"{p}: not a hirl checkpoint (no format/kind header)")
    if int(obj["format"]) > FORMAT_VERSION:
        raise CheckpointError(
            f"{p}: format version {obj['format']} is newer than this hirl reads ({FORMAT_VERSION}); upgrade hirl")
    if obj["kind"] != kind:
        raise CheckpointError(f"{p}: is a {obj['kind']!r} file, expected {kind!r}")
    return obj


def global_rng_state() -> dict[str, Any]:
    """The torch, numpy (legacy global) and Python RNG states, in checkpoint-safe form (tensors and JSON)."""
    name, keys, pos, has_gauss, cached = np.random.get_state(legacy=True)  # type: ignore[misc]
    return {"torch": torch.get_rng_state(),
            "numpy_global": json.dumps([name, np.asarray(keys).tolist(), int(pos), int(has_gauss), float(cached)]),
            "python": json.dumps(random.getstate())}


def set_global_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`global_rng_state` captured."""
    torch.set_rng_state(state["torch"])
    s = json.loads(state["numpy_global"])
    np.random.set_state((s[0], np.asarray(s[1], dtype=np.uint32), s[2], s[3], s[4]))
    random.setstate(_tuples(json.loads(state["python"])))


def _tuples(x: Any) -> Any:
    return tuple(_tuples(v) for v in x) if isinstance(x, list) else x


def read_json_meta(path: str | os.PathLike[str], *, kind: str, version: int, what: str, missing: str) -> dict[str, Any]:
    """The JSON metadata file of a saved artefact (option library, agent), checked for kind and format
    version; ``what`` names the artefact in errors, ``missing`` is the error when the file is absent."""
    p = Path(path)
    if not p.exists():
        raise CheckpointError(missing)
    try:
        meta = json.loads(p.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{p}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("kind") != kind:
        found = meta.get("kind") if isinstance(meta, dict) else None
        raise CheckpointError(f"{p}: not a hirl {what} (kind {found!r})")
    if int(meta.get("format", 0)) > version:
        raise CheckpointError(f"{p}: format {meta['format']} is newer than this hirl reads ({version}); upgrade hirl")
    return meta


@contextlib.contextmanager
def stop_on_signal(run: Any) -> Iterator[None]:
    """While a long run trains: the first SIGINT / SIGTERM sets ``run.stop_requested``, which the run's SB3
    callback turns into a clean stop (``hirl experts``: at the next env step; ``hirl discover``: at the next
    rollout boundary) with its checkpoint written; a second signal raises KeyboardInterrupt at once.
    Outside the main thread (where Python delivers no signals) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        if run.stop_requested:
            raise KeyboardInterrupt
        run.stop_requested = True

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
