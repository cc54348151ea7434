"""The episode under way, recorded so that a resumed run can rebuild it exactly.

A checkpoint is written between two env steps, with every env partway through an episode. A simulator's
state (MuJoCo's, robosuite's) is not written out: instead :class:`EpisodeRecorder` keeps, for the episode
under way, the random state of every layer of the env as it was just before the episode's reset, the
reset's arguments, and the actions since. A fresh env given that record (:meth:`EpisodeRecorder.replay`)
resets from the same random state and replays the actions: deterministic dynamics bring it to the same
state, bit for bit, and the resumed run continues as the run left alone would have.

What a layer must offer (:func:`rng_state`): an env or wrapper with random state of its own beyond
gymnasium's ``np_random`` (hirl's intention wrapper, the gripper-pusher's robosuite stream) defines
``get_rng_state()`` / ``set_rng_state(state)``, returning and taking JSON-able values. The unwrapped env's
``np_random`` is read where it defines neither. A replay that does not come back to the observation the run
saw (an env with hidden random state) is reported by the caller, which then starts fresh episodes.
"""

from __future__ import annotations

import copy
import json
from typing import Any

import gymnasium as gym
import numpy as np


def _layers(env: gym.Env) -> list[gym.Env]:
    out = [env]
    while isinstance(out[-1], gym.Wrapper):
        out.append(out[-1].env)
    return out


def rng_state(env: gym.Env) -> list[Any]:
    """The random state of every layer of ``env`` that has one, outermost first: ``[layer class, state]``."""
    out: list[Any] = []
    layers = _layers(env)
    for layer in layers:
        get = getattr(type(layer), "get_rng_state", None)  # the layer's own, not one forwarded from inside
        if get is not None:
            out.append([type(layer).__name__, get(layer)])
        elif layer is layers[-1]:
            out.append([type(layer).__name__, layer.np_random.bit_generator.state])
    return out


def set_rng_state(env: gym.Env, state: list[Any]) -> None:
    """Put back a :func:`rng_state` of an env built the same way (``ValueError`` where its layers differ)."""
    layers = _layers(env)
    own = [layer for layer in layers if getattr(type(layer), "get_rng_state", None) is not None
           or layer is layers[-1]]
    if [type(layer).__name__ for layer in own] != [s[0] for s in state]:
        raise ValueError(f"random state of layers {[s[0] for s in state]}, not this env's "
                         f"{[type(layer).__name__ for layer in own]}")
    for layer, (_, st) in zip(own, state, strict=True):
        if getattr(type(layer), "set_rng_state", None) is not None:
            layer.set_rng_state(st)  # type: ignore[attr-defined]
        else:
            layer.np_random.bit_generator.state = st


class EpisodeRecorder(gym.Wrapper):
    """Keeps what rebuilds the episode under way (module docstring); the outermost layer of a training env."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._start: dict[str, Any] | None = None
        self._actions: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        # kept as objects: only a checkpoint's record (episode_record) turns them into JSON
        self._start = {"rng": rng_state(self.env), "reset": {"seed": seed, "options": copy.deepcopy(options)}}
        self._actions = []
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        self._actions.append(np.array(action, copy=True))
        return self.env.step(action)

    def episode_record(self) -> dict[str, Any] | None:
        """The episode under way: its start's random state and reset call, and its actions so far (None before
        the first reset, or where its reset options were not JSON-able)."""
        if self._start is None:
            return None
        try:
            start = {"rng": json.dumps(self._start["rng"]), "reset": json.dumps(self._start["reset"])}
        except (TypeError, ValueError):  # reset options that JSON cannot hold: this episode cannot be replayed
            return None
        shape = self.action_space.shape or ()
        acts = np.stack(self._actions) if self._actions else np.zeros((0, *shape), np.float32)
        return {**start, "actions": acts}

    def replay(self, record: dict[str, Any]) -> np.ndarray | None:
        """Rebuild the episode of ``record`` (an :meth:`episode_record` of an env built the same way) and
        return its last observation: the one the recording env was about to act on (None where the record
        is of an env with other layers)."""
        try:
            set_rng_state(self.env, json.loads(record["rng"]))
        except (ValueError, KeyError, TypeError):
            return None
        call = json.loads(record["reset"])
        obs, _ = self.reset(seed=call["seed"], options=call["options"])
        for a in np.asarray(record["actions"]):
            obs, *_ = self.step(a)
        return obs
