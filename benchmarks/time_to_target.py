"""Time to a result: for each candidate setting, the env steps and the CPU time until discovery first meets
its target, on the gripper-pusher, Reacher-2 and held-out cells, several seeds each, side by side in one run.

    python benchmarks/time_to_target.py        # gripper, reacher2; seeds 0 1 2; default steps20k steps40k
    python benchmarks/time_to_target.py --envs reacher2 --candidates steps300k bc3k_steps300k --target 0.95

Each (env, candidate, seed) trains in its own process, two at a time (one core and one torch thread each), so
every candidate meets the same machine. A run is scored after its set-up (env step 0: the E-step, g(i|s), the
BC warm start), then at ``--first`` env steps and each doubling of it, and where its budget ends, on
``--episodes`` deterministic episodes per intention and start. Its clock is its own process's CPU time: the
trainer's construction and its learn() calls, not its scoring.

The target: every skill's matched success >= ``--target``. Each evaluation also gives the off-diagonal (the
worst rate at which a matched option does a skill it is not matched to) and, on an env whose skills chain
into a full task (the gripper-pusher), the learned switch: the options chained by argmax g(i|s) alone, no
high-level training, on the full task (what composition starts from).

Budgets matter beyond where a run stops: the instance noise anneals over a share of ``steps``
(``noise_anneal``), so "steps40k" is a run whose whole schedule is 40k, not the 100k run looked at early.
Prints one row per candidate: the runs at the target, the median env steps and CPU s to it, the final worst
skill, off-diagonal and learned switch; ``--json FILE`` keeps every evaluation.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from hirl.config import MAIN_JOB_KWARGS, RunConfig

_MAIN = RunConfig()
ENVS: dict[str, dict[str, Any]] = {
    # the main job's discovery (hirl run's defaults), on its demos
    "gripper": {"env": _MAIN.env, "env_kwargs": MAIN_JOB_KWARGS[_MAIN.env],
                "demos": ["--episodes", str(_MAIN.episodes), "--end-on-success", *map(str, _MAIN.end_on_success),
                          "--after-success", str(_MAIN.after_success)],
                "discover": {"intentions": _MAIN.intentions, "lambda_i": _MAIN.lambda_i, "bc_steps": _MAIN.bc_steps,
                             "steps": _MAIN.steps}},
    # the documented Reacher-2 (benchmarks/sweeps/reacher2.toml's default trial, on its demos)
    "reacher2": {"env": "hirl/MultiReacher-v0", "env_kwargs": {"num_targets": 2},
                 "demos": ["--episodes", "200"],
                 "discover": {"intentions": 2, "steps": 1_000_000}},
    # held-out cells (none picked a setting compared here): the point mass's documented demos and budget, the
    # robustness table's all-demos Reacher-3 to -6 (benchmarks/sweeps/robustness.toml) and Meta-World's drawer
    # (benchmarks/sweeps/metaworld_drawer.toml)
    "pointmass": {"env": "hirl/PointMass-v0", "env_kwargs": {}, "demos": ["--episodes", "100"],
                  "discover": {"intentions": 2, "steps": 150_000}},
    **{f"reacher{n}": {"env": "hirl/MultiReacher-v0", "env_kwargs": {"num_targets": n},
                       "demos": ["--episodes", str(100 * n)], "discover": {"intentions": n, "steps": 500_000 * n}}
       for n in (3, 4, 5, 6)},
    "drawer": {"env": "hirl/MetaWorldDrawer-v0", "env_kwargs": {},
               "demos": ["--episodes", "100", "--end-on-success", "0", "--after-success", "10"],
               "discover": {"intentions": 2, "steps": 150_000}},
}
"""Each env's demos (``hirl demos`` arguments, seed 0) and its discover settings as documented."""

