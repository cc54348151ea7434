"""Rough demonstrations: an expert made to act as a person teleoperating does.

Real demos are rougher than a scripted expert's: the operator pauses, corrects, takes a detour, now and
then pushes the wrong way. :class:`Roughness` says how much of each; :func:`roughen` wraps an expert so that
its demos show it, every draw from the rng the expert was given (the same seed, the same rough demos):

- ``noise``: Gaussian noise on every action, as a share of the action range's half-width, clipped to the
  bounds;
- ``pause`` and ``pause_steps``: at each step, the chance that a pause starts, and its length (uniform in the
  range): the zero action (hold still: hirl's envs take zero as a no-op: no delta, no force, the gripper's
  command unchanged);
- ``epsilon``: the chance, at each step, of a uniformly random action instead of the expert's;
- ``detour`` and ``detour_steps``: the chance that a detour starts, and its length: one random direction
  held at half the range, from which the expert, closed-loop, then comes back.

A demo file records the roughness it was made with (``attrs["roughness"]``); a rough demo that fails its
skill's test is replaced, as any expert episode is (``--keep-failed`` keeps it, marked).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hirl.errors import ConfigError

Expert = Callable[[np.ndarray], np.ndarray]
"""An expert: observation in, action out (hirl.envs.base.Expert)."""


@dataclass(frozen=True)
class Roughness:
    """How rough an expert acts (module docstring); all zero: the expert as it is."""

    noise: float = 0.0
    pause: float = 0.0
    pause_steps: tuple[int, int] = (3, 9)
    epsilon: float = 0.0
    detour: float = 0.0
    detour_steps: tuple[int, int] = (5, 10)

    def __post_init__(self) -> None:
        for name in ("noise", "pause", "epsilon", "detour"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0 and (name == "noise" or v <= 1)):
                limit = ">= 0" if name == "noise" else "in [0, 1]"
                raise ConfigError(f"roughness {name}: must be {limit}, got {v}")
        for name in ("pause_steps", "detour_steps"):
            lo, hi = getattr(self, name)
            if not 1 <= int(lo) <= int(hi):
                raise ConfigError(f"roughness {name}: must be [min, max] with 1 <= min <= max, got {[lo, hi]}")

    @property
    def any(self) -> bool:
        return bool(self.noise or self.pause or self.epsilon or self.detour)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Roughness:
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ConfigError(f"roughness: unknown key(s) {unknown}; the keys are "
                              f"{[f.name for f in dataclasses.fields(cls)]}")
        kw: dict[str, Any] = {}
        for k, v in d.items():
            try:
                kw[k] = (int(v[0]), int(v[1])) if k.endswith("_steps") else float(v)
            except (TypeError, ValueError, IndexError):
                want = "[min, max] steps" if k.endswith("_steps") else "a number"
                raise ConfigError(f"roughness {k}: must be {want}, got {v!r}") from None
        return cls(**kw)


STRESS = Roughness(noise=0.3, pause=0.03, epsilon=0.05, detour=0.02)
"""A stress level, far rougher than a person teleoperating: noise 0.3, a pause of 3-9 steps starting at 3 % of
the steps, 5 % random actions, a detour of 5-10 steps starting at 2 % of the steps. Its demonstrator fails most
of its episodes (on Reacher-2 it passes about 1 in 4), so its kept demos are the lucky few; ``hirl demos
--roughness`` with these values makes them."""

ROUGH = Roughness(noise=0.06, pause=0.006, epsilon=0.01, detour=0.004)
"""``hirl demos --rough``: a fifth of :data:`STRESS` in every part (noise 0.06, a pause of 3-9 steps starting at
0.6 % of the steps, 1 % random actions, a detour of 5-10 steps starting at 0.4 % of the steps): the roughest of
1, 1/2, 1/3, 1/4 and 1/5 of it whose demonstrator still passes most of its episodes (at least 80 % on Reacher-2),
as a person who demonstrates a skill mostly does it."""


def roughen(expert: Expert, rough: Roughness, rng: np.random.Generator, low: np.ndarray, high: np.ndarray) -> Expert:
    """``expert`` acting with ``rough``ness, its draws from ``rng`` (one episode: a fresh one per demo)."""
    if not rough.any:
        return expert
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    mid, half = (high + low) / 2, (high - low) / 2
    state = {"pause": 0, "detour": 0, "direction": np.zeros_like(mid)}

    def act(obs: np.ndarray) -> np.ndarray:
        a = np.asarray(expert(obs), np.float64)
        if state["pause"] == 0 and rough.pause and rng.random() < rough.pause:
            state["pause"] = int(rng.integers(rough.pause_steps[0], rough.pause_steps[1] + 1))
        if state["detour"] == 0 and rough.detour and rng.random() < rough.detour:
            state["detour"] = int(rng.integers(rough.detour_steps[0], rough.detour_steps[1] + 1))
            state["direction"] = mid + 0.5 * half * rng.uniform(-1.0, 1.0, size=mid.shape)
        if state["pause"] > 0:
            state["pause"] -= 1
            a = np.zeros_like(a)
        elif state["detour"] > 0:
            state["detour"] -= 1
            a = state["direction"].copy()
        elif rough.epsilon and rng.random() < rough.epsilon:
            a = rng.uniform(low, high)
        if rough.noise:
            a = a + rough.noise * half * rng.standard_normal(a.shape)
        return np.clip(a, low, high).astype(np.float32)

    return act
