"""An SB3 learner's training state in checkpoint-safe form (tensors and plain numbers), written and read in
one place for every hirl run that checkpoints a learner: discover, compose, experts.

SB3's own ``save``/``load`` and ``save_replay_buffer`` pickle their payload, which hirl never loads (a
checkpoint is read with ``torch.load(weights_only=True)``); so the pieces a resume needs are taken here:
the networks and optimizers (``get_parameters``), SAC's entropy coefficient (not among them), the step and
update counters, an off-policy learner's replay buffer, and the episodes under way: each env's record
(:mod:`hirl.envs.episode_record`) and the observations the learner was about to act on. A resumed learner
replays those episodes and goes on from the same observations, as the run left alone would have; where an env
does not replay to them (or keeps no record), it starts fresh episodes, seeded from the checkpoint's step.
"""

from __future__ import annotations

import os
import warnings
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from hirl.checkpoint import global_rng_state, set_global_rng_state, set_learner_parameters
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
    ent = getattr(learner, "log_ent_coef", None)
    if isinstance(ent, torch.Tensor):
        state["log_ent_coef"] = ent.detach().clone()
    rb = getattr(learner, "replay_buffer", None)
    if replay and rb is not None:
        size = rb.buffer_size if rb.full else rb.pos
        state["replay"] = {**{k: torch.from_numpy(getattr(rb, k)[:size].copy()) for k in REPLAY_FIELDS},
                           "pos": int(rb.pos), "full": bool(rb.full)}
    episodes = _episodes_under_way(learner)
    if episodes is not None:
        state["episodes"] = episodes
    return state


def _episodes_under_way(learner: BaseAlgorithm) -> dict[str, Any] | None:
    venv, obs = learner.get_env(), learner._last_obs
    if venv is None or not isinstance(obs, np.ndarray) or not venv.has_attr("episode_record"):
        return None
    records = venv.env_method("episode_record")
    if any(r is None for r in records):
        return None
    starts = learner._last_episode_starts
    return {"records": [{**r, "actions": torch.from_numpy(np.ascontiguousarray(r["actions"]))} for r in records],
            "last_obs": torch.from_numpy(obs.copy()),
            "episode_starts": torch.from_numpy(np.asarray(starts, dtype=bool).copy())}


def replay_episodes(venv: VecEnv, episodes: dict[str, Any]) -> np.ndarray | None:
    """Rebuild the episodes of a :func:`learner_state`'s ``episodes`` on ``venv`` (the global random states left
    as they were); their observations where every env comes back to the one saved, else None."""
    records, last = episodes["records"], episodes["last_obs"].numpy()
    if len(records) != venv.num_envs or not venv.has_attr("replay"):
        return None
    saved = global_rng_state()  # an env may draw from them while it replays; the run's own draws come after
    try:
        for i, rec in enumerate(records):
            obs = venv.env_method("replay", {**rec, "actions": rec["actions"].numpy()}, indices=[i])[0]
            if obs is None or not np.array_equal(np.asarray(obs).astype(last.dtype), last[i]):
                return None
    finally:
        set_global_rng_state(saved)
    return last.copy()


def restore_learner_state(learner: BaseAlgorithm, ck: dict[str, Any], path: str | os.PathLike[str], *,
                          venv: VecEnv, seed: int, parameters: bool = True) -> bool:
    """Put a :func:`learner_state` (the keys of checkpoint ``ck``, read from ``path``) back into ``learner``:
    the parameters (unless ``parameters=False``: the caller set them), the counters and the replay buffer;
    then the episodes under way replayed on ``venv`` (True), or, where they cannot be, new episodes seeded
    ``seed`` (False; callers pass their run's seed plus its step count).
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
    ent = getattr(learner, "log_ent_coef", None)
    if isinstance(ent, torch.Tensor) and "log_ent_coef" in ck:
        with torch.no_grad():
            ent.copy_(ck["log_ent_coef"])
    episodes = ck.get("episodes")
    obs = replay_episodes(venv, episodes) if episodes is not None else None
    if obs is not None and episodes is not None:
        learner._last_obs = obs
        learner._last_episode_starts = episodes["episode_starts"].numpy().copy()
        return True
    if episodes is not None:
        warnings.warn(f"{path}: the envs did not replay the episodes under way to the observations saved (a run "
                      "that stopped mid-rollout, as compose does at its env-step budget, or an env with random "
                      "state it does not report: see hirl.envs.episode_record); they start fresh episodes, so the "
                      "run goes on as another draw of itself", stacklevel=2)
    venv.seed(seed)
    learner._last_obs = venv.reset()  # type: ignore[assignment]
    learner._last_episode_starts = np.ones(venv.num_envs, dtype=bool)
    return False
