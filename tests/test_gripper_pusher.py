"""The robosuite gripper-pusher: robosuite env, gymnasium env, fast controller, experts, robomimic files."""

from __future__ import annotations

import json

import gymnasium as gym
import h5py
import numpy as np
import pytest

robosuite = pytest.importorskip("robosuite")

from discover_configs import TINY_BC_STEPS  # noqa: E402
from gripper_actions import scripted  # noqa: E402

from hirl.envs.gripper_pusher import GripperPusher  # noqa: E402
from hirl.envs.gripper_pusher_gym import GripperPusherEnv  # noqa: E402
from hirl.envs.gripper_pusher_spec import OBS_KEYS  # noqa: E402
from hirl.envs.held_osc import osc_position_config  # noqa: E402


def test_robosuite_make_by_name_and_observables_match_the_flat_observation():
    env = robosuite.make("GripperPusher", robots="Panda", controller_configs=osc_position_config(),
                         has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False,
                         hard_reset=False, seed=0)
    assert isinstance(env, GripperPusher) and env.action_dim == 4
    obs = env.reset()
    for a in scripted(5):
        obs, *_ = env.step(a)
    flat = np.concatenate([obs[k] for k in OBS_KEYS])
    # robosuite samples its observables at a substep near the end of the control step, not after the last
    np.testing.assert_allclose(flat, env.flat_observation(), atol=1e-3)
    assert {"block_pos", "goal_pos", "robot0_eef_pos"} <= set(obs)
    env.close()


def test_horizon_is_a_truncation_not_a_termination():
    env = GripperPusherEnv(horizon=7)
    env.reset(seed=0)
    for t in range(7):
        _, _, term, trunc, _ = env.step(np.zeros(4, np.float32))
        assert not term
        assert trunc == (t == 6)


def test_fast_controller_is_faithful_to_the_stock_one():
    def path(fast: bool) -> np.ndarray:
        env = GripperPusherEnv(start="table", fast_control=fast)
        env.reset(seed=0)
        out = []
        for a in scripted(100):
            env.step(a)
            out.append(env.sim_env.eef_position)
        return np.array(out)

    stock, fast = path(False), path(True)
    assert np.ptp(stock, axis=0).min() > 0.04  # the hand really moved
    assert np.linalg.norm(stock - fast, axis=1).max() < 0.005


def test_fast_path_skips_the_sensors_and_moves_the_same_bit_for_bit(monkeypatch):
    """The fast step leaves MuJoCo's sensors (the wrist's force-torque, read by observables only) out; the
    motion is the same, bit for bit, as with them evaluated, and the sensors are back on after each step."""
    import mujoco

    from hirl.envs import fast_control

    def states(skip: int) -> np.ndarray:
        monkeypatch.setattr(fast_control, "_NO_SENSORS", skip)
        env = GripperPusherEnv(start="mixed", carry_steps=20)
        out = []
        for ep in range(2):
            env.reset(seed=ep)
            for a in scripted(40):
                env.step(a)
                d = env.sim_env.sim.data._data
                out.append(np.concatenate([d.qpos, d.qvel, d.ctrl]))
        assert not env.sim_env.sim.model._model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        env.close()
        return np.array(out)

    with_sensors = states(0)
    without = states(int(mujoco.mjtDisableBit.mjDSBL_SENSOR))
    assert np.ptp(with_sensors[:, :3], axis=0).min() > 0.05  # the arm moved
    np.testing.assert_array_equal(without, with_sensors)


