"""Throughput of the PPO-configured discover loop vs plain SB3 PPO, side by side in one run.

    python benchmarks/discover_throughput.py [--env-kwargs '{"num_targets": 2}'] [--steps 60000] [--n-envs 2]

Measures, on the same env (hirl/MultiReacher-v0 with the intention wrapper), the same PPO
hyper-parameters and network sizes, one torch thread:
  raw      env.step with random actions (the simulator bound)
  ppo      SB3 PPO.learn on the env's own (zero) reward
  discover hirl's IntentionGAN.learn: PPO + discriminator/posterior updates + reward relabelling, with its
           defaults (BC term on) and with --bc-coef 0 (the paper's loss)
and prints steps/s, the ratio discover/ppo (target >= 0.90, i.e. overhead <= 10 %) and discover
over 1,000 steps/s, the `imitation` library's GAIL on Reacher measured on this machine (GUIDE §6; that
library is not installed here, it pins old gymnasium/SB3).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

import hirl  # noqa: F401
from hirl.config import DiscoverConfig
from hirl.demos import collect_demos, load_demos, write_demos
from hirl.options.intention import IntentionSpace, IntentionWrapper
from hirl.options.trainer import IntentionGAN, policy_kwargs_of, sb3_policy_kwargs

IMITATION_GAIL_STEPS_PER_S = 1000.0  # GUIDE §6: imitation's GAIL, Reacher, 1 env, this machine


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="hirl/MultiReacher-v0")
    ap.add_argument("--env-kwargs", default='{"num_targets": 2}')
    ap.add_argument("--steps", type=int, default=60_000)
    ap.add_argument("--n-envs", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--bc-batch", type=int, default=None, help="BC minibatch of the default run (default: hirl's)")
    ap.add_argument("--bc-every", type=int, default=None, help="BC every k-th gradient step (default: hirl's)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    kw = json.loads(args.env_kwargs)
    tmp = tempfile.mkdtemp()
    demos_path = f"{tmp}/demos.hdf5"
    write_demos(demos_path, collect_demos(args.env, env_kwargs=kw, episodes=50, seed=0, progress=False),
                env_id=args.env, env_kwargs=kw)
    demos = load_demos(demos_path)
    cfg = DiscoverConfig(demos=demos_path, out=f"{tmp}/run", env=args.env, env_kwargs=json.dumps(kw),
                         steps=args.steps, n_envs=args.n_envs, progress=False, eval_episodes=0,
                         checkpoint_every=10**9, **({} if args.bc_batch is None else {"bc_batch": args.bc_batch}),
                         **({} if args.bc_every is None else {"bc_every": args.bc_every}))
    space = IntentionSpace(num_intentions=2)

    env = gym.make(args.env, **kw)
    env.reset(seed=0)
    n, t = 0, time.perf_counter()
    while time.perf_counter() - t < 3.0:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        n += 1
        if term or trunc:
            env.reset()
    raw = n / (time.perf_counter() - t)

    rates: dict[str, list[float]] = {"ppo": [], "discover": [], "discover_nobc": []}
    for rep in range(args.repeats):
        venv = DummyVecEnv([lambda: IntentionWrapper(gym.make(args.env, **kw), space)] * args.n_envs)
        ppo = PPO("MlpPolicy", venv, n_steps=cfg.n_steps, batch_size=cfg.batch_size, n_epochs=cfg.n_epochs,
                  policy_kwargs=sb3_policy_kwargs(policy_kwargs_of(cfg)),
                  gamma=cfg.gamma, seed=rep, device="cpu")
        t = time.perf_counter()
        ppo.learn(args.steps)
        rates["ppo"].append(ppo.num_timesteps / (time.perf_counter() - t))
        for key, bc in (("discover", cfg.bc_coef), ("discover_nobc", 0.0)):
            gan = IntentionGAN(config=DiscoverConfig(**{**cfg.to_dict(), "seed": rep, "out": f"{tmp}/{key}{rep}",
                                                        "demos": demos_path, "bc_coef": bc}), demos=demos)
            t = time.perf_counter()
            gan.learn()
            rates[key].append(gan.learner.num_timesteps / (time.perf_counter() - t))
    ppo_r, disc_r = float(np.median(rates["ppo"])), float(np.median(rates["discover"]))
    nobc_r = float(np.median(rates["discover_nobc"]))
    print(f"env {args.env} {kw}, {args.n_envs} envs, {args.steps} steps x {args.repeats} repeats, 1 torch thread")
    print(f"raw simulator      {raw:9.0f} steps/s")
    print(f"plain SB3 PPO      {ppo_r:9.0f} steps/s   (runs: {[round(r) for r in rates['ppo']]})")
    print(f"hirl discover      {disc_r:9.0f} steps/s   (BC term {cfg.bc_coef}, batch {cfg.bc_batch}, "
          f"every {cfg.bc_every}; runs: "
          f"{[round(r) for r in rates['discover']]})")
    print(f"hirl discover, no BC {nobc_r:7.0f} steps/s   (--bc-coef 0, the paper's loss; runs: "
          f"{[round(r) for r in rates['discover_nobc']]})")
    print(f"discover / PPO                 = {disc_r / ppo_r:.3f}   (overhead {100 * (1 - disc_r / ppo_r):.1f} %)")
    print(f"discover without BC / PPO      = {nobc_r / ppo_r:.3f}   (overhead {100 * (1 - nobc_r / ppo_r):.1f} %)")
    print(f"discover / imitation GAIL ref  = {disc_r / IMITATION_GAIL_STEPS_PER_S:.2f}x  (ref 1,000 steps/s, GUIDE §6)")
    print(f"PPO / raw simulator            = {ppo_r / raw:.3f}")


if __name__ == "__main__":
    main()
