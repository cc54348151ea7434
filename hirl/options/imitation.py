"""The one door between an environment and discovery's training: pure imitation.

Discovery is imitation. It may learn from the demos' states, actions and episode order, and from the env's
dynamics. It may not learn from the env's reward, from an episode that ends on a success test, from the
ground truth in ``info`` (``skill_rewards``, ``skill_success``, ``is_success``, ...) or from the demos'
hidden labels. Every discovery env stack, whatever the generator, prior or segment mode, is built by
:func:`imitation_env` and so passes through :class:`ImitationGate`, which

- pays the learner 0: the env's reward never goes past it (the learned reward is the only one);
- builds the env with ``terminate_on_success=False`` where its constructor takes that keyword, and stops the
  run with a :class:`PureImitationError` where an episode still ends on a step whose ``skill_success`` holds
  (an end of episode from a success test would teach the learner the test);
- hands up an empty ``info`` at every reset and step, so no layer above it (the intention wrapper, the
  episode recorder, SB3, hirl's callback) can read the ground truth;
- keeps the ground truth for *scoring only* in its score channel: :meth:`ImitationGate.finished_episode`
  returns the last finished episode's per-skill returns and success, which the training monitor reads
  through ``VecEnv.env_method`` and writes to the run's history (figures, the tensorboard's ``score/``);
  nothing that trains reads it.

The labels side is :meth:`hirl.demos.DemoSet.unlabelled`: the trainer is handed the demos without their hidden
labels. ``tests/test_pure_imitation.py`` checks both black-box: the same seeded run on a loud env, on an env
without ground truth and on demos whose labels are deleted or permuted trains bit-identical weights.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from hirl.errors import HirlError, NonFiniteError

SCORE_KEYS = ("skill_rewards", "skill_success")
"""The ground-truth keys of a step's ``info`` that the score channel keeps (hirl.envs.base)."""


class PureImitationError(HirlError):
    """Something an env gave discovery would teach it more than imitation (a reward, a success ending)."""


@dataclass
class EpisodeScore:
    """The ground truth of one episode, for scoring only: every skill's return and its success at the end."""

    steps: int = 0
    returns: np.ndarray | None = None
    success: np.ndarray | None = None

    def add(self, info: dict[str, Any]) -> None:
        self.steps += 1
        if "skill_rewards" in info:
            r = np.asarray(info["skill_rewards"], np.float64)
            self.returns = r.copy() if self.returns is None else self.returns + r
        if "skill_success" in info:
            self.success = np.asarray(info["skill_success"], bool).copy()


def _takes_keyword(env_id: str, name: str) -> bool:
    """Whether ``env_id``'s entry point names keyword ``name`` in its signature (``**kwargs`` is not enough: a
    MuJoCo env hands those on to its base class, which refuses them)."""
    from gymnasium.envs.registration import load_env_creator

    from hirl.envs.ids import env_spec

    entry = env_spec(env_id).entry_point
    creator = load_env_creator(entry) if isinstance(entry, str) else entry
    try:
        params = inspect.signature(creator).parameters  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False
    return name in params


def imitation_kwargs(env_id: str, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """``env_kwargs`` with ``terminate_on_success=False`` where ``env_id`` takes that keyword."""
    kw = dict(env_kwargs)
    if "terminate_on_success" in kw or _takes_keyword(env_id, "terminate_on_success"):
        kw["terminate_on_success"] = False
    return kw


class EnvFailure(HirlError):
    """The env itself failed: it raised, or returned an observation of the wrong shape or a NaN."""


class NonFiniteObservation(EnvFailure, NonFiniteError):
    """The env returned a NaN or inf in an observation."""


class ImitationGate(gym.Wrapper):
    """Pays 0, passes an empty ``info``, refuses an end of episode on a success test; keeps the ground truth
    in a scoring-only channel (module docstring). The innermost hirl layer of every discovery env; an env that
    raises, or returns a NaN or an observation of the wrong shape, is an :class:`EnvFailure` naming the env,
    the call and the step (the run's last checkpoint stays as it was: ``--resume`` once the env is fixed)."""

    def __init__(self, env: gym.Env, name: str | None = None):
        """``name``: the env's id as the user gave it (default: its spec's id, or its class's name)."""
        super().__init__(env)
        self._running = EpisodeScore()
        self._finished: EpisodeScore | None = None
        spec = getattr(env, "spec", None)
        self.env_name = name or (spec.id if spec is not None else type(env.unwrapped).__name__)

    def _call(self, call: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        where = "at a reset" if call == "reset" else f"at step {self._running.steps + 1} of an episode"
        try:
            out = fn(*args, **kwargs)
        except HirlError:
            raise
        except Exception as exc:
            raise EnvFailure(f"--env {self.env_name}: {call}() raised {type(exc).__name__} {where}: {exc}") from exc
        obs = np.asarray(out[0])
        shape = self.observation_space.shape
        if obs.shape != shape:
            raise EnvFailure(f"--env {self.env_name}: {call}() returned an observation of shape {obs.shape} {where}; "
                             f"its observation space has shape {shape}")
        if not np.isfinite(obs).all():
            raise NonFiniteObservation(f"--env {self.env_name}: {call}() returned a non-finite observation "
                                       f"(NaN or inf) {where}")
        return out

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, _ = self._call("reset", self.env.reset, seed=seed, options=options)
        self._running = EpisodeScore()
        return obs, {}

    def step(self, action):
        obs, _, terminated, truncated, info = self._call("step", self.env.step, action)
        self._running.add(info)
        if terminated and "skill_success" in info and bool(np.any(info["skill_success"])):
            name = self.env_name
            names = getattr(self.env.unwrapped, "skill_names", None)
            held = [str(names[k]) if names is not None and k < len(names) else str(k)
                    for k in np.flatnonzero(info["skill_success"])]
            raise PureImitationError(
                f"--env {name}: an episode ended (terminated) on a step where the success test of {', '.join(held)} "
                "holds; discovery may not learn from a success test: end episodes on the dynamics only (a fall), or "
                "take a `terminate_on_success` keyword, which discovery sets to False (docs/envs.md)")
        if terminated or truncated:
            self._finished, self._running = self._running, EpisodeScore()
        return obs, 0.0, terminated, truncated, {}

    def finished_episode(self) -> EpisodeScore | None:
        """Scoring only: the ground truth of the last episode that ended (None before the first)."""
        return self._finished


def imitation_env(env_id: str, env_kwargs: dict[str, Any]) -> gym.Env:
    """The env discovery trains on: ``env_id`` built with :func:`imitation_kwargs`, inside an
    :class:`ImitationGate`."""
    from hirl.envs import make_env

    return ImitationGate(make_env(env_id, **imitation_kwargs(env_id, env_kwargs)), name=env_id)