def test_held_osc_law_is_the_stock_osc_torque():
    """At a policy step the fast path's arm torque (the held law, evaluated as G z + c + bias) equals what
    robosuite's own OSC_POSITION controller computes at the same state -- which is why the fast path can
    skip the stock controller's run."""
    import mujoco

    from hirl.envs.held_osc import HeldOSC

    env = GripperPusher(robots="Panda", start="table", fast_control=False, use_camera_obs=False,
                        has_offscreen_renderer=False, ignore_done=True)
    env.reset()
    robot = env.robots[0]
    arm, cc = robot.arms[0], robot.composite_controller
    ids = np.asarray(robot._ref_actuators_indexes_dict[arm])
    rng = env.sim.model.actuator_ctrlrange[ids]
    checked = 0
    for k, a in enumerate(scripted(40)):
        if k % 8 == 7:
            mujoco.mj_step1(env.sim.model._model, env.sim.data._data)
            cc.update_state()
            held = HeldOSC(robot.part_controllers[arm], env.sim, ids)
            assert held.lean
            held.capture_action(a[:3])  # the fast path: goal and matrices without the stock controller
            lean = held.torques().copy()
            cc.set_goal(a)
            held.capture()  # the matrices from the stock controller's own update
            mine = held.torques().copy()
            stock = np.clip(robot.part_controllers[arm].run_controller(), rng[:, 0], rng[:, 1])
            np.testing.assert_allclose(mine, stock, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(lean, stock, rtol=1e-6, atol=1e-6)
            assert np.abs(stock).max() > 0.1  # a real torque, not zeros on both sides
            checked += 1
            env.sim.forward()
        env.step(a)
    assert checked == 5


def test_grasp_test_matches_robosuites_check_grasp():
    """The contact-list grasp test gives robosuite's ``_check_grasp`` answer at every step of expert
    grasps and pushes (both outcomes occur)."""
    env = GripperPusherEnv(start="mixed")
    sim = env.sim_env
    rng = np.random.default_rng(0)
    seen = set()
    for ep in range(4):
        skill = ep % 2
        obs, _ = env.reset(seed=ep, options={"start": ("table", "in_hand")[skill]})
        expert = env.make_expert(skill, rng)
        for _ in range(40):
            obs, *_ = env.step(expert(obs))
            sim._grasping = None
            mine = sim.grasping()
            stock = bool(sim._check_grasp(gripper=sim.robots[0].gripper["right"], object_geoms=sim.block))
            assert mine == stock
            seen.add(mine)
    assert seen == {True, False}


@pytest.mark.parametrize("fast", [False, True])
def test_experts_on_both_controller_paths(fast):
    from hirl.envs.base import run_expert

    env = GripperPusherEnv(fast_control=fast)
    rng = np.random.default_rng(0)
    for skill in (0, 1):
        for ep in range(3):
            info = run_expert(env, skill, rng, seed=50 + ep)
            assert info["skill_success"][skill], (skill, ep)
            if skill == 0:
                assert not info["skill_success"][1]


def test_full_task_success_terminates_when_asked():
    env = GripperPusherEnv(start="in_hand", terminate_on_success=True)
    obs, _ = env.reset(seed=1)
    expert = env.make_expert(1, np.random.default_rng(0))
    for _ in range(80):
        obs, r, term, trunc, info = env.step(expert(obs))
        if term or trunc:
            break
    assert term and r == 1.0 and info["is_success"]


def test_rendered_frame_shows_the_scene():
    env = GripperPusherEnv(render_mode="rgb_array", render_size=(96, 96))
    env.reset(seed=0, options={"start": "table"})
    frame = env.render()
    assert frame.shape == (96, 96, 3) and frame.dtype == np.uint8
    assert frame.std() > 10 and 20 < frame.mean() < 235  # neither blank nor black nor noise-free
    env.step(np.array([1, 1, -1, 1], np.float32))
    for _ in range(5):
        env.step(np.array([1, 1, -1, 1], np.float32))
    moved = env.render()
    assert np.abs(moved.astype(int) - frame).mean() > 0.5  # the arm moved in the picture
    # noise would differ everywhere; a scene keeps most pixels (table, background)
    assert (np.abs(moved.astype(int) - frame).max(-1) < 8).mean() > 0.5
    env.close()


def write_robomimic_file(path, episodes: int = 4) -> None:
    """Demos recorded through robosuite itself (stock path, observation dicts), in robomimic's layout --
    what robosuite's teleoperation + robomimic's conversion produce -- with no hirl keys or labels."""
    cfg = osc_position_config()
    kwargs = {"robots": ["Panda"], "controller_configs": cfg, "control_freq": 20, "has_renderer": False,
              "has_offscreen_renderer": False, "use_camera_obs": False, "hard_reset": False}
    env = robosuite.make("GripperPusher", **kwargs, seed=0)
    gym_env = GripperPusherEnv()
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "GripperPusher", "type": 1, "env_kwargs": kwargs})
        total = 0
        for i in range(episodes):
            skill = i % 2
            env.next_start = "table" if skill == 0 else "in_hand"
            obs = env.reset()
            expert = gym_env.make_expert(skill, rng)
            rec: dict[str, list] = {k: [] for k in OBS_KEYS}
            acts, states = [], []
            for _ in range(60):
                flat = np.concatenate([obs[k] for k in OBS_KEYS])
                for k in OBS_KEYS:
                    rec[k].append(obs[k])
                states.append(env.sim.get_state().flatten())
                a = expert(flat)
                acts.append(a)
                obs, *_ = env.step(a)
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = len(acts)
            for k, v in rec.items():
                g.create_dataset(f"obs/{k}", data=np.array(v))
            g.create_dataset("actions", data=np.array(acts, np.float64))
            g.create_dataset("states", data=np.array(states))
            g.create_dataset("rewards", data=np.zeros(len(acts)))
            g.create_dataset("dones", data=np.zeros(len(acts), np.int64))
            total += len(acts)
        data.attrs["total"] = total
    env.close()


