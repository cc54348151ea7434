"""Gripper-pusher simulation speed and faithfulness, measured side by side in one run.

Prints env steps/s of
  1. stock robosuite Lift (Panda, OSC_POSITION, 20 Hz control, 2 ms physics, no cameras, hard_reset=False),
  2. the gripper-pusher on robosuite's stock controller path (fast_control=False),
  3. the gripper-pusher's gymnasium env on the fast path (held-matrix OSC, direct observations), every reset
     running its start mode's set-up (as demos and scoring do),
  4. the same env with the training envs' start cache (``--slots`` settled starts per mode, every slot filled
     beforehand: the rate once a training run has set each slot up),
with the ratios to (1); then the end-effector deviation of the fast path from the stock one on a fixed
100-step scripted action sequence (same seed, same start), and the scripted experts' success on both paths.

The gym envs run the main job's env kwargs (mixed starts, in-hand starts carried 30 steps from 1-11 cm).
Rates include the resets (every ``--episode`` steps, default 80, the env's horizon; the gym env's reset also
runs its start mode's set-up steps, uncounted). The four take turns, 80 steps each, so a change in the
machine's speed moves them alike; ``--repeats R`` measures them R times and prints the medians and the median
of the per-round ratios.

``--library DIR`` also scores a learned option library's intentions from each skill's own start on both
paths (``--library-episodes`` seeded episodes each, the same seeds on both).

    python benchmarks/gripper_pusher_speed.py [--steps 2400] [--episode 80] [--repeats 3] [--library DIR]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def scripted_actions(n: int = 100) -> np.ndarray:
    """A fixed free-space sequence: the hand sweeps +-10 cm around its start, the gripper opens/closes."""
    k = np.arange(n)
    return np.stack([0.4 * np.cos(k / 6.0), 0.4 * np.sin(k / 5.0), 0.3 * np.cos(k / 8.0),
                     np.where((k // 25) % 2 == 0, -1.0, 1.0)], 1)


def rates(envs, steps: int, episode: int, chunk: int = 80) -> list[float]:
    """Env steps/s of each env in ``envs`` (``(step, reset)`` pairs), ``steps`` each, a reset every ``episode``
    steps: the envs take turns, ``chunk`` steps each, so a change in the machine's speed moves them alike."""
    rngs = [np.random.default_rng(0) for _ in envs]
    took = [0.0] * len(envs)
    for _, reset in envs:
        reset()
    for start in range(0, steps, chunk):
        for j, (step, reset) in enumerate(envs):
            t = time.perf_counter()
            for i in range(start, min(start + chunk, steps)):
                step(rngs[j].uniform(-1, 1, 4))
                if (i + 1) % episode == 0:
                    reset()
            took[j] += time.perf_counter() - t
    return [steps / t for t in took]


def eef_path(fast: bool, actions: np.ndarray, seed: int = 0) -> np.ndarray:
    from hirl.envs.gripper_pusher_gym import GripperPusherEnv

    env = GripperPusherEnv(start="table", horizon=len(actions), fast_control=fast)
    env.reset(seed=seed)
    path = []
    for a in actions:
        env.step(a)
        path.append(env.sim_env.eef_position)
    env.close()
    return np.array(path)


def expert_success(fast: bool, episodes: int) -> list[float]:
    from hirl.envs.base import run_expert
    from hirl.envs.gripper_pusher_gym import GripperPusherEnv

    env = GripperPusherEnv(fast_control=fast)
    out = []
    for skill in (0, 1):
        rng = np.random.default_rng(skill)
        wins = [run_expert(env, skill, rng, seed=1000 + ep)["skill_success"][skill] for ep in range(episodes)]
        out.append(float(np.mean(wins)))
    env.close()
    return out


