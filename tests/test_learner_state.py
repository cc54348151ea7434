"""hirl.learner_state: an SB3 learner's state round-trips through a checkpoint-safe dict (and the layout
experts' checkpoints had before is still read)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from hirl.errors import CheckpointError
from hirl.learner_state import REPLAY_FIELDS, learner_state, restore_learner_state


def _quiet(model):
    """No logger output (SB3's default logger would make an empty folder in the temp directory per learn())."""
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model

def _venv():
    return DummyVecEnv([lambda: gym.make("hirl/PointMass-v0")])


def _sac(seed=0):
    return _quiet(SAC("MlpPolicy", _venv(), learning_starts=50, buffer_size=1000, seed=seed, device="cpu", verbose=0))


def test_sac_state_round_trips_with_its_replay_buffer():
    a = _sac()
    a.learn(300)
    state = learner_state(a)
    assert all(isinstance(state["replay"][k], torch.Tensor) for k in REPLAY_FIELDS)
    b = _sac(seed=1)
    restore_learner_state(b, state, "ck.pt", venv=b.env, seed=7)
    assert b.num_timesteps == a.num_timesteps == 300 and b._n_updates == a._n_updates > 0
    for (name, p), q in zip(a.policy.state_dict().items(), b.policy.state_dict().values(), strict=True):
        assert torch.equal(p, q), name
    n = a.replay_buffer.pos
    assert b.replay_buffer.pos == n
    assert np.array_equal(b.replay_buffer.observations[:n], a.replay_buffer.observations[:n])
    # without the buffer (a shipped copy): the counters and weights only
    assert "replay" not in learner_state(a, replay=False)


def test_the_older_layout_and_a_buffer_too_big_are_handled():
    a = _sac()
    a.learn(120)
    state = learner_state(a)
    replay = state.pop("replay")
    old = {**state, "replay": {k: replay[k] for k in REPLAY_FIELDS}, "replay_pos": replay["pos"],
           "replay_full": replay["full"]}  # experts' checkpoints before: the position beside the buffer
    b = _sac(seed=1)
    restore_learner_state(b, old, "old.ckpt", venv=b.env, seed=0)
    assert b.replay_buffer.pos == a.replay_buffer.pos
    small = SAC("MlpPolicy", _venv(), buffer_size=50, device="cpu", verbose=0)
    with pytest.raises(CheckpointError, match="exceeds buffer_size"):
        restore_learner_state(small, {**state, "replay": replay}, "big.ckpt", venv=small.env, seed=0)


def test_ppo_state_has_no_buffer_and_restores_its_counters():
    a = _quiet(PPO("MlpPolicy", _venv(), n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu", verbose=0))
    a.learn(128)
    state = learner_state(a)
    assert "replay" not in state
    b = _quiet(PPO("MlpPolicy", _venv(), n_steps=64, batch_size=32, n_epochs=1, seed=1, device="cpu", verbose=0))
    restore_learner_state(b, state, "ck.pt", venv=b.env, seed=3)
    assert b.num_timesteps == 128 and b._n_updates == a._n_updates
    assert b._last_obs is not None and b._last_episode_starts.all()
