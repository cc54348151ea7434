"""The generator's pieces: the intention space of a config, the rollout env, the SB3 learner, and the
history a run logs."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from hirl.config import DiscoverSettings
from hirl.envs.episode_record import EpisodeRecorder
from hirl.envs.start_cache import use_start_cache
from hirl.errors import HirlError
from hirl.options.imitation import imitation_env
from hirl.options.intention import IntentionSpace, IntentionWrapper
from hirl.options.policies import policy_class_of, policy_kwargs_of, sb3_policy_kwargs
from hirl.options.reward import RelabelingReplayBuffer


def intention_space_of(config: DiscoverSettings) -> IntentionSpace:
    if config.continuous:
        return IntentionSpace(num_intentions=0, continuous_dim=1)
    return IntentionSpace(num_intentions=config.intentions)


def make_intention_env(env_id: str, env_kwargs: dict[str, Any], space: IntentionSpace, *,
                       start_cache: tuple[int, int] = (0, 0)) -> gym.Env:
    """A training env: the env behind the pure-imitation gate (:mod:`hirl.options.imitation`: no reward, no
    success ending, no ground truth past it), the intention wrapper over it, its start cache on (``(slots,
    seed)``, where the env offers one; :mod:`hirl.envs.start_cache`), its episode under way recorded for a
    checkpoint (:mod:`hirl.envs.episode_record`)."""
    env = imitation_env(env_id, env_kwargs)
    use_start_cache(env, *start_cache)
    return EpisodeRecorder(IntentionWrapper(env, space))


def build_learner(config: DiscoverSettings, venv: VecEnv, tb_dir: str | None, obs_dim: int,
                  space: IntentionSpace | None = None) -> BaseAlgorithm:
    """The SB3 learner of ``config`` (``space``: the run's intentions, default ``intention_space_of(config)``)."""
    pk = policy_kwargs_of(config, obs_dim, space)
    policy_cls = policy_class_of(pk)
    common: dict[str, Any] = {"seed": config.seed, "device": "cpu", "verbose": 0, "tensorboard_log": tb_dir,
                              "policy_kwargs": sb3_policy_kwargs(pk),
                              "gamma": config.gamma,
                              "learning_rate": config.learning_rate}
    if config.generator == "ppo":
        return PPO(policy_cls, venv, n_steps=config.n_steps, batch_size=config.batch_size,
                   n_epochs=config.n_epochs, gae_lambda=config.gae_lambda, ent_coef=config.ent_coef, **common)
    if config.generator == "trpo":
        from sb3_contrib import TRPO

        return TRPO(policy_cls, venv, n_steps=config.n_steps, gae_lambda=config.gae_lambda,
                    batch_size=min(config.batch_size * 4, config.n_steps * config.n_envs), **common)
    if config.generator == "sac":
        return SAC("MlpPolicy", venv, buffer_size=config.buffer_size, batch_size=config.batch_size,
                   learning_starts=config.learning_starts, replay_buffer_class=RelabelingReplayBuffer, **common)
    raise HirlError(f"unknown generator {config.generator!r}")


@dataclass
class TrainingHistory:
    """What training logged, for the report (scoring-only fields are marked)."""

    steps: list[int] = field(default_factory=list)
    disc_accuracy: list[float] = field(default_factory=list)
    posterior_loss: list[float] = field(default_factory=list)
    posterior_accuracy: list[float] = field(default_factory=list)
    noise_std: list[float] = field(default_factory=list)
    reward_disc: list[float] = field(default_factory=list)
    reward_intention: list[float] = field(default_factory=list)
    # scoring only: per finished episode, the intention code and every skill's true return / success
    episode_steps: list[int] = field(default_factory=list)
    episode_code: list[list[float]] = field(default_factory=list)
    episode_returns: list[list[float]] = field(default_factory=list)
    episode_success: list[list[bool]] = field(default_factory=list)

    def to_dict(self) -> dict[str, list[Any]]:
        return {k: list(v) for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainingHistory:
        h = cls()
        for k, v in d.items():
            if hasattr(h, k):
                setattr(h, k, list(v))
        return h
