"""The labelled upper bound: SB3 learners on Reacher-N with the target *given* (one-hot in the
observation) and the *true* reward. Everything the intention GAN does on Reacher is bounded by this.

    python benchmarks/labelled_reacher.py --algo sac --steps 100000 --targets 2 --seed 0

Prints success (fingertip within 0.03 m of the asked target at the end) over 100 seeded episodes.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

import hirl  # noqa: F401
from hirl.envs import SkillTaskWrapper


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--algo", choices=["sac", "ppo"], default="sac")
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--targets", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--log-std-init", type=float, default=-0.5, help="ppo: initial log std of the policy")
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--normalize", action="store_true", help="ppo: VecNormalize observations and rewards")
    ap.add_argument("--placement", default="sectors")
    args = ap.parse_args()
    torch.set_num_threads(1)

    def make():
        return SkillTaskWrapper(gym.make("hirl/MultiReacher-v0", num_targets=args.targets, placement=args.placement))

    t0 = time.time()
    if args.algo == "sac":
        model = SAC("MlpPolicy", make_vec_env(make, n_envs=1, seed=args.seed), seed=args.seed, device="cpu",
                    learning_starts=5000, policy_kwargs={"net_arch": [256, 256]})
    else:
        venv = make_vec_env(make, n_envs=2, seed=args.seed)
        if args.normalize:
            venv = VecNormalize(venv, gamma=args.gamma)
        model = PPO("MlpPolicy", venv, seed=args.seed, device="cpu", gamma=args.gamma,
                    n_steps=1024, batch_size=256, policy_kwargs={"log_std_init": args.log_std_init})
    model.learn(args.steps)
    train_s = time.time() - t0
    env = make()
    norm = model.get_vec_normalize_env()
    succ, dists = [], []
    for e in range(args.episodes):
        obs, _ = env.reset(seed=50_000 + e)
        done = False
        while not done:
            a, _ = model.predict(norm.normalize_obs(obs) if norm is not None else obs, deterministic=True)
            obs, _r, te, tr, info = env.step(a)
            done = te or tr
        succ.append(info["is_success"])
        dists.append(float(np.linalg.norm(env.unwrapped.fingertip - env.unwrapped.targets[env.skill])))
    print(json.dumps({**vars(args), "algo": args.algo, "steps": args.steps, "targets": args.targets, "seed": args.seed,
                      "success": float(np.mean(succ)), "median_final_dist": float(np.median(dists)),
                      "train_s": round(train_s), "fps": round(args.steps / train_s)}))


if __name__ == "__main__":
    main()