def test_robomimic_layout_file_feeds_discover(tmp_path):
    from hirl.config import DiscoverConfig
    from hirl.demos import load_demos
    from hirl.options.trainer import IntentionGAN

    path = tmp_path / "teleop.hdf5"
    write_robomimic_file(path)
    probe = gym.make("hirl/GripperPusher-v0")
    demos = load_demos(path, env=probe)
    assert demos.env_id == "hirl/GripperPusher-v0" and demos.obs.shape == (240, 18)
    assert (demos.labels == -1).all()  # no hidden labels in a teleop file
    cfg = DiscoverConfig(demos=path, out=tmp_path / "run", steps=512, n_steps=128, n_envs=2, progress=False,
                         eval_episodes=0, bc_steps=TINY_BC_STEPS)
    gan = IntentionGAN(config=cfg, demos=demos).learn()
    assert gan.learner.num_timesteps >= 512


def test_robomimic_file_with_another_controller_is_refused(tmp_path):
    from hirl.demos import load_demos
    from hirl.errors import DemoFileError

    path = tmp_path / "pose.hdf5"
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        ctrl = {"type": "BASIC", "body_parts": {"right": {"type": "OSC_POSE"}}}
        data.attrs["env_args"] = json.dumps({"env_name": "GripperPusher", "type": 1,
                                             "env_kwargs": {"robots": "Panda", "controller_configs": ctrl}})
        data.create_dataset("demo_0/actions", data=np.zeros((3, 7)))
    with pytest.raises(DemoFileError, match="OSC_POSITION"):
        load_demos(path)


@pytest.fixture(scope="module")
def tiny_gp_library(tmp_path_factory):
    """A barely trained option library on the gripper-pusher (the code paths, not the quality)."""
    from hirl.config import DiscoverConfig
    from hirl.demos import collect_demos, load_demos, write_demos
    from hirl.options.trainer import IntentionGAN

    d = tmp_path_factory.mktemp("gp")
    write_demos(d / "gp.hdf5", collect_demos("hirl/GripperPusher-v0", episodes=4, seed=0, progress=False),
                env_id="hirl/GripperPusher-v0")
    cfg = DiscoverConfig(demos=d / "gp.hdf5", out=d / "run", steps=256, n_steps=128, progress=False, eval_episodes=0,
                         bc_steps=TINY_BC_STEPS)
    lib = IntentionGAN(config=cfg, demos=load_demos(d / "gp.hdf5")).learn().to_library()
    lib.save(d / "library")
    lib.save_metrics({"matched_intention": [0, 1]})
    return lib


@pytest.mark.xdist_group("tiny_gp_library")  # trained once, on one worker
def test_manual_switch_runs_the_chain(tiny_gp_library):
    from hirl.switching import manual_switch

    m = manual_switch(tiny_gp_library, episodes=3, seed=5)
    assert m["manual_switch_episodes"] == 3 and 0.0 <= m["manual_switch_success"] <= 1.0
    assert m["manual_switch_plan"] == [0, 1] and m["manual_switch_task"]["start"] == "table"


@pytest.mark.xdist_group("tiny_gp_library")  # trained once, on one worker
def test_report_writes_time_lapse_and_video(tiny_gp_library, tmp_path):
    from PIL import Image

    from hirl.report_video import time_lapse

    png = time_lapse(tiny_gp_library, tmp_path / "tl.png", tmp_path / "switch.gif", seed=1, panels=3)
    assert png.stat().st_size > 10_000
    gif = Image.open(tmp_path / "switch.gif")
    assert gif.n_frames > 50  # 160 steps, a frame every 2


@pytest.mark.xdist_group("tiny_gp_library")  # trained once, on one worker
def test_discover_trains_on_the_start_cache_and_scores_on_fresh_set_ups(tiny_gp_library, tmp_path):
    from pathlib import Path

    from hirl.config import DiscoverConfig
    from hirl.demos import load_demos
    from hirl.options.trainer import IntentionGAN

    demos = Path(tiny_gp_library.config["demos"])
    for slots in (8, 0):
        cfg = DiscoverConfig(demos=demos, out=tmp_path / str(slots), steps=256, n_steps=128, progress=False,
                             eval_episodes=0, start_cache=slots, seed=3, bc_steps=TINY_BC_STEPS)
        gan = IntentionGAN(config=cfg, demos=load_demos(demos))
        caches = [env.unwrapped.sim_env.start_cache for env in gan.venv.envs]
        if slots:
            assert caches[0] is caches[1] and (caches[0].slots, caches[0].seed) == (8, 3)  # one per run
            gan.venv.reset()
            for _ in range(3):
                gan.venv.env_method("reset")
            c = caches[0]
            assert gan.start_cache_counts() == (8, c.filled, c.restored) and c.filled + c.restored == 8
        else:
            assert caches == [None, None] and gan.start_cache_counts() is None
        gan.venv.close()
    assert tiny_gp_library.make_env().unwrapped.sim_env.start_cache is None  # scoring: fresh set-ups
