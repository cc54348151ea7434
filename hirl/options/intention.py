"""Latent intentions: their distribution p(i) and the wrapper that feeds i to the policy.

The intention is drawn once per episode and appended to the observation the *policy* sees
(``[s, code(i)]``, ``code`` = one-hot for categorical, the value itself for continuous). The
discriminator and the posterior take ``s`` only, by slicing the first ``obs_dim`` entries.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np


@dataclass(frozen=True)
class IntentionSpace:
    """Categorical over ``num_intentions`` values, or continuous uniform on ``[-1, 1]^continuous_dim``."""

    num_intentions: int = 2
    continuous_dim: int = 0

    def __post_init__(self) -> None:
        if self.continuous_dim < 0:
            raise ValueError(f"continuous_dim must be >= 0, got {self.continuous_dim}")
        if self.continuous_dim == 0 and self.num_intentions < 1:
            raise ValueError(f"num_intentions (K) must be >= 1, got {self.num_intentions}")

    @property
    def categorical(self) -> bool:
        return self.continuous_dim == 0

    @property
    def code_dim(self) -> int:
        return self.num_intentions if self.categorical else self.continuous_dim

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """A code drawn from p(i)."""
        if self.categorical:
            return self.encode(int(rng.integers(self.num_intentions)))
        return rng.uniform(-1.0, 1.0, size=self.continuous_dim).astype(np.float32)

    def encode(self, intention: int | float | np.ndarray) -> np.ndarray:
        """The code the policy sees for an intention index (categorical) or value(s) (continuous)."""
        if self.categorical:
            k = int(np.asarray(intention).item())
            if not 0 <= k < self.num_intentions:
                raise ValueError(f"intention {k} out of range 0..{self.num_intentions - 1}")
            code = np.zeros(self.num_intentions, np.float32)
            code[k] = 1.0
            return code
        v = np.asarray(intention, dtype=np.float32).reshape(-1)
        if v.size == 1 and self.continuous_dim > 1:
            v = np.full(self.continuous_dim, float(v[0]), np.float32)
        if v.shape != (self.continuous_dim,) or np.any(np.abs(v) > 1.0 + 1e-6):
            raise ValueError(f"continuous intention must be {self.continuous_dim} values in [-1, 1], got {v}")
        return v

    def evaluation_points(self, per_dim: int = 11) -> list[np.ndarray]:
        """Intentions to evaluate: every category, or a grid over [-1, 1] (0.2 apart for 11)."""
        if self.categorical:
            return [self.encode(k) for k in range(self.num_intentions)]
        axes = [np.linspace(-1.0, 1.0, per_dim)] * self.continuous_dim
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, self.continuous_dim)
        return [g.astype(np.float32) for g in grid]

    def augment(self, box: gym.spaces.Box) -> gym.spaces.Box:
        """The policy's observation space: ``box`` followed by the code's bounds."""
        lo = 0.0 if self.categorical else -1.0
        low = np.concatenate([box.low, np.full(self.code_dim, lo)]).astype(box.dtype)
        high = np.concatenate([box.high, np.ones(self.code_dim)]).astype(box.dtype)
        return gym.spaces.Box(low, high, dtype=box.dtype)  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, int]:
        return {"num_intentions": self.num_intentions, "continuous_dim": self.continuous_dim}


class IntentionWrapper(gym.Wrapper):
    """Draws i ~ p(i) at each reset and appends its code to the observation.

    ``reset(options={"intention": i})`` fixes the intention for that episode (an index for
    categorical, values for continuous) -- that is how options are executed and evaluated.
    """

    def __init__(self, env: gym.Env, space: IntentionSpace):
        super().__init__(env)
        box = env.observation_space
        if not isinstance(box, gym.spaces.Box) or len(box.shape) != 1:
            raise TypeError(f"IntentionWrapper needs a flat Box observation space, got {box}")
        self.space = space
        self.obs_dim = int(box.shape[0])
        self.observation_space = space.augment(box)  # type: ignore[assignment]
        self._rng = np.random.default_rng()
        self.code = space.sample(self._rng)

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, self.code.astype(obs.dtype)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x1D7]))
        options = dict(options or {})
        fixed = options.pop("intention", None)
        obs, info = self.env.reset(seed=seed, options=options or None)
        self.code = self.space.sample(self._rng) if fixed is None else self.space.encode(fixed)
        info["intention"] = self.code.copy()
        return self._obs(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._obs(obs), reward, terminated, truncated, info

    def get_rng_state(self) -> dict[str, Any]:
        return dict(self._rng.bit_generator.state)

    def set_rng_state(self, state: dict[str, Any]) -> None:
        self._rng.bit_generator.state = state
