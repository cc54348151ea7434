from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from hirl.envs import ENV_IDS, SkillTaskWrapper, skill_info
from hirl.envs.reacher import fingertip_position, inverse_kinematics

CASES = [("hirl/PointMass-v0", {}), ("hirl/PointMass-v0", {"num_goals": 3, "random_goals": True}),
         ("hirl/MultiReacher-v0", {"num_targets": 1}),
         ("hirl/MultiReacher-v0", {"num_targets": 1, "expert_elbow": "random"}),
         ("hirl/MultiReacher-v0", {"num_targets": 2}),
         ("hirl/MultiReacher-v0", {"num_targets": 1, "styles": "direct+tucked", "min_target_radius": 0.15}),
         ("hirl/MultiReacher-v0", {"num_targets": 3, "placement": "uniform"}),
         ("hirl/MultiReacher-v0", {"num_targets": 2, "placement": "fixed"}),
         ("hirl/MultiReacher-v0", {"num_targets": 4}), ("hirl/GripperPusher-v0", {})]
LOCOMOTION = [("hirl/MultiWalker-v0", {}), ("hirl/MultiHumanoid-v0", {})]
"""Envs whose experts hirl trains (`hirl experts`, SAC): checked here, their experts in test_locomotion.py."""


def test_every_registered_id_is_tested():
    assert {c[0] for c in CASES + LOCOMOTION} == set(ENV_IDS)
    for env_id in ENV_IDS:
        assert env_id in gym.registry


@pytest.mark.parametrize(("env_id", "kw"), CASES + LOCOMOTION)
def test_checkers_pass(env_id, kw):
    gym_check_env(gym.make(env_id, **kw).unwrapped, skip_render_check=True)
    sb3_check_env(gym.make(env_id, **kw).unwrapped, warn=False)


@pytest.mark.parametrize(("env_id", "kw"), CASES)
def test_experts_succeed_on_their_skill(env_id, kw):
    env = gym.make(env_id, **kw)
    base = skill_info(env)
    rng = np.random.default_rng(0)
    for k in range(len(base.skill_names)):
        wins = 0
        opts = base.skill_reset_options(k) if hasattr(base, "skill_reset_options") else None
        for e in range(20):
            obs, _ = env.reset(seed=100 + e, options=opts)
            expert = base.make_expert(k, rng)
            done = False
            while not done:
                a = expert(obs)
                assert env.action_space.contains(a)
                obs, _reward, term, trunc, info = env.step(a)
                done = term or trunc
            wins += bool(info["skill_success"][k])
        assert wins >= 19, f"{env_id} expert {k}: {wins}/20"


@pytest.mark.parametrize(("env_id", "kw"), CASES + LOCOMOTION)
def test_same_seed_same_episode(env_id, kw):
    def run(seed):
        env = gym.make(env_id, **kw)
        obs, _ = env.reset(seed=seed)
        traj = [obs]
        for t in range(10):
            obs, *_ = env.step(np.full(env.action_space.shape, 0.3 * np.sin(t), np.float32))
            traj.append(obs)
        return np.stack(traj)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.allclose(run(3), run(4))