def options_success(library: str, episodes: int, seed: int = 10_000) -> dict[str, list[list[float]]]:
    """Success matrix (intentions x skills) of a library on the stock and the fast controller path."""
    from hirl.evaluate import run_per_skill_start
    from hirl.options.library import OptionLibrary

    lib = OptionLibrary.load(library)
    codes = lib.intention.evaluation_points()
    out = {}
    for name, fast in (("stock", False), ("fast", True)):
        r = run_per_skill_start(lambda fast=fast: lib.make_env(fast_control=fast),
                                lambda o, c: lib.act_codes(o, c, deterministic=True), codes, episodes, seed)
        out[name] = r.success.mean(1).tolist()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2400)
    ap.add_argument("--episode", type=int, default=80, help="steps between resets")
    ap.add_argument("--slots", type=int, default=256, help="start cache slots per start mode")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--library", default=None, help="an option library of hirl/GripperPusher-v0 to score")
    ap.add_argument("--library-episodes", type=int, default=50)
    args = ap.parse_args()

    import robosuite

    from hirl.config import MAIN_JOB_KWARGS
    from hirl.envs.gripper_pusher import GripperPusher
    from hirl.envs.gripper_pusher_gym import GripperPusherEnv
    from hirl.envs.held_osc import osc_position_config
    from hirl.envs.start_cache import StartCache

    common = {"robots": "Panda", "has_renderer": False, "has_offscreen_renderer": False, "use_camera_obs": False,
              "hard_reset": False, "ignore_done": True, "control_freq": 20, "seed": 0}
    kw = MAIN_JOB_KWARGS["hirl/GripperPusher-v0"]
    lift = robosuite.make("Lift", controller_configs=osc_position_config(), **common)
    stock = GripperPusher(**common)
    fresh = GripperPusherEnv(horizon=10**9, **kw)
    cached = GripperPusherEnv(horizon=10**9, **kw)
    cache = StartCache(args.slots, 0)
    cached.sim_env.use_start_cache(cache)
    fresh.reset(seed=0)
    cached.reset(seed=0)
    t = time.perf_counter()
    while cache.filled < 2 * args.slots:
        cached.reset()
    print(f"start cache: {2 * args.slots} slots set up in {time.perf_counter() - t:.1f} s "
          f"({cache.filled + cache.restored} resets)")
    for label, episode in ((f"with a reset every {args.episode} steps", args.episode),
                           ("step() only, no resets", 10**9)):
        rounds = []
        for _ in range(args.repeats):
            rounds.append(rates([(e.step, e.reset) for e in (lift, stock, fresh, cached)], args.steps, episode))
        r = np.array(rounds)
        med = np.median(r, axis=0)
        q = [np.median(r[:, j] / r[:, 0]) for j in range(4)]
        print(f"{label}: {args.repeats} rounds of {args.steps} steps; per-round ratios to Lift, fresh set-ups "
              f"{', '.join(f'{x:.2f}' for x in r[:, 2] / r[:, 0])}; start cache "
              f"{', '.join(f'{x:.2f}' for x in r[:, 3] / r[:, 0])}")
        names = ("stock robosuite Lift (OSC_POSITION)", "gripper-pusher, stock controller path",
                 "gripper-pusher gym env, fast path", f"  the same, start cache ({args.slots} per mode)")
        for name, m, x in zip(names, med, q, strict=True):
            print(f"  {name:<44} {m:8.0f} steps/s   {x:.2f}x")
    for env in (lift, stock, fresh, cached):
        env.close()

    acts = scripted_actions(100)
    dev = np.linalg.norm(eef_path(False, acts) - eef_path(True, acts), axis=1)
    print(f"end-effector deviation, fast vs stock, 100 scripted steps: max {1000 * dev.max():.2f} mm, "
          f"mean {1000 * dev.mean():.2f} mm")
    s_stock, s_fast = expert_success(False, args.episodes), expert_success(True, args.episodes)
    print(f"expert success over {args.episodes} episodes (grasp, push): stock {s_stock}, fast {s_fast}")
    if args.library:
        for name, m in options_success(args.library, args.library_episodes).items():
            rows = "; ".join(f"intention {i}: " + ", ".join(f"{x:.2f}" for x in row) for i, row in enumerate(m))
            print(f"option library, {name} path, success from each skill's own start (grasp, push): {rows}")


if __name__ == "__main__":
    main()
