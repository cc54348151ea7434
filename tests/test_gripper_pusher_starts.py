"""The gripper-pusher's resets (hirl.envs.gripper_pusher_starts): the start modes, seeded resets, settled starts
restored exactly, and the training envs' start cache."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("robosuite")

from gripper_actions import scripted

from hirl.envs.gripper_pusher_gym import GripperPusherEnv


def _rollout(env: GripperPusherEnv, actions: np.ndarray) -> np.ndarray:
    return np.stack([env.step(a.astype(np.float32))[0] for a in actions])


def test_reset_seed_reseeds_placement_goal_and_arm():
    env = GripperPusherEnv()
    a, _ = env.reset(seed=5)
    env.reset(seed=6)
    b, _ = env.reset(seed=5)
    c, _ = env.reset(seed=6)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[8:11], c[8:11])  # block
    assert not np.allclose(a[14:16], c[14:16])  # goal
    assert not np.allclose(a[0:3], c[0:3])  # hand start
    # a fresh env with the same seed: the same episode (robosuite's own GymWrapper gives neither)
    other = GripperPusherEnv()
    np.testing.assert_array_equal(other.reset(seed=5)[0], a)


def test_start_modes():
    env = GripperPusherEnv()
    _, info = env.reset(seed=0, options={"start": "table"})
    e = env.sim_env
    assert info["start"] == "table" and not e.grasping()
    assert abs(e.block_position[2] - (e.table_height + e.block_half)) < 0.005
    _, info = env.reset(seed=0, options={"start": "in_hand"})
    assert info["start"] == "in_hand" and e.lifted_grasp()
    for _ in range(10):  # the closed gripper keeps it
        env.step(np.array([0.3, 0, 0, 1], np.float32))
    assert e.grasped()
    starts = {env.reset(seed=s)[1]["start"] for s in range(12)}
    assert starts == {"table", "in_hand"}  # "mixed" is the default
    with pytest.raises(ValueError, match="start"):
        env.reset(options={"start": "floor"})


def test_in_hand_start_height_is_a_setting():
    env = GripperPusherEnv(carry_height=(0.015, 0.02), carry_steps=30)
    e = env.sim_env
    for seed in range(3):
        env.reset(seed=seed, options={"start": "in_hand"})
        lift = e.block_position[2] - (e.table_height + e.block_half)
        assert 0.005 < lift < 0.035 and e.lifted_grasp(), lift
    with pytest.raises(ValueError, match="carry_height"):
        GripperPusherEnv(carry_height=(0.1, 0.05))


def test_a_settled_start_restores_exactly():
    """The start state holds everything the next steps depend on: from a restored start the same actions give
    the same observations, bit for bit (both start modes)."""
    env = GripperPusherEnv()
    e = env.sim_env
    for mode in ("table", "in_hand"):
        env.reset(seed=4, options={"start": mode})
        snap = e._start_state()
        first = _rollout(env, scripted(15))
        e._restore_start(snap)
        np.testing.assert_array_equal(_rollout(env, scripted(15)), first)


def test_a_seeded_reset_set_up_before_restores_the_same_start():
    """Scoring resets one seed once per intention: the second reset with a seed restores the settled start the
    first one set up, and everything after it (observations, the next steps, the env's random stream) is what
    a fresh set-up with that seed gives, for each start option; another seed or other settings are set up."""
    from hirl.envs.start_cache import SEEDED_STARTS

    def episode(env: GripperPusherEnv, seed: int, start: str | None) -> tuple[np.ndarray, dict]:
        obs, _ = env.reset(seed=seed, options=None if start is None else {"start": start})
        return np.concatenate([obs, _rollout(env, scripted(12)).ravel()]), env.sim_env.rng.bit_generator.state

    SEEDED_STARTS.clear()
    try:
        SEEDED_STARTS.enabled = False
        fresh = {(s, m): episode(GripperPusherEnv(), s, m) for s in (3, 4) for m in (None, "table", "in_hand")}
        SEEDED_STARTS.enabled = True
        env = GripperPusherEnv()
        for n, ((s, m), (obs, rng)) in enumerate(fresh.items()):
            episode(env, s, m)  # sets it up and keeps it
            episode(env, 100 + n, m)  # another seed between
            again, rng_again = episode(env, s, m)
            np.testing.assert_array_equal(again, obs)
            assert rng_again == rng
        assert SEEDED_STARTS.restored == len(fresh)
        episode(GripperPusherEnv(carry_steps=20), 3, "in_hand")  # other settings: set up, not restored
        assert SEEDED_STARTS.restored == len(fresh)
    finally:
        SEEDED_STARTS.enabled = True
        SEEDED_STARTS.clear()


def test_start_cache_slots_do_not_depend_on_who_filled_them():
    """A slot's start is a function of the cache's seed and the slot alone: two envs fill their caches after
    different episodes (other arm noise, other placements) and start the same slot identically, down to the
    steps after it; a cache with another seed starts elsewhere."""
    from hirl.envs.start_cache import StartCache

    firsts = []
    for env_seed, cache_seed in ((0, 3), (11, 3), (0, 4)):
        env = GripperPusherEnv()
        env.reset(seed=env_seed)  # an episode before the cache: its own controller and rng state
        env.sim_env.use_start_cache(StartCache(1, cache_seed))
        obs = []
        for mode in ("in_hand", "table", "in_hand"):
            o, info = env.reset(options={"start": mode})
            assert info["start"] == mode
            obs.append(np.concatenate([o[:14], _rollout(env, scripted(10))[:, :14].ravel()]))
        c = env.sim_env.start_cache
        assert (c.filled, c.restored) == (2, 1)
        firsts.append(np.stack(obs))
    np.testing.assert_array_equal(firsts[0], firsts[1])
    np.testing.assert_array_equal(firsts[0][0], firsts[0][2])  # a restored slot is its fill's start
    assert not np.allclose(firsts[0][:, :14], firsts[2][:, :14])


def test_start_cache_keeps_the_start_distribution():
    """Starts from a cache of 48 slots per mode against fresh set-ups, 80 resets each: per start mode, no
    coordinate of the start (hand, fingers, block, goal) tells them apart (two-sample KS, p > 0.001); the goal
    stays a fresh draw at every reset."""
    from scipy.stats import ks_2samp

    from hirl.envs.start_cache import StartCache

    fresh, cached = GripperPusherEnv(), GripperPusherEnv()
    cached.sim_env.use_start_cache(StartCache(48, 0))
    fresh.reset(seed=1)
    cached.reset(seed=2)
    starts: dict[str, dict[str, list[np.ndarray]]] = {"fresh": {}, "cached": {}}
    for name, env in (("fresh", fresh), ("cached", cached)):
        for _ in range(80):
            o, info = env.reset()
            starts[name].setdefault(info["start"], []).append(o)
    for mode in ("table", "in_hand"):
        a, b = np.stack(starts["fresh"][mode]), np.stack(starts["cached"][mode])
        for col in (0, 1, 2, 6, 8, 9, 10, 14, 15):
            p = ks_2samp(a[:, col], b[:, col]).pvalue
            assert p > 1e-3, (mode, col, p)
        assert len(np.unique(b[:, 14])) == len(b)  # goal x: fresh at every reset
