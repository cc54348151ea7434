"""The training loop's guards (hirl.options.callback): non-finite observations, rewards and parameters stop
discovery, naming the part and the env step."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from discover_configs import default_config

from hirl.demos import load_demos
from hirl.envs.pointmass import PointMassEnv
from hirl.errors import NonFiniteError
from hirl.options.trainer import IntentionGAN


def test_non_finite_observation_stops_discovery_with_the_step(tmp_path, pm_demos, pm_estep, monkeypatch):
    orig = PointMassEnv._obs
    calls = {"n": 0}

    def obs(self):
        calls["n"] += 1
        o = orig(self)
        return o * np.nan if calls["n"] > 300 else o

    monkeypatch.setattr(PointMassEnv, "_obs", obs)
    gan = IntentionGAN(config=default_config(pm_estep(tmp_path), pm_demos), demos=load_demos(pm_demos))
    with pytest.raises(NonFiniteError, match=r"PointMass-v0: step\(\) returned a non-finite observation.*at step \d+"):
        gan.learn()


def test_diverged_generator_stops_discovery_naming_the_parameter(tmp_path, pm_demos, pm_estep, monkeypatch):
    from stable_baselines3 import PPO

    orig = PPO.train

    def train(self):
        orig(self)
        next(self.policy.parameters()).data.fill_(float("nan"))

    monkeypatch.setattr(PPO, "train", train)
    gan = IntentionGAN(config=default_config(pm_estep(tmp_path), pm_demos, bc_coef=0.0), demos=load_demos(pm_demos))
    with pytest.raises(NonFiniteError, match=r"generator \(ppo\) parameter .* before env step 512"):
        gan.learn()


def test_non_finite_learned_reward_names_the_part_and_the_step(tmp_path, pm_demos, pm_estep, monkeypatch):
    from hirl.options.networks import IntentionPosterior

    monkeypatch.setattr(IntentionPosterior, "reward", lambda self, s, a, code: torch.full((len(s),), float("nan")))
    gan = IntentionGAN(config=default_config(pm_estep(tmp_path), pm_demos), demos=load_demos(pm_demos))
    with pytest.raises(NonFiniteError, match=r"from the posterior for the rollout that ended at env step 512"):
        gan.learn()
