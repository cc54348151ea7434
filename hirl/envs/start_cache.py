"""Settled start states kept for reuse by training envs.

An env whose reset spends control steps on setting its start up (the gripper-pusher carries the held block
for ~30 steps before an in-hand episode) can keep those settled starts: with a cache of ``slots`` per start
mode, each reset draws a slot from the env's seeded stream; an empty slot is filled by running the set-up
from that slot's own seed (``seed``, the mode, the slot), a full one is restored. A slot's content is so a
function of the cache's seed and the slot alone, whichever env or episode filled it first: the starts are
``slots`` independent draws of the env's start distribution per mode, and a run is the same whether its envs
share a cache or fill their own.

Only training uses it (``hirl discover`` turns it on for its own training envs, see :func:`use_start_cache`);
demos, scoring, composition and every figure reset from a fresh set-up, so what is measured never starts
where training did by construction.

Seeded resets (``reset(seed=s)``) are a different matter: their start is a function of the seed, and scoring
resets one seed once per intention, expert and random-action run. :class:`SeededStarts` keeps the settled
start of each seeded reset a process has set up (with the random stream's state after it), and a later reset
with the same seed and settings restores it: the same start, bit for bit, as its set-up gives (tested),
without running the set-up again.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Any

import gymnasium as gym
import numpy as np


class StartCache:
    """``slots`` settled starts per start mode, filled on first use (see the module docstring)."""

    def __init__(self, slots: int, seed: int):
        if slots < 1:
            raise ValueError(f"a start cache needs at least one slot, got {slots}")
        self.slots, self.seed = int(slots), int(seed)
        self._states: dict[tuple[Hashable, int], Any] = {}
        self.filled = 0
        self.restored = 0

    def draw(self, rng: np.random.Generator) -> int:
        """The slot of this reset, from the env's own stream."""
        return int(rng.integers(self.slots))

    def slot_rng(self, mode_index: int, slot: int) -> np.random.Generator:
        """The stream a slot's set-up runs on."""
        return np.random.default_rng([self.seed, mode_index, slot])

    def get(self, mode: Hashable, slot: int) -> Any | None:
        state = self._states.get((mode, slot))
        if state is not None:
            self.restored += 1
        return state

    def put(self, mode: Hashable, slot: int, state: Any) -> None:
        self._states[(mode, slot)] = state
        self.filled += 1


_SHARED: dict[tuple[str, int, int], StartCache] = {}


def shared_start_cache(key: str, slots: int, seed: int) -> StartCache:
    """The process's cache for envs of one configuration (``key``: the env's settings that shape a start), so
    the training envs of one run (a ``DummyVecEnv``'s) fill one cache between them."""
    return _SHARED.setdefault((key, int(slots), int(seed)), StartCache(slots, seed))


def offers_start_cache(env_id: str) -> bool:
    """Whether the env registered as ``env_id`` has a start cache to turn on (its class defines
    ``use_start_cache``), known without building one."""
    from hirl.envs.ids import env_spec
    from hirl.errors import ConfigError

    try:
        creator = gym.envs.registration.load_env_creator(env_spec(env_id).entry_point)  # type: ignore[arg-type]
    except (ConfigError, gym.error.Error, ImportError, AttributeError, ValueError):
        return False
    return callable(getattr(creator, "use_start_cache", None))


def use_start_cache(env: gym.Env, slots: int, seed: int) -> bool:
    """Turn the start cache on for a training env that offers one (``use_start_cache(slots, seed)`` on the
    unwrapped env); True where it did. ``slots`` 0 leaves every reset to its own set-up."""
    fn = getattr(env.unwrapped, "use_start_cache", None)
    if slots <= 0 or fn is None:
        return False
    fn(int(slots), int(seed))
    return True


class SeededStarts:
    """The settled starts of seeded resets, by (env settings, seed, start option), at most ``size`` of them
    (the oldest dropped first), shared by the envs of a process (module docstring)."""

    def __init__(self, size: int = 4096):
        self.size = int(size)
        self.enabled = True
        self._states: dict[Hashable, Any] = {}
        self.restored = 0

    def get(self, key: Hashable) -> Any | None:
        state = self._states.get(key) if self.enabled else None
        if state is not None:
            self.restored += 1
        return state

    def put(self, key: Hashable, state: Any) -> None:
        if not self.enabled:
            return
        if len(self._states) >= self.size:
            self._states.pop(next(iter(self._states)))
        self._states[key] = state

    def clear(self) -> None:
        self._states.clear()
        self.restored = 0


SEEDED_STARTS = SeededStarts()
"""The process's memo of seeded starts (``SEEDED_STARTS.enabled = False``: every seeded reset runs its set-up)."""
