"""Latent intentions: their distribution p(i) and the wrapper that feeds i to the policy.

The intention is appended to the observation the *policy* sees (``[s, code(i)]``, ``code`` = one-hot for
categorical, the value itself for continuous). The discriminator and the posterior take ``s`` only, by
slicing the first ``obs_dim`` entries. Without a prior (the paper's configuration) it is drawn once per
episode from the uniform p(i); with a state-dependent prior g(i|s) (:mod:`hirl.options.prior`) it is drawn
from g(.|s_0) at a reset and again wherever the running one ends (g(i|s) < ``termination``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

PriorCallable = Callable[[np.ndarray], np.ndarray]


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

    def label_codes(self, labels: np.ndarray) -> np.ndarray:
        """The codes of a labelling of the demo pairs into groups 0..G-1 (the whole labelling: G is its largest
        label plus one): one-hot for categorical intentions (G <= K); for a continuous one, G anchors evenly
        inside [-1, 1], the middles of G equal parts (2 groups: -0.5 and 0.5), the same on every dimension."""
        labels = np.asarray(labels, dtype=np.int64)
        if self.categorical:
            return np.eye(self.num_intentions, dtype=np.float32)[labels]
        groups = int(labels.max()) + 1 if len(labels) else 1
        anchors = (-1.0 + (2.0 * np.arange(groups) + 1.0) / groups).astype(np.float32)
        return np.repeat(anchors[labels][:, None], self.continuous_dim, axis=1)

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
    """Draws the intention, appends its code to the observation.

    ``prior=None``: i ~ p(i) (uniform) at each reset, kept for the episode. ``prior=g`` (categorical only; a
    function from a state to K probabilities): i ~ g(.|s_0) at a reset; after each step, if g(i|s) <
    ``termination`` the option has left its region and the next i ~ g(.|s) (``info["intention_switched"]``).
    ``explore``: with a prior, the share of episodes whose intention is drawn uniformly instead and kept to the
    end (``info["off_prior"]`` on their steps): each option also acts where it would not be chosen.
    ``reset(options={"intention": i})`` fixes the intention for that episode, with no termination -- that is
    how options are executed and evaluated.
    """

    def __init__(self, env: gym.Env, space: IntentionSpace, *, prior: PriorCallable | None = None,
                 termination: float = 0.1, explore: float = 0.0):
        super().__init__(env)
        box = env.observation_space
        if not isinstance(box, gym.spaces.Box) or len(box.shape) != 1:
            raise TypeError(f"IntentionWrapper needs a flat Box observation space, got {box}")
        if prior is not None and not space.categorical:
            raise ValueError("a state-dependent intention prior needs categorical intentions")
        self.space = space
        self.obs_dim = int(box.shape[0])
        self.observation_space = space.augment(box)  # type: ignore[assignment]
        self._rng = np.random.default_rng()
        self.code = space.sample(self._rng)
        self.prior, self.termination, self.explore = prior, float(termination), float(explore)
        self._fixed = False
        self._off_prior = False
        self.intention = int(self.code.argmax()) if space.categorical else -1

    def set_prior(self, prior: PriorCallable | None, termination: float | None = None,
                  explore: float | None = None) -> None:
        """Replace g (used by training after its E-step and when a checkpoint is loaded)."""
        self.prior = prior
        if termination is not None:
            self.termination = float(termination)
        if explore is not None:
            self.explore = float(explore)

    def _draw(self, obs: np.ndarray) -> np.ndarray:
        if self.prior is None:
            return self.space.sample(self._rng)
        p = np.asarray(self.prior(obs), np.float64)
        k = int(self._rng.choice(self.space.num_intentions, p=p / p.sum()))
        self.intention = k
        return self.space.encode(k)

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, self.code.astype(obs.dtype)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x1D7]))
        options = dict(options or {})
        fixed = options.pop("intention", None)
        obs, info = self.env.reset(seed=seed, options=options or None)
        self._fixed = fixed is not None
        self._off_prior = (self.prior is not None and not self._fixed and self.explore > 0
                           and bool(self._rng.random() < self.explore))
        if self._off_prior:
            self.code = self.space.sample(self._rng)
        else:
            self.code = self._draw(obs) if fixed is None else self.space.encode(fixed)
        if self.space.categorical:
            self.intention = int(self.code.argmax())
        info["intention"] = self.code.copy()
        return self._obs(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._off_prior:
            info["off_prior"] = True
        elif self.prior is not None and not self._fixed and not (terminated or truncated):
            if float(self.prior(obs)[self.intention]) < self.termination:
                self.code = self._draw(obs)
                info["intention_switched"] = True
        return self._obs(obs), reward, terminated, truncated, info

    def get_rng_state(self) -> dict[str, Any]:
        return dict(self._rng.bit_generator.state)

    def set_rng_state(self, state: dict[str, Any]) -> None:
        self._rng.bit_generator.state = state
