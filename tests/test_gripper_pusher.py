"""The robosuite gripper-pusher: robosuite env, gymnasium env, fast controller, experts, robomimic files."""

from __future__ import annotations

import json

import gymnasium as gym
import h5py
import numpy as np
import pytest

robosuite = pytest.importorskip("robosuite")

from hirl.envs.gripper_pusher import GripperPusher  # noqa: E402
from hirl.envs.gripper_pusher_gym import GripperPusherEnv  # noqa: E402
from hirl.envs.gripper_pusher_spec import OBS_KEYS  # noqa: E402
from hirl.envs.held_osc import osc_position_config  # noqa: E402


def scripted(n: int = 100) -> np.ndarray:
    k = np.arange(n)
    return np.stack([0.4 * np.cos(k / 6.0), 0.4 * np.sin(k / 5.0), 0.3 * np.cos(k / 8.0),
                     np.where((k // 25) % 2 == 0, -1.0, 1.0)], 1)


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


def _rollout(env: GripperPusherEnv, actions: np.ndarray) -> np.ndarray:
    return np.stack([env.step(a.astype(np.float32))[0] for a in actions])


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
                         eval_episodes=0)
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
    cfg = DiscoverConfig(demos=d / "gp.hdf5", out=d / "run", steps=256, n_steps=128, progress=False, eval_episodes=0)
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
                             eval_episodes=0, start_cache=slots, seed=3)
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
