"""A trained expert's policy as the envs use it: the file format :mod:`hirl.experts` writes (an SB3 SAC
actor's weights and the spaces it was trained on), read here so that envs with trained experts (the
walker's, the humanoid's) need nothing from the training layer."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
from stable_baselines3.sac.policies import SACPolicy

from hirl.checkpoint import load_checkpoint
from hirl.errors import CheckpointError
from hirl.spaces import space_str, spaces_match

EXPERT_KIND = "hirl-expert"
"""The checkpoint kind of an expert's policy file (``<skill>.pt``)."""


def load_expert(path: str | Path, observation_space: gym.Space, action_space: gym.Space) -> SACPolicy:
    """The expert policy in ``path`` (made by :func:`train_expert`), refused if its spaces differ."""
    ck = load_checkpoint(path, kind=EXPERT_KIND)
    meta = json.loads(ck["meta"])
    for what, mine, theirs in (("observation", meta["observation_space"], observation_space),
                               ("action", meta["action_space"], action_space)):
        if not spaces_match(mine, theirs):
            raise CheckpointError(f"{path}: expert trained with {what} space {space_str(mine)}, this env has "
                                  f"{theirs}; train experts for this env")
    assert isinstance(observation_space, gym.spaces.Box) and isinstance(action_space, gym.spaces.Box)
    policy = SACPolicy(observation_space, action_space, lambda _: 0.0, net_arch=meta["net_arch"])
    try:
        policy.actor.load_state_dict(ck["actor"])
    except (RuntimeError, KeyError) as exc:
        raise CheckpointError(f"{path}: actor weights do not fit ({exc})") from None
    policy.set_training_mode(False)
    return policy


__all__ = ["EXPERT_KIND", "load_expert"]
