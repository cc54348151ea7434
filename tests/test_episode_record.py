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
