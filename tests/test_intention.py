"""Intention spaces and the per-episode intention wrapper (hirl.options.intention)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from hirl.options.intention import IntentionSpace, IntentionWrapper


def test_intention_space_categorical_and_continuous(rng):
    cat = IntentionSpace(num_intentions=3)
    assert cat.code_dim == 3 and cat.encode(2).tolist() == [0, 0, 1]
    assert len(cat.evaluation_points()) == 3
    with pytest.raises(ValueError, match="out of range"):
        cat.encode(3)
    cont = IntentionSpace(num_intentions=0, continuous_dim=1)
    v = np.stack([cont.sample(rng) for _ in range(2000)])
    assert v.min() >= -1 and v.max() <= 1 and abs(v.mean()) < 0.05
    assert len(cont.evaluation_points()) == 11
    with pytest.raises(ValueError):
        cont.encode(1.5)
    with pytest.raises(ValueError, match="K"):
        IntentionSpace(num_intentions=0)


def test_intention_wrapper_draws_per_episode_and_can_be_fixed():
    env = IntentionWrapper(gym.make("hirl/PointMass-v0"), IntentionSpace(num_intentions=2))
    seen = set()
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        obs, info = env.reset()
        code = obs[-2:]
        np.testing.assert_array_equal(code, info["intention"])
        seen.add(int(code.argmax()))
        for _ in range(3):
            o2, *_ = env.step(np.zeros(2, np.float32))
            np.testing.assert_array_equal(o2[-2:], code)  # constant within the episode
    assert seen == {0, 1}
    obs, _ = env.reset(options={"intention": 1})
    assert obs[-2:].tolist() == [0, 1]
    assert env.observation_space.contains(obs)


def test_label_codes_are_one_hot_or_a_continuous_anchor_per_group():
    labels = np.array([0, 2, 1, 2])
    np.testing.assert_array_equal(IntentionSpace(num_intentions=3).label_codes(labels), np.eye(3)[labels])
    cont = IntentionSpace(num_intentions=0, continuous_dim=2)
    np.testing.assert_allclose(cont.label_codes(labels)[:, 0], [-2 / 3, 2 / 3, 0.0, 2 / 3], atol=1e-7)
    assert cont.label_codes(labels).shape == (4, 2) and cont.label_codes(np.array([1, 0]))[:, 1].tolist() == [0.5, -0.5]