def test_targets_hidden_but_visible():
    env = gym.make("hirl/MultiReacher-v0", num_targets=4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (8 + 4 * 4,)
    np.testing.assert_allclose(obs[8:16].reshape(4, 2), env.unwrapped.targets)
    d = np.linalg.norm(env.unwrapped.targets[:, None] - env.unwrapped.targets[None], axis=-1)
    assert np.all(d[~np.eye(4, dtype=bool)] >= env.unwrapped.min_separation - 1e-9)
    assert env.reset(seed=0)[1] == {}  # no label in info at reset


def test_inverse_kinematics_roundtrip():
    rng = np.random.default_rng(0)
    for _ in range(100):
        r, a = rng.uniform(0.03, 0.2), rng.uniform(-np.pi, np.pi)
        target = np.array([r * np.cos(a), r * np.sin(a)])
        q = inverse_kinematics(target, rng.uniform(-1, 1, 2))
        np.testing.assert_allclose(fingertip_position(q), target, atol=1e-9)


def test_skill_task_wrapper_labels_and_rewards():
    env = SkillTaskWrapper(gym.make("hirl/PointMass-v0"), skill=1)
    obs, info = env.reset(seed=0)
    assert obs.shape == (10,) and obs[-1] == 1 and obs[-2] == 0
    _, r, _, _, info = env.step(np.zeros(2, np.float32))
    assert r == pytest.approx(info["skill_rewards"][1])
    with pytest.raises(ValueError, match="out of range"):
        SkillTaskWrapper(gym.make("hirl/PointMass-v0"), skill=5)


def test_bad_env_arguments():
    with pytest.raises(ValueError, match="num_targets"):
        gym.make("hirl/MultiReacher-v0", num_targets=0)
    with pytest.raises(ValueError, match="num_goals"):
        gym.make("hirl/PointMass-v0", num_goals=0)


def test_rgb_render_is_an_image():
    env = gym.make("hirl/MultiReacher-v0", num_targets=2, render_mode="rgb_array", width=96, height=96)
    env.reset(seed=0)
    frame = env.render()  # needs offscreen GL: MUJOCO_GL=egl or osmesa (.ci/run installs it)
    assert frame.shape == (96, 96, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # not a blank frame
    env.close()


def test_reacher_expert_elbow_random_gives_two_paths():
    env = gym.make("hirl/MultiReacher-v0", num_targets=1, expert_elbow="random")
    rng = np.random.default_rng(0)
    signs = set()
    for e in range(12):
        obs, _ = env.reset(seed=e)
        expert = env.unwrapped.make_expert(0, rng)
        for _ in range(50):
            obs, *_ = env.step(expert(obs))
        signs.add(int(np.sign(np.arctan2(obs[3], obs[1]))))  # elbow angle's sign at the end
    assert signs == {-1, 1}
    with pytest.raises(ValueError, match="expert_elbow"):
        gym.make("hirl/MultiReacher-v0", expert_elbow="sideways")


def test_reacher_styles_are_two_skills_told_apart_by_the_path():
    """styles="direct+tucked": per target a direct and a tucked skill; each expert passes its own test
    and fails the other style's, and the tucked fingertip passes close to the base."""
    env = gym.make("hirl/MultiReacher-v0", num_targets=2, styles="direct+tucked", min_target_radius=0.15)
    base = env.unwrapped
    assert base.skill_names == ("target0/direct", "target0/tucked", "target1/direct", "target1/tucked")
    rng = np.random.default_rng(0)
    for k in range(4):
        radii = []
        for e in range(10):
            obs, _ = env.reset(seed=100 * k + e)
            expert = base.make_expert(k, rng)
            tip = []
            for _ in range(50):
                obs, _, _, _, info = env.step(expert(obs))
                tip.append(np.linalg.norm(obs[6:8]))
            want = np.zeros(4, bool)
            want[k] = True
            assert (info["skill_success"] == want).all(), (k, e, info["skill_success"])
            radii.append(min(tip))
        assert (np.array(radii) < 0.1).all() if k % 2 else (np.array(radii) > 0.13).all()
    with pytest.raises(ValueError, match="styles"):
        gym.make("hirl/MultiReacher-v0", styles="zigzag")


def test_robosuite_start_up_notices_are_silenced_and_its_real_warnings_still_show():
    import subprocess
    import sys

    code = ("import hirl, gymnasium as gym; gym.make('hirl/GripperPusher-v0').close(); "
            "from robosuite.utils.log_utils import ROBOSUITE_DEFAULT_LOGGER as L; L.warning('a real warning')")
    err = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120).stderr
    assert "a real warning" in err
    for notice in ("private macro file", "robosuite_models", "mink"):
        assert notice not in err, err
