"""Where the discover loop's time goes: one IntentionGAN.learn under cProfile, split into its parts.

    python benchmarks/discover_profile.py                                   # Reacher-2, 40k env steps
    python benchmarks/discover_profile.py --env hirl/GripperPusher-v0 --steps 20000

Every setting at its default (BC term on, state-dependent intentions). Parts, by the cumulative time of the
functions that do them (each part's own callees included, the parts disjoint):
  setup        before the loop: the E-step's labels of the demos and g(i|s) (a fixed cost per run)
  env          the vec env's step_wait (the simulator, the intention wrapper, g's option ends)
  policy       the policy's forward pass while collecting rollouts (hirl's FoldedBCPolicy.forward)
  ppo update   SB3's train(): the PPO epochs, the folded BC rows included
  D, posterior the discriminator's and the posterior's updates
  relabel      the learned reward written into the rollout buffer
  other        the rest (callbacks, logging, the rollout buffer, the progress of the loop)
The BC term rides in PPO's minibatch forward, so the profiler cannot see it apart: its cost is the update's
time with the term on less the same run's with ``bc_coef=0`` (run second, same seed and budget).
Prints the share of each and the env steps per second of the whole loop.
"""

from __future__ import annotations

import argparse
import cProfile
import inspect
import json
import pstats
import tempfile
import time
from pathlib import Path

import torch

from hirl.config import DiscoverConfig
from hirl.demos import collect_demos, load_demos, write_demos
from hirl.options.policies import FoldedBCPolicy
from hirl.options.trainer import IntentionGAN


def _policy_forward(stats: pstats.Stats) -> float:
    """Cumulative seconds of the policy's forward pass: hirl's (FoldedBCPolicy.forward, which runs SB3's where
    it does not run its own), else SB3's ActorCriticPolicy.forward."""
    file, line = inspect.getsourcefile(FoldedBCPolicy.forward), inspect.getsourcelines(FoldedBCPolicy.forward)[1]
    hirl_forward = sum(ct for (f, ln, name), (_, _, _, ct, _) in stats.stats.items()  # type: ignore[attr-defined]
                       if f == file and ln == line and name == "forward")
    return hirl_forward or _cum(stats, "common/policies.py", "forward")


def _cum(stats: pstats.Stats, file: str, func: str, caller: tuple[str, str] | None = None) -> float:
    """Cumulative seconds of ``file:func`` (only the calls from ``caller`` = (file, func) when given)."""
    total = 0.0
    for (f, _, name), (_, _, _, ct, callers) in stats.stats.items():  # type: ignore[attr-defined]
        if not (f.endswith(file) and name == func):
            continue
        if caller is None:
            total += ct
        else:
            total += sum(v[3] for (cf, _, cn), v in callers.items() if cf.endswith(caller[0]) and cn == caller[1])
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="hirl/MultiReacher-v0")
    ap.add_argument("--env-kwargs", default=None, help='JSON; default: {"num_targets": 2} for the Reacher')
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--steps", type=int, default=40_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    kw = json.loads(args.env_kwargs) if args.env_kwargs else ({"num_targets": 2} if "Reacher" in args.env else {})
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "demos.hdf5"
        write_demos(path, collect_demos(args.env, env_kwargs=kw, episodes=args.episodes, seed=0, progress=False),
                    env_id=args.env, env_kwargs=kw)
        demos = load_demos(path)
        runs = {}
        for tag, extra in (("default", {}), ("bc off", {"bc_coef": 0.0})):
            cfg = DiscoverConfig(demos=path, out=Path(tmp) / tag.replace(" ", "_"), steps=args.steps, seed=args.seed,
                                 progress=False, eval_episodes=0, intentions=len(demos.skill_names), **extra)
            gan = IntentionGAN(config=cfg, demos=demos)
            prof = cProfile.Profile()
            t0 = time.perf_counter()
            prof.enable()
            gan.learn()
            prof.disable()
            runs[tag] = (pstats.Stats(prof), time.perf_counter() - t0, int(gan.learner.num_timesteps))
    stats, wall, steps = runs["default"]
    total = _cum(stats, "trainer.py", "learn")
    parts = {
        "setup": _cum(stats, "structure.py", "infer_structure"),
        "env": _cum(stats, "dummy_vec_env.py", "step_wait"),
        "policy": _policy_forward(stats),
        "ppo update": _cum(stats, "ppo.py", "train"),
        "D, posterior": _cum(stats, "trainer.py", "update_networks"),
        "relabel": _cum(stats, "reward.py", "__call__"),
    }
    parts["other"] = total - sum(parts.values())
    bc = parts["ppo update"] - _cum(runs["bc off"][0], "ppo.py", "train")
    print(f"{args.env} {kw}: {steps} env steps in {wall:.1f} s under the profiler ({steps / wall:.0f} steps/s; "
          "the profiler itself slows the loop)")
    for name, sec in parts.items():
        print(f"  {name:<13}{sec:7.1f} s  {sec / total:6.1%}")
        if name == "ppo update":
            print(f"    {'bc term':<11}{bc:7.1f} s  {bc / total:6.1%}  (the update with the term less without it)")
    loop = total - parts["setup"]
    print("  the loop alone (without setup): " + ", ".join(
        f"{n} {sec / loop:.0%}" for n, sec in parts.items() if n != "setup"))


if __name__ == "__main__":
    main()
