"""Throughput of the PPO-configured discover loop vs plain SB3 PPO, side by side in one run.

    python benchmarks/discover_throughput.py [--env-kwargs '{"num_targets": 2}'] [--steps 100000] [--n-envs 2]

Measures, on the same env (hirl/MultiReacher-v0 with the intention wrapper), the same PPO
hyper-parameters and network sizes, one torch thread:
  raw      env.step with random actions (the simulator bound; wall time, before the lockstep)
  env      the learners' vec env stepped alone with random actions, resets included, in the lockstep (each
           reset runs its own set-up, as plain PPO's envs do); ``env, start cache`` the same with the
           training envs' cache of settled starts that discover turns on (hirl.envs.start_cache; its own
           cache, not the discover runs'), for envs that offer one (the gripper-pusher)
  ppo      SB3 PPO.learn on the env's own (zero) reward
  ppo, hirl's policy  the same PPO with the discover loop's policy (one actor network per option, inputs
           normalised by the demos) and its intention wrapper drawing from the run's g(i|s): what the
           defaults' architecture costs without the GAN (D, posterior, relabelling, BC, hirl's callback)
  discover hirl's IntentionGAN.learn: PPO + discriminator/posterior updates + reward relabelling, with its
           defaults (BC term on) and with --bc-coef 0 (the paper's loss)
The learners (and the env alone) run in lockstep (two rollouts each in turn) and are timed by this process's CPU time,
so the machine's speed drifting during the run (it does here, up to 2x) does not favour one of them.
Prints steps/s, the ratio discover/ppo and the ratio discover/env alone. A comparison with the
`imitation` library's GAIL needs that library measured in the same run (it pins old gymnasium/SB3 and is
not installed here); no peer figure is quoted.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

import hirl  # noqa: F401
from hirl.config import DiscoverConfig
from hirl.demos import collect_demos, load_demos, write_demos
from hirl.envs.start_cache import use_start_cache
from hirl.options.features import set_policy_normalizer
from hirl.options.intention import IntentionWrapper
from hirl.options.policies import policy_class_of, policy_kwargs_of, sb3_policy_kwargs
from hirl.options.trainer import IntentionGAN


def raw_steps_per_s(env_id: str, kw: dict[str, Any], seconds: float = 3.0) -> float:
    """env.step with random actions (resets included) for ``seconds`` of wall time: the simulator bound."""
    env = gym.make(env_id, **kw)
    env.reset(seed=0)
    n, t = 0, time.perf_counter()
    while time.perf_counter() - t < seconds:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        n += 1
        if term or trunc:
            env.reset()
    return n / (time.perf_counter() - t)


class RolloutClock(BaseCallback):
    """CPU time spent collecting (each rollout's start to its end, the discover loop's D, posterior and
    relabelling at the end included); the rest of a learner's time is PPO's update."""

    def __init__(self) -> None:
        super().__init__()
        self.collect = 0.0
        self._t = 0.0

    def _on_rollout_start(self) -> None:
        self._t = time.process_time()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self.collect += time.process_time() - self._t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="hirl/MultiReacher-v0")
    ap.add_argument("--env-kwargs", default='{"num_targets": 2}')
    ap.add_argument("--steps", type=int, default=100_000, help="env steps per learner")
    ap.add_argument("--n-envs", type=int, default=2)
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

    raw = raw_steps_per_s(args.env, kw)

    # The three learners advance in lockstep, one chunk (2 rollouts) each in turn, so a drift in the
    # machine's speed (measured here: 2x within minutes) hits all three alike; the first chunk (set-up,
    # first rollout) is not timed. Ratios: total time over the timed chunks, and the median per round.
    chunk = 2 * cfg.n_steps * args.n_envs
    rounds = max(2, args.steps // chunk)
    gans = {key: IntentionGAN(config=dataclasses.replace(cfg, out=Path(f"{tmp}/{key}"), steps=rounds * chunk,
                                                         bc_coef=bc), demos=demos)
            for key, bc in (("discover", cfg.bc_coef), ("discover_nobc", 0.0))}
    space = gans["discover"].space  # the intentions its E-step found; every learner's env has as many
    venv = DummyVecEnv([lambda: IntentionWrapper(gym.make(args.env, **kw), space)] * args.n_envs)
    ppo = PPO("MlpPolicy", venv, n_steps=cfg.n_steps, batch_size=cfg.batch_size, n_epochs=cfg.n_epochs,
              policy_kwargs=sb3_policy_kwargs(policy_kwargs_of(cfg)), gamma=cfg.gamma, seed=0, device="cpu")
    obs_dim = int(demos.obs.shape[1])
    opt_venv = DummyVecEnv([lambda: IntentionWrapper(gym.make(args.env, **kw), space)] * args.n_envs)
    opt_kw = policy_kwargs_of(cfg, obs_dim, space)
    ppo_opt = PPO(policy_class_of(opt_kw), opt_venv, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
                  n_epochs=cfg.n_epochs, policy_kwargs=sb3_policy_kwargs(opt_kw), gamma=cfg.gamma, seed=0, device="cpu")
    set_policy_normalizer(ppo_opt.policy, demos.obs)
    env_venv = DummyVecEnv([lambda: IntentionWrapper(gym.make(args.env, **kw), space)] * args.n_envs)
    env_venv.seed(0)
    env_venv.reset()
    cached_venv = DummyVecEnv([lambda: IntentionWrapper(gym.make(args.env, **kw), space)] * args.n_envs)
    has_cache = all(use_start_cache(e, cfg.start_cache, cfg.seed + 1) for e in cached_venv.envs)
    cached_venv.seed(0)
    cached_venv.reset()
    act_rng = np.random.default_rng(0)
    low, high = env_venv.action_space.low, env_venv.action_space.high

    def env_only(r: int, venv: DummyVecEnv = env_venv) -> None:
        """The same vec env stepped alone with uniform random actions (resets included), as a learner's chunk."""
        for _ in range(chunk // args.n_envs):
            venv.step(act_rng.uniform(low, high, (args.n_envs, len(low))).astype(np.float32))

    def ppo_options(r: int) -> None:
        if r == 0:  # the discover run's g(i|s), from its E-step (its first chunk ran before this one)
            prior = gans["discover"].prior
            opt_venv.env_method("set_prior", None if prior is None else prior.numpy_fn(), cfg.termination,
                                cfg.explore)
        ppo_opt.learn(chunk, reset_num_timesteps=r == 0)

    clocks = {k: RolloutClock() for k in ("ppo", *gans)}
    learners: dict[str, Any] = {
        "env": env_only,
        **({"env_cached": lambda r: env_only(r, cached_venv)} if has_cache else {}),
        "ppo": lambda r: ppo.learn(chunk, reset_num_timesteps=r == 0, callback=clocks["ppo"]),
        **{k: (lambda r, g=g, k=k: g.learn(steps=chunk, progress=False, checkpoint=False, callback=clocks[k]))
           for k, g in gans.items()},
        "ppo_options": ppo_options}
    secs: dict[str, list[float]] = {k: [] for k in learners}
    collect = dict.fromkeys(clocks, 0.0)
    for r in range(rounds):
        for key, learn in learners.items():
            t, c0 = time.process_time(), clocks[key].collect if key in clocks else 0.0
            learn(r)
            if r:
                secs[key].append(time.process_time() - t)
                if key in clocks:
                    collect[key] += clocks[key].collect - c0
    rate = {k: (rounds - 1) * chunk / sum(v) for k, v in secs.items()}
    ratio = {k: rate[k] / rate["ppo"] for k in gans}
    per_round = {k: [p / d for p, d in zip(secs["ppo"], secs[k], strict=True)] for k in gans}
    print(f"env {args.env} {kw}, {args.n_envs} envs, {rounds - 1} timed rounds of {chunk} steps each, "
          f"1 torch thread, CPU time of this process")
    print(f"raw simulator      {raw:9.0f} steps/s (wall)")
    print(f"plain SB3 PPO      {rate['ppo']:9.0f} steps/s")
    print(f"hirl discover      {rate['discover']:9.0f} steps/s   (BC term {cfg.bc_coef}, batch {cfg.bc_batch}, "
          f"every {cfg.bc_every})")
    print(f"hirl discover, no BC {rate['discover_nobc']:7.0f} steps/s   (--bc-coef 0, the paper's loss)")
    print(f"PPO, hirl's policy {rate['ppo_options']:9.0f} steps/s   (one actor per option, the intention wrapper, g)")
    for name, key in (("discover / PPO", "discover"), ("discover without BC / PPO", "discover_nobc")):
        med = float(np.median(per_round[key]))
        print(f"{name:<30} = {ratio[key]:.3f}   (overhead {100 * (1 - ratio[key]):.1f} %; median over rounds "
              f"{med:.3f}, quartiles {np.percentile(per_round[key], 25):.3f}-{np.percentile(per_round[key], 75):.3f})")
    print(f"PPO with hirl's policy / PPO   = {rate['ppo_options'] / rate['ppo']:.3f}   (the architecture's cost)")
    print(f"discover / PPO with hirl's policy = {rate['discover'] / rate['ppo_options']:.3f}   (the GAN loop's own "
          f"cost; without BC {rate['discover_nobc'] / rate['ppo_options']:.3f})")
    print(f"PPO / raw simulator            = {rate['ppo'] / raw:.3f}")
    print(f"env alone, lockstep {rate['env']:9.0f} steps/s   (the same vec env, random actions, resets; CPU time)")
    print(f"discover / env alone           = {rate['discover'] / rate['env']:.3f}   (without BC "
          f"{rate['discover_nobc'] / rate['env']:.3f}; PPO {rate['ppo'] / rate['env']:.3f})")
    timed = (rounds - 1) * chunk
    print("per env step (CPU µs): collecting (D, posterior, relabelling included) + PPO's update")
    for key in clocks:
        c, u = 1e6 * collect[key] / timed, 1e6 * (sum(secs[key]) - collect[key]) / timed
        print(f"  {key:<15} {c:6.1f} + {u:6.1f} = {c + u:6.1f}")
    env_us, upd_us = 1e6 / rate["env"], 1e6 * (sum(secs["discover"]) - collect["discover"]) / timed
    print(f"ceiling of the discover loop with its own update, if collecting cost only the env alone: "
          f"{1e6 / (env_us + upd_us):.0f} steps/s ({env_us:.1f} + {upd_us:.1f} µs per step)")
    if has_cache:
        print(f"env alone, start cache {rate['env_cached']:6.0f} steps/s   ({cfg.start_cache} settled starts per mode, "
              "filled as it goes, as in discover)")
        print(f"discover / env alone with the start cache = {rate['discover'] / rate['env_cached']:.3f}")


if __name__ == "__main__":
    main()
