"""Speed of `hirl experts`' SAC loop on the humanoid, its state-only observation vs Humanoid-v5's own.

    python benchmarks/expert_speed.py [--env hirl/MultiHumanoid-v0] [--steps 1500] [--rounds 3] [--crossq]

Two SB3 SAC learners with hirl's expert settings (256 x 256, batch 256, one gradient step per env step,
one torch thread) on the same behaviour's labelled task (forward), one observing the state only (the
env's default, 45 numbers for the humanoid) and one observing what gymnasium's env observes (348). They
run in lockstep (``--steps`` / ``--rounds`` env steps each in turn, after the same warm-up) and are timed
by this process's CPU time, so drift in the machine's speed does not favour either. Printed: each one's
env steps/s, the raw simulator's steps/s (random actions), the ratio of each to the raw simulator and
full ÷ state. What it means for budgets: a run of N SAC steps takes about N / (steps/s) seconds of one
core. ``--crossq`` adds sb3-contrib's CrossQ (batch-renormalised critics, no target networks, actor
updated every 3rd step) with the same 256 x 256 networks on the state observation, a candidate for a
more sample-efficient learner: its cost per env step against SAC's is what it would have to win back.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger

import hirl  # noqa: F401
from hirl.envs.base import SkillTaskWrapper


def make(env_id: str, full: bool) -> gym.Env:
    kw = {k: True for k in gym.make(env_id).unwrapped.STATE_ONLY} if full else {}
    return SkillTaskWrapper(gym.make(env_id, **kw), 0, label_in_obs=False)


def raw_rate(env: gym.Env, steps: int) -> float:
    env.reset(seed=0)
    env.action_space.seed(0)
    t = time.process_time()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    return steps / (time.process_time() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="hirl/MultiHumanoid-v0")
    ap.add_argument("--steps", type=int, default=1500, help="env steps per learner, all rounds together")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=300, help="env steps each before timing (200 of them random)")
    ap.add_argument("--crossq", action="store_true", help="also time sb3-contrib's CrossQ, 256 x 256, state obs")
    args = ap.parse_args()
    torch.set_num_threads(1)
    learners, cpu = {}, {}
    runs: list[tuple[str, bool, Any]] = [("state", False, SAC), ("full", True, SAC)]
    if args.crossq:
        from sb3_contrib import CrossQ

        runs.append(("crossq", False, CrossQ))
    for name, full, algo in runs:
        env = make(args.env, full)
        m = algo("MlpPolicy", env, seed=0, device="cpu", verbose=0, learning_starts=200,
                 policy_kwargs={"net_arch": [256, 256]})
        m.set_logger(Logger(folder=None, output_formats=[]))  # no log files (SB3's default: a temp dir per learn)
        m.learn(args.warmup)
        learners[name], cpu[name] = m, 0.0
        print(f"{name}: observation {env.observation_space.shape}", flush=True)
    per = max(1, args.steps // args.rounds)
    for _ in range(args.rounds):
        for name, m in learners.items():
            t = time.process_time()
            m.learn(per, reset_num_timesteps=False)
            cpu[name] += time.process_time() - t
    raw = raw_rate(make(args.env, False), 5000)
    rates = {name: per * args.rounds / cpu[name] for name in learners}
    print(f"raw simulator (state obs, random actions): {raw:,.0f} steps/s")
    for name, r in rates.items():
        label = "CrossQ, state" if name == "crossq" else f"SAC, {name:5s}"
        print(f"{label} observation: {r:6.1f} env steps/s   ÷ raw {r / raw:.4f}   "
              f"(1M steps = {1e6 / r / 3600:.1f} h of one core)")
    if "crossq" in rates:
        print(f"SAC ÷ CrossQ (state): {rates['state'] / rates['crossq']:.2f}x")
    print(f"state ÷ full: {rates['state'] / rates['full']:.2f}x   ({per * args.rounds} timed steps each, lockstep, "
          f"CPU time; numpy {np.__version__}, torch {torch.__version__})")


if __name__ == "__main__":
    main()
