"""The discover loop with its envs in this process (``vec_env = "dummy"``, the default) against one process per
env (``"subproc"``), side by side in one run, by wall clock.

    python benchmarks/vec_env_speed.py [--env hirl/GripperPusher-v0] [--demos 50] [--rounds 8] [--n-envs 2]

Both learners are hirl's IntentionGAN with every default but ``vec_env``, on the same demos, seed and E-step
(made once, copied to both runs). They advance in lockstep, one chunk (two rollouts) each in turn, so a drift in
the machine's speed hits both alike; the first chunk (the set-up, the start cache filling) is not timed. Wall
clock, because a subprocess env's time is not this process's CPU time. Prints each learner's env steps/s, the
median of the per-round ratios subproc / dummy and its quartiles, and the same for the vec envs stepped alone
with random actions. Pause other jobs: the subprocess envs need the second core.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

import hirl  # noqa: F401
from hirl.config import MAIN_JOB_KWARGS, DiscoverConfig, RunConfig
from hirl.demos import collect_demos, load_demos, write_demos
from hirl.envs import full_task_of
from hirl.options.learners import make_intention_env
from hirl.options.structure import ESTEP_FILE
from hirl.options.trainer import IntentionGAN


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="hirl/GripperPusher-v0")
    ap.add_argument("--env-kwargs", default=json.dumps(MAIN_JOB_KWARGS["hirl/GripperPusher-v0"]))
    ap.add_argument("--demos", type=int, default=50, help="demo episodes to discover from")
    ap.add_argument("--rounds", type=int, default=8, help="timed rounds (each learner one chunk per round)")
    ap.add_argument("--n-envs", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(1)
    kw = json.loads(args.env_kwargs)
    tmp = Path(tempfile.mkdtemp())
    demos_path = tmp / "demos.hdf5"
    main_job = RunConfig()  # the main job's demos: the grasp demos end after their hold, as `hirl run` records them
    chained = full_task_of(args.env) is not None
    write_demos(demos_path, collect_demos(args.env, env_kwargs=kw, episodes=args.demos, seed=0, progress=False,
                                          end_on_success=tuple(main_job.end_on_success) if chained else (),
                                          after_success=main_job.after_success),
                env_id=args.env, env_kwargs=kw)
    demos = load_demos(demos_path)
    cfg = DiscoverConfig(demos=demos_path, out=tmp / "dummy", env=args.env, env_kwargs=json.dumps(kw),
                         n_envs=args.n_envs, progress=False, eval_episodes=0, checkpoint_every=10**9)
    chunk = 2 * cfg.n_steps * args.n_envs
    steps = (args.rounds + 1) * chunk
    gans: dict[str, IntentionGAN] = {}
    for kind in ("dummy", "subproc"):
        out = tmp / kind
        if gans:  # the same E-step for both (it is cached in the run's folder under its settings' key)
            out.mkdir()
            shutil.copy(tmp / "dummy" / ESTEP_FILE, out / ESTEP_FILE)
        gans[kind] = IntentionGAN(config=dataclasses.replace(cfg, out=out, vec_env=kind, steps=steps),
                                  demos=demos)
    space = gans["dummy"].space
    cache = (cfg.start_cache, cfg.seed + 1)
    fns = [lambda: make_intention_env(args.env, kw, space, start_cache=cache)] * args.n_envs
    alone: dict[str, VecEnv] = {"dummy": DummyVecEnv(fns), "subproc": SubprocVecEnv(fns)}
    rng = np.random.default_rng(0)
    for v in alone.values():
        v.seed(0)
        v.reset()
    box = alone["dummy"].action_space
    assert isinstance(box, gym.spaces.Box)
    low, high = box.low, box.high

    def step_alone(v: VecEnv) -> None:
        for _ in range(chunk // args.n_envs):
            v.step(rng.uniform(low, high, (args.n_envs, len(low))).astype(np.float32))

    learners = {**{f"discover, {k}": (lambda g=g: g.learn(steps=chunk, progress=False, checkpoint=False))
                   for k, g in gans.items()},
                **{f"env alone, {k}": (lambda v=v: step_alone(v)) for k, v in alone.items()}}
    secs: dict[str, list[float]] = {k: [] for k in learners}
    for r in range(args.rounds + 1):
        for key, run in learners.items():
            t = time.perf_counter()
            run()
            if r:
                secs[key].append(time.perf_counter() - t)
    for v in alone.values():
        v.close()
    print(f"env {args.env} {kw}, {args.n_envs} envs, {args.demos} demos, {args.rounds} timed rounds of {chunk} "
          "env steps each, 1 torch thread, wall clock")
    for key, s in secs.items():
        print(f"  {key:<20} {args.rounds * chunk / sum(s):7.0f} env steps/s")
    for what in ("discover", "env alone"):
        ratio = np.array(secs[f"{what}, dummy"]) / np.array(secs[f"{what}, subproc"])
        print(f"{what}: subproc / dummy = {np.median(ratio):.3f} (median over rounds; quartiles "
              f"{np.percentile(ratio, 25):.3f}-{np.percentile(ratio, 75):.3f})")


if __name__ == "__main__":
    main()
