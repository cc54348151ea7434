"""JSON descriptions of gymnasium spaces, so files can say what env they were made for."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


def describe_space(space: gym.Space) -> dict[str, Any]:
    """A JSON-able description of a Box or Discrete space."""
    if isinstance(space, gym.spaces.Box):
        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": str(space.dtype),
            "low": np.asarray(space.low, dtype=np.float64).ravel().tolist(),
            "high": np.asarray(space.high, dtype=np.float64).ravel().tolist(),
        }
    if isinstance(space, gym.spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    raise TypeError(f"hirl supports Box and Discrete spaces, got {space!r}")


def space_from_description(desc: dict[str, Any]) -> gym.spaces.Box:
    """The Box space that :func:`describe_space` described (``None`` bounds read as NaN)."""
    shape = tuple(desc["shape"])
    low = np.array([np.nan if v is None else v for v in desc["low"]], dtype=np.float64).reshape(shape)
    high = np.array([np.nan if v is None else v for v in desc["high"]], dtype=np.float64).reshape(shape)
    return gym.spaces.Box(low.astype(desc["dtype"]), high.astype(desc["dtype"]), dtype=np.dtype(desc["dtype"]))


def spaces_match(desc: dict[str, Any], space: gym.Space) -> bool:
    """Whether ``space`` has the type, shape and bounds described by ``desc``."""
    other = describe_space(space)
    if desc.get("type") != other["type"]:
        return False
    if other["type"] == "Discrete":
        return int(desc.get("n", -1)) == other["n"]
    if list(desc.get("shape", [])) != other["shape"]:
        return False
    return bool(
        np.allclose(_nan_inf(desc.get("low", [])), _nan_inf(other["low"]), equal_nan=True)
        and np.allclose(_nan_inf(desc.get("high", [])), _nan_inf(other["high"]), equal_nan=True)
    )


def _nan_inf(values: list[Any]) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)


def space_str(desc: dict[str, Any]) -> str:
    if desc.get("type") == "Discrete":
        return f"Discrete({desc.get('n')})"
    low, high = _nan_inf(desc.get("low", [])), _nan_inf(desc.get("high", []))
    lo = f"{low.min():g}" if low.size else "?"
    hi = f"{high.max():g}" if high.size else "?"
    return f"Box({lo}, {hi}, shape={tuple(desc.get('shape', []))})"