CANDIDATES: dict[str, dict[str, Any]] = {
    "default": {},
    "steps20k": {"steps": 20_000},
    "steps30k": {"steps": 30_000},
    "steps40k": {"steps": 40_000},
    "steps300k": {"steps": 300_000},
    "bc3k": {"bc_steps": 3000},
    "bc3k_steps300k": {"bc_steps": 3000, "steps": 300_000},
    "steps100k": {"steps": 100_000},
    "bc3k_steps100k": {"bc_steps": 3000, "steps": 100_000},
    "bc10k": {"bc_steps": 10_000},
    "nsteps512": {"n_steps": 512},
    "epochs5": {"n_epochs": 5, "batch_size": 512},
}
"""Overrides of each env's settings (a candidate that sets ``steps`` changes the budget and the schedule)."""


def make_demos(work: Path, name: str) -> Path:
    spec = ENVS[name]
    path = work / f"{name}_demos.hdf5"
    if not path.exists():
        subprocess.run([sys.executable, "-m", "hirl.cli", "demos", "--env", spec["env"], "--env-kwargs",
                        json.dumps(spec["env_kwargs"]), "--seed", "0", "--out", str(path), "--no-progress",
                        *spec["demos"]], check=True)
    return path


def reference(work: Path, name: str, episodes: int) -> Path:
    from hirl.evaluate import read_reference_returns, write_reference_returns

    spec = ENVS[name]
    path = work / f"{name}_reference.json"
    if read_reference_returns(path, spec["env"], spec["env_kwargs"], eval_episodes=episodes) is None:
        write_reference_returns(path, spec["env"], spec["env_kwargs"], eval_episodes=episodes)
    return path


def off_diagonal(m: dict[str, Any]) -> float:
    """The worst rate at which a matched option does a skill it is not matched to (0 where none is matched)."""
    S, matched = m["success_matrix"], m["matched_intention"]
    return max((S[p][k] for k2, p in enumerate(matched) if p is not None
                for k in range(len(matched)) if k != k2), default=0.0)


def one_run(job: dict[str, Any]) -> dict[str, Any]:
    """Train one (env, candidate, seed), scoring it every ``every`` env steps; -> its evaluations."""
    import torch

    from hirl.config import DiscoverConfig, config_from_dict
    from hirl.demos import load_demos
    from hirl.envs import full_task_of, make_env
    from hirl.evaluate import read_reference_returns, score
    from hirl.options.trainer import IntentionGAN
    from hirl.switching import learned_switch

    torch.set_num_threads(1)
    spec = ENVS[job["env"]]
    values = {**spec["discover"], **CANDIDATES[job["candidate"]], "demos": job["demos"], "out": job["out"],
              "env": spec["env"], "env_kwargs": json.dumps(spec["env_kwargs"]), "seed": job["seed"],
              "progress": False, "eval_episodes": 0, "checkpoint_every": 10**9, "force": True}
    cfg = config_from_dict(DiscoverConfig, values, source="time_to_target")
    probe = make_env(spec["env"], **spec["env_kwargs"])
    demos = load_demos(cfg.demos, env=probe)
    probe.close()
    chained = full_task_of(spec["env"]) is not None
    ref = read_reference_returns(Path(job["reference"]), spec["env"], spec["env_kwargs"],
                                 eval_episodes=job["episodes"])
    t0 = time.process_time()
    gan = IntentionGAN(config=cfg, demos=demos, env_id=spec["env"], env_kwargs=spec["env_kwargs"])
    clock = time.process_time() - t0
    evals = []
    at = job["first"]
    while True:
        t0 = time.process_time()
        todo = min(at, cfg.steps) - gan.learner.num_timesteps if evals else 0
        gan.learn(steps=max(todo, 0), progress=False, checkpoint=False)  # (steps=0: the set-up only)
        clock += time.process_time() - t0
        if evals:
            at *= 2
        lib = gan.to_library()
        m = score(lib, episodes=job["episodes"], demos=demos, reference=ref)
        evals.append({"env_steps": int(gan.learner.num_timesteps), "cpu_s": round(clock, 1),
                      "per_skill_success": m["per_skill_success"], "off_diagonal": off_diagonal(m),
                      "segmentation_nmi": m.get("segmentation_nmi")})
        if chained and lib.prior is not None:  # the options chained by g alone on the full task
            evals[-1]["learned_switch"] = learned_switch(lib, episodes=job["episodes"])["learned_switch_success"]
        print(f"  {job['env']} {job['candidate']} seed {job['seed']}: {evals[-1]['env_steps']} env steps, "
              f"{clock:.0f} s, per skill {[round(s, 2) for s in m['per_skill_success']]}, "
              f"off-diagonal {evals[-1]['off_diagonal']:.2f}"
              + (f", learned switch {evals[-1]['learned_switch']:.2f}" if "learned_switch" in evals[-1] else ""),
              flush=True)
        if gan.learner.num_timesteps >= cfg.steps:
            break
    return {**{k: job[k] for k in ("env", "candidate", "seed")}, "evals": evals}


