"""Rebuilding the episode under way from its record (hirl.envs.episode_record): a fresh env replays it to the
same state, bit for bit, and then goes on as the recording env does, across the next resets too."""

from __future__ import annotations

import numpy as np
import pytest
from test_envs import CASES, LOCOMOTION

from hirl.config import DiscoverSettings
from hirl.envs.episode_record import EpisodeRecorder, rng_state, set_rng_state
from hirl.options.intention import IntentionSpace
from hirl.options.learners import make_intention_env


def _training_env(env_id: str, kw: dict) -> EpisodeRecorder:
    cache = (DiscoverSettings().start_cache, 0)  # as a run's training envs have it
    env = make_intention_env(env_id, kw, IntentionSpace(num_intentions=3), start_cache=cache)
    assert isinstance(env, EpisodeRecorder)
    return env


def _steps(env, actions):
    out = []
    for a in actions:
        obs, rew, term, trunc, _ = env.step(a)
        out.append((obs, rew, term, trunc))
        if term or trunc:
            obs, _ = env.reset()
            out.append((obs, 0.0, False, False))
    return out


@pytest.mark.parametrize(("env_id", "kw"), CASES[:1] + CASES[4:5] + CASES[-1:] + LOCOMOTION)
def test_a_fresh_env_replays_the_episode_under_way_and_goes_on_the_same(env_id, kw):
    rng = np.random.default_rng(0)
    a = _training_env(env_id, kw)
    first = int({"hirl/GripperPusher-v0": 100, "hirl/MultiReacher-v0": 70}.get(env_id, 130))  # into episode 2+
    acts = rng.uniform(a.action_space.low, a.action_space.high, (first + 150, *a.action_space.shape)).astype(np.float32)
    a.reset(seed=5)
    before = _steps(a, acts[:first])
    record = a.episode_record()
    assert record is not None and len(record["actions"]) > 0
    b = _training_env(env_id, kw)
    b.reset(seed=99)  # a history of its own first: the replay must not depend on it
    _steps(b, acts[:17])
    np.testing.assert_array_equal(b.replay(record), before[-1][0])
    after_a, after_b = _steps(a, acts[first:]), _steps(b, acts[first:])
    assert sum(t or u for _, _, t, u in after_a) >= 1  # the test crossed a reset
    for x, y in zip(after_a, after_b, strict=True):
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:] == y[1:]
    a.close()
    b.close()


def test_random_state_of_another_stack_is_refused():
    a = _training_env("hirl/PointMass-v0", {})
    a.reset(seed=0)
    state = rng_state(a)
    assert [s[0] for s in state] == ["IntentionWrapper", "PointMassEnv"]
    with pytest.raises(ValueError, match="layers"):
        set_rng_state(a.env.env, state)  # the bare env, without the intention wrapper
    assert EpisodeRecorder(a.env.env).replay(a.episode_record()) is None


def test_an_env_with_random_state_it_does_not_report_restarts_its_episodes_with_a_warning(tmp_path):
    """A layer drawing from a stream of its own, not reported by ``get_rng_state``, replays elsewhere: the resume
    sees it (the observations differ from those saved), says so, and starts fresh episodes."""
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv

    from hirl.envs import make_env
    from hirl.learner_state import learner_state, restore_learner_state

    class HiddenNoise(gym.ObservationWrapper):
        def __init__(self, env):
            super().__init__(env)
            self.noise = np.random.default_rng()  # unseeded, and not reported

        def observation(self, obs):
            return (obs + self.noise.normal(0, 1e-3, obs.shape)).astype(np.float32)

    def run(wrap):
        venv = DummyVecEnv([lambda: EpisodeRecorder(wrap(make_env("hirl/PointMass-v0")))] * 2)
        venv.seed(0)
        model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, seed=0, device="cpu")
        model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default makes a temp folder per learn()
        return model

    for wrap, replays in ((lambda e: e, True), (HiddenNoise, False)):
        a = run(wrap)
        a.learn(96)
        state = learner_state(a)
        assert state["episodes"]["records"][0]["actions"].shape[0] > 0
        b = run(wrap)
        if replays:
            assert restore_learner_state(b, state, "ck", venv=b.get_env(), seed=7)
            np.testing.assert_array_equal(b._last_obs, a._last_obs)
        else:
            with pytest.warns(UserWarning, match="ck: the envs did not replay"):
                assert not restore_learner_state(b, state, "ck", venv=b.get_env(), seed=7)
