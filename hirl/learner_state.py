"""An SB3 learner's training state in checkpoint-safe form (tensors and plain numbers), written and read in
one place for every hirl run that checkpoints a learner: discover, compose, experts.

SB3's own ``save``/``load`` and ``save_replay_buffer`` pickle their payload, which hirl never loads (a
checkpoint is read with ``torch.load(weights_only=True)``); so the pieces a resume needs are taken here:
the networks and optimizers (``get_parameters``), the step and update counters, and an off-policy learner's
replay buffer. A resumed learner starts fresh episodes, seeded from the checkpoint's step.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from hirl.checkpoint import set_learner_parameters
from hirl.errors import CheckpointError

REPLAY_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def learner_state(learner: BaseAlgorithm, *, replay: bool = True) -> dict[str, Any]:
    """``{"learner": parameters, "num_timesteps", "n_updates", "episode_num"[, "replay"]}``; the replay
    buffer's filled rows (and its position) where the learner has one and ``replay``."""
    state: dict[str, Any] = {
        "learner": learner.get_parameters(),
        "num_timesteps": int(learner.num_timesteps),
        "n_updates": int(getattr(learner, "_n_updates", 0)),
        "episode_num": int(getattr(learner, "_episode_num", 0)),
    }
    rb = getattr(learner, "replay_buffer", None)
    if replay and rb is not None:
        size = rb.buffer_size if rb.full else rb.pos
        state["replay"] = {**{k: torch.from_numpy(getattr(rb, k)[:size].copy()) for k in REPLAY_FIELDS},
                           "pos": int(rb.pos), "full": bool(rb.full)}
    return state


def restore_learner_state(learner: BaseAlgorithm, ck: dict[str, Any], path: str | os.PathLike[str], *,
                          venv: VecEnv, seed: int, parameters: bool = True) -> None:
    """Put a :func:`learner_state` (the keys of checkpoint ``ck``, read from ``path``) back into ``learner``:
    the parameters (unless ``parameters=False``: the caller set them), the counters and the replay buffer;
    then new episodes on ``venv``, seeded ``seed`` (callers pass their run's seed plus its step count).
    Reads the layout experts' checkpoints had before (replay position beside the buffer) too."""
    if parameters:
        set_learner_parameters(learner, ck["learner"], path)
    learner.num_timesteps = int(ck["num_timesteps"])
    if hasattr(learner, "_n_updates"):
        learner._n_updates = int(ck["n_updates"])
    learner._episode_num = int(ck.get("episode_num", 0))
    rb = getattr(learner, "replay_buffer", None)
    replay = ck.get("replay")
    if rb is not None and replay:
        n = len(replay["observations"])
        if n > rb.buffer_size:
            raise CheckpointError(f"{path}: replay buffer of {n} rows exceeds buffer_size {rb.buffer_size}")
        for key in REPLAY_FIELDS:
            getattr(rb, key)[:n] = replay[key].numpy()
        pos, full = (replay["pos"], replay["full"]) if "pos" in replay else (ck["replay_pos"], ck["replay_full"])
        rb.pos, rb.full = int(pos), bool(full)
    venv.seed(seed)
    learner._last_obs = venv.reset()  # type: ignore[assignment]
    learner._last_episode_starts = np.ones(venv.num_envs, dtype=bool)
