"""Helper processes that ``hirl run`` and ``hirl compose`` start beside their own work (spawned, so each imports
afresh and shares no state with its parent)."""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable
from typing import Any


def start(target: Callable[..., Any], *args: Any, name: str, nice: int = 0, **kwargs: Any) -> Any:
    """``target(*args, **kwargs)`` in a spawned process named ``name``, started; with ``nice``, at that lower
    priority (POSIX), so it runs where the jobs ahead of it leave a core idle."""
    proc = mp.get_context("spawn").Process(target=_run, args=(nice, target, args, kwargs), name=name)
    proc.start()
    return proc


def stop(*procs: Any) -> None:
    """Terminate those of ``procs`` still running (None: one never started) and wait for them."""
    for proc in procs:
        if proc is not None and proc.is_alive():
            proc.terminate()
            proc.join()


def _run(nice: int, target: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> None:
    if nice and hasattr(os, "nice"):
        os.nice(nice)
    target(*args, **kwargs)
