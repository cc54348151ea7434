"""Which learner reaches a humanoid behaviour soonest per core-hour here: candidates trained on the same
labelled task for the same CPU time, with learning curves by CPU time, not by env steps.

    python benchmarks/humanoid_pilots.py --out runs/humanoid_pilots --skill balance --minutes 60
    python benchmarks/humanoid_pilots.py --out runs/humanoid_pilots --table      # the curves so far

Candidates (``--candidates``, default all, run one after the other):
  sac       SB3 SAC as ``hirl experts`` trains it: 256 x 256, batch 256, one gradient step per env step
  sac_utd4  the same with one gradient step every 4 env steps (update-to-data 1/4): 4x the env steps per
            CPU-second, fewer updates per step
  tqc       sb3-contrib TQC as its paper sets it up for Humanoid: 5 critics of 3 x 512, 25 quantiles each,
            2 dropped per critic; actor 256 x 256
  crossq    sb3-contrib CrossQ with its defaults (batch-renormalised critics, no target networks, policy
            delay 3, Adam beta1 0.5), which follow its paper
  ppo       SB3 PPO on 8 envs (2,048 steps a rollout, minibatch 64, 10 epochs, 256 x 256), observations and
            rewards normalised by SB3's VecNormalize: cheap per step, many steps

The off-policy candidates keep 400k transitions and start learning after 2,000 (as the humanoid experts here
were trained). The task is the env's own for that behaviour (``hirl.envs.base.SkillTaskWrapper``: the
behaviour's reward, no label in the observation), the one ``hirl experts`` trains on. Each candidate trains in
chunks until its process has spent ``--minutes`` of CPU time on training (``time.process_time``, so other jobs
on the machine slow the wall clock, not the budget); every ``--eval-every`` CPU minutes it is measured on
``--eval-episodes`` seeded episodes with its deterministic action (the evaluation's own time is not charged):
mean return, success (the behaviour's test: >= 200 steps, no fall, the behaviour's velocity), episode length and
falls. Each candidate's directory holds its learner (and replay buffer or normaliser) as of its last measurement
and ``curve.json``; a stopped run continues with the same command (the learner and its buffer, not its random
stream). ``OUT/pilots.md`` is the table: per candidate and measurement, CPU minutes, env steps and the measures,
and for each the CPU minutes to its best return so far.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.logger import Logger

import hirl  # noqa: F401  (registers the envs)
from hirl.envs import make_env
from hirl.envs.base import SkillTaskWrapper, skill_info

ENV = "hirl/MultiHumanoid-v0"
CANDIDATES = ("sac", "sac_utd4", "tqc", "crossq", "ppo")
CHUNK = {"sac": 1000, "sac_utd4": 4000, "tqc": 500, "crossq": 1000, "ppo": 16384}
"""Env steps per training chunk (the budget is checked between chunks)."""
REPLAY = 400_000
"""Replay buffer of the off-policy candidates: more than a pilot of 1-2 CPU hours fills (SAC's default 1M would
only make each saved buffer ~2.5x larger)."""


def task_env(skill: int) -> Any:
    return SkillTaskWrapper(make_env(ENV), skill, label_in_obs=False)


def build(name: str, skill: int, seed: int) -> tuple[Any, Any]:
    """The candidate's learner and, for PPO, its VecNormalize (None otherwise)."""
    common: dict[str, Any] = {"seed": seed, "device": "cpu", "verbose": 0}
    replay: dict[str, Any] = {"buffer_size": REPLAY, "learning_starts": 2000}
    if name in ("sac", "sac_utd4"):
        from stable_baselines3 import SAC

        freq = 1 if name == "sac" else 4
        return SAC("MlpPolicy", task_env(skill), train_freq=freq, gradient_steps=1,
                   policy_kwargs={"net_arch": [256, 256]}, **replay, **common), None
    if name == "tqc":
        from sb3_contrib import TQC

        return TQC("MlpPolicy", task_env(skill), top_quantiles_to_drop_per_net=2,
                   policy_kwargs={"n_critics": 5, "n_quantiles": 25, "net_arch": {"pi": [256, 256],
                                                                                   "qf": [512, 512, 512]}},
                   **replay, **common), None
    if name == "crossq":
        from sb3_contrib import CrossQ

        return CrossQ("MlpPolicy", task_env(skill), **replay, **common), None
    if name == "ppo":
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

        venv = VecNormalize(DummyVecEnv([lambda: task_env(skill)] * 8), gamma=0.99)
        return PPO("MlpPolicy", venv, n_steps=256, batch_size=64, n_epochs=10, gae_lambda=0.95,
                   policy_kwargs={"net_arch": {"pi": [256, 256], "vf": [256, 256]}}, **common), venv
    raise SystemExit(f"humanoid_pilots.py: error: unknown candidate {name!r}; choose from {', '.join(CANDIDATES)}")


def measure(model: Any, norm: Any, skill: int, episodes: int) -> dict[str, float]:
    """The deterministic policy on ``episodes`` seeded episodes of the task (seeds 50000...)."""
    env = task_env(skill)
    rets, succ, lengths, falls = [], [], [], []
    for e in range(episodes):
        obs, _ = env.reset(seed=50_000 + e)
        ret, n, term, trunc, info = 0.0, 0, False, False, {}
        while not (term or trunc):
            o = norm.normalize_obs(obs[None])[0] if norm is not None else obs
            act, _ = model.predict(o, deterministic=True)
            obs, r, term, trunc, info = env.step(act)
            ret, n = ret + float(r), n + 1
        rets.append(ret)
        succ.append(bool(info["skill_success"][skill]))
        lengths.append(n)
        falls.append(bool(term))
    env.close()
    return {"return": float(np.mean(rets)), "success": float(np.mean(succ)), "length": float(np.mean(lengths)),
            "falls": float(np.mean(falls))}