def first_at_target(evals: list[dict[str, Any]], target: float) -> dict[str, Any] | None:
    return next((e for e in evals if min(e["per_skill_success"]) >= target), None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", nargs="+", default=["gripper", "reacher2"], choices=list(ENVS))
    ap.add_argument("--candidates", nargs="+", default=["default", "steps20k", "steps40k"], choices=list(CANDIDATES))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--first", type=int, default=10_240, help="env steps at the first evaluation after set-up; "
                    "then each doubling of it and the budget's end")
    ap.add_argument("--reacher-first", type=int, default=102_400, help="the same, on the Reachers")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per intention and start at each evaluation")
    ap.add_argument("--target", type=float, default=0.9, help="every skill's matched success at least this")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--work", type=Path, default=Path("runs/time_to_target"))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    jobs = []
    for name in args.envs:
        demos = make_demos(args.work, name)
        ref = reference(args.work, name, args.episodes)
        for cand in args.candidates:
            for seed in args.seeds:
                jobs.append({"env": name, "candidate": cand, "seed": seed, "demos": str(demos), "reference": str(ref),
                             "out": str(args.work / f"{name}_{cand}_s{seed}"), "episodes": args.episodes,
                             "first": args.reacher_first if name.startswith("reacher") else args.first})
    with mp.get_context("spawn").Pool(args.workers, maxtasksperchild=1) as pool:
        results = pool.map(one_run, jobs, chunksize=1)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    print(f"\ntarget: every skill >= {args.target}; CPU seconds of each run's own process (E-step and training, "
          f"not its scoring), {args.workers} runs side by side")
    print("| env | candidate | budget | runs at target | env steps to target (median) | CPU s to target (median) "
          "| final per skill (worst, over seeds) | final off-diagonal (worst) | final learned switch (per seed) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.envs:
        for cand in args.candidates:
            rs = [r for r in results if r["env"] == name and r["candidate"] == cand]
            hits = [h for h in (first_at_target(r["evals"], args.target) for r in rs) if h is not None]
            budget = {**ENVS[name]["discover"], **CANDIDATES[cand]}["steps"]
            steps = f"{statistics.median(h['env_steps'] for h in hits):.0f}" if hits else "-"
            cpu = f"{statistics.median(h['cpu_s'] for h in hits):.0f}" if hits else "-"
            worst = min(min(r["evals"][-1]["per_skill_success"]) for r in rs)
            off = max(r["evals"][-1]["off_diagonal"] for r in rs)
            switch = ", ".join(f"{r['evals'][-1]['learned_switch']:.2f}" for r in rs
                               if "learned_switch" in r["evals"][-1]) or "-"
            print(f"| {name} | {cand} | {budget} | {len(hits)}/{len(rs)} | {steps} | {cpu} | {worst:.2f} | {off:.2f} "
                  f"| {switch} |")


if __name__ == "__main__":
    main()
