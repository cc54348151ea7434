"""Meta-World's drawer as a multi-skill env (hirl.envs.metaworld): Meta-World's scripted policies as the
experts, its success tests as the skills', the protocol hirl's own envs follow, and discovery end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("metaworld")

from hirl.cli import main
from hirl.envs import make_env
from hirl.envs.metaworld import MetaWorldDrawerEnv


@pytest.fixture(scope="module")
def drawer():
    env = make_env("hirl/MetaWorldDrawer-v0")
    yield env
    env.close()


@pytest.mark.parametrize("skill", [0, 1], ids=["open", "close"])
def test_each_expert_passes_its_own_test_from_its_own_start_and_not_the_other(drawer, skill):
    u = drawer.unwrapped
    expert = u.make_expert(skill, np.random.default_rng(0))
    for seed in range(3):
        obs, _ = drawer.reset(seed=seed, options=u.skill_reset_options(skill))
        assert np.all(obs[36:39] == 0)  # the goal is hidden from the learner
        for _ in range(u.horizon):
            obs, reward, terminated, truncated, info = drawer.step(expert(obs))
            assert reward == 0.0 and not terminated
            if truncated:
                break
        assert info["skill_success"].tolist() == [skill == 0, skill == 1], (seed, info["skill_success"])


def test_the_full_task_is_open_then_close_from_the_drawer_shut():
    env = make_env("hirl/MetaWorldDrawer-v0", **MetaWorldDrawerEnv.FULL_TASK, terminate_on_success=True)
    u = env.unwrapped
    opener, closer = (u.make_expert(k, np.random.default_rng(1)) for k in (0, 1))
    obs, _ = env.reset(seed=0)
    expert, done, t = opener, False, 0
    while not done:
        obs, reward, terminated, truncated, info = env.step(expert(obs))
        if info["skill_success"][0]:
            expert = closer  # the manual switch: open until open, then close
        done, t = terminated or truncated, t + 1
    assert info["is_success"] and reward == 1.0 and terminated, (t, info)
    env.close()


def test_demos_discover_and_evaluate_on_the_drawer(tmp_path, capsys):
    demos, out = tmp_path / "drawer.hdf5", tmp_path / "run"
    assert main(["demos", "--env", "hirl/MetaWorldDrawer-v0", "--episodes", "8", "--out", str(demos),
                 "--no-progress"]) == 0
    assert main(["discover", "--demos", str(demos), "--intentions", "2", "--steps", "512", "--n-steps", "256",
                 "--eval-episodes", "2", "--out", str(out), "--no-progress", "--bc-steps", "300"]) == 0
    err = capsys.readouterr().err
    assert "E-step:" in err and "coverage" in err
    metrics = json.loads((out / "library" / "library.json").read_text())["metrics"]
    assert metrics["num_skills"] == 2 and len(metrics["success_matrix"]) == 2


def test_gymnasiums_and_sb3s_checkers_pass_and_a_seed_gives_one_episode():
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    gym_check_env(make_env("hirl/MetaWorldDrawer-v0").unwrapped, skip_render_check=True)
    sb3_check_env(make_env("hirl/MetaWorldDrawer-v0").unwrapped, warn=False)

    def run(seed):
        env = make_env("hirl/MetaWorldDrawer-v0")
        traj = [env.reset(seed=seed)[0]]
        traj += [env.step(np.full(4, 0.3 * np.sin(t), np.float32))[0] for t in range(10)]
        return np.stack(traj)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.allclose(run(3), run(4))


def test_reach_has_one_skill_per_hidden_goal_and_each_expert_reaches_its_own():
    from gymnasium.utils.env_checker import check_env as gym_check_env

    env = make_env("hirl/MetaWorldReach-v0", num_goals=3)
    u = env.unwrapped
    assert len(u.goals) == 3 and min(np.linalg.norm(u.goals[i] - u.goals[j]) for i in range(3)
                                     for j in range(i)) > 2 * 0.05  # the tests do not overlap
    for k in range(3):
        expert = u.make_expert(k, np.random.default_rng(k))
        obs, _ = env.reset(seed=k)
        assert np.all(obs[36:39] == 0) and np.all(obs[4:18] == 0)  # no goal, no puck: nothing says which is due
        truncated = False
        while not truncated:
            obs, reward, terminated, truncated, info = env.step(expert(obs))
            assert reward == 0.0 and not terminated
        assert info["skill_success"].tolist() == [j == k for j in range(3)], (k, info)
    gym_check_env(make_env("hirl/MetaWorldReach-v0").unwrapped, skip_render_check=True)