def save(d: Path, model: Any, norm: Any, state: dict[str, Any]) -> None:
    """The learner (+ replay buffer / normaliser) and the curve, each written to a temporary name first."""
    model.save(d / "model.tmp.zip")
    os.replace(d / "model.tmp.zip", d / "model.zip")
    if hasattr(model, "replay_buffer"):  # the off-policy candidates
        model.save_replay_buffer(d / "replay.tmp.pkl")
        os.replace(d / "replay.tmp.pkl", d / "replay.pkl")
    if norm is not None:
        norm.save(str(d / "vecnormalize.tmp.pkl"))
        os.replace(d / "vecnormalize.tmp.pkl", d / "vecnormalize.pkl")
    (d / "curve.tmp.json").write_text(json.dumps(state, indent=1))
    os.replace(d / "curve.tmp.json", d / "curve.json")


def load(d: Path, name: str, skill: int, seed: int) -> tuple[Any, Any, dict[str, Any]]:
    model, norm = build(name, skill, seed)
    state: dict[str, Any] = {"candidate": name, "skill": skill, "seed": seed, "cpu_s": 0.0, "points": []}
    if (d / "curve.json").exists() and (d / "model.zip").exists():
        state = json.loads((d / "curve.json").read_text())
        if state["skill"] != skill or state["seed"] != seed:
            raise SystemExit(f"humanoid_pilots.py: error: {d} holds skill {state['skill']} seed {state['seed']}; "
                             "use another --out or the same --skill and --seed")
        env = model.get_env()
        if norm is not None:
            from stable_baselines3.common.vec_env import VecNormalize

            norm = VecNormalize.load(str(d / "vecnormalize.pkl"), norm.venv)
            env = norm
        model = type(model).load(d / "model.zip", env=env, device="cpu")
        if (d / "replay.pkl").exists():
            model.load_replay_buffer(d / "replay.pkl")
    return model, norm, state


def run(name: str, args: argparse.Namespace, skill: int) -> None:
    d = Path(args.out) / name
    d.mkdir(parents=True, exist_ok=True)
    model, norm, state = load(d, name, skill, args.seed)
    model.set_logger(Logger(folder=None, output_formats=[]))  # no log files (SB3's default: a new temp dir per learn)
    budget, every = 60.0 * args.minutes, 60.0 * args.eval_every
    def after(cpu_s: float) -> float:  # the next multiple of --eval-every (a chunk may run past one)
        return (int(cpu_s // every) + 1) * every

    next_eval = after(state["cpu_s"]) if state["points"] else 0.0
    while True:
        if state["cpu_s"] >= next_eval:
            t = time.perf_counter()
            m = measure(model, norm, skill, args.eval_episodes)
            point = {"cpu_min": round(state["cpu_s"] / 60, 2), "env_steps": int(model.num_timesteps), **m}
            state["points"].append(point)
            save(d, model, norm, state)
            print(f"{name:9s} {point['cpu_min']:6.1f} CPU min {point['env_steps']:8d} steps  return "
                  f"{m['return']:8.1f}  success {m['success']:.2f}  length {m['length']:6.1f}  falls {m['falls']:.2f}  "
                  f"(measured in {time.perf_counter() - t:.0f} s)", flush=True)
            next_eval = after(state["cpu_s"])
        if state["cpu_s"] >= budget:
            break
        t = time.process_time()
        model.learn(CHUNK[name], reset_num_timesteps=False)
        state["cpu_s"] += time.process_time() - t
    if state["points"][-1]["cpu_min"] * 60 < state["cpu_s"] - 1:  # the budget's end, measured once
        m = measure(model, norm, skill, args.eval_episodes)
        state["points"].append({"cpu_min": round(state["cpu_s"] / 60, 2), "env_steps": int(model.num_timesteps), **m})
        save(d, model, norm, state)


def table(out: Path) -> str:
    lines = ["| candidate | CPU min | env steps | return | success | length | falls |", "|---|---|---|---|---|---|---|"]
    best_lines = []
    for name in CANDIDATES:
        f = out / name / "curve.json"
        if not f.exists():
            continue
        pts = json.loads(f.read_text())["points"]
        for p in pts:
            lines.append(f"| {name} | {p['cpu_min']:.1f} | {p['env_steps']} | {p['return']:.1f} | {p['success']:.2f} | "
                         f"{p['length']:.0f} | {p['falls']:.2f} |")
        if pts:
            b = max(pts, key=lambda p: p["return"])
            best_lines.append(f"{name}: best return {b['return']:.1f} at {b['cpu_min']:.1f} CPU min "
                              f"({b['env_steps']} env steps), success {b['success']:.2f}")
    return "\n".join([*lines, "", *best_lines]) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="runs/humanoid_pilots")
    ap.add_argument("--skill", default="balance", help="forward, backward or balance")
    ap.add_argument("--candidates", nargs="+", default=list(CANDIDATES), choices=CANDIDATES)
    ap.add_argument("--minutes", type=float, default=60.0, help="CPU minutes of training per candidate")
    ap.add_argument("--eval-every", type=float, default=5.0, help="CPU minutes between measurements")
    ap.add_argument("--eval-episodes", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--table", action="store_true", help="only write the table of what has run")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    names = skill_info(make_env(ENV)).skill_names
    if args.skill not in names:
        raise SystemExit(f"humanoid_pilots.py: error: --skill {args.skill!r}: choose one of {', '.join(names)}")
    if not args.table:
        for name in args.candidates:
            run(name, args, names.index(args.skill))
    out.mkdir(parents=True, exist_ok=True)
    text = table(out)
    (out / "pilots.md").write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
