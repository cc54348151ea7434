"""Long-run memory: resident set size (RSS) over a long discover run, and over a compose run.

    python benchmarks/memory.py [--env hirl/MultiReacher-v0] [--steps 1000000] [--compose-steps 200000]

Runs one ``IntentionGAN.learn`` (PPO, the defaults: BC term, tensorboard logging, periodic checkpoints)
and samples this process's RSS every rollout; then composes a library of the point mass over its chained
task and samples again. Prints RSS at 10 %, 50 % and 100 % of each run, the growth from 10 % to 100 %, and
that growth per million env steps (flat = no leak from logging, history or buffers; the training history
keeps a few numbers per episode, a few MB per million steps, which this measures too).
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
from pathlib import Path

import numpy as np
import torch

import hirl  # noqa: F401
from hirl.config import ComposeConfig, DiscoverConfig
from hirl.demos import collect_demos, load_demos, write_demos


def rss_mb() -> float:
    """Current resident set size of this process in MB (Linux /proc; peak RSS elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def summarise(name: str, samples: list[tuple[int, float]], total: int) -> dict[str, float]:
    steps = np.array([s for s, _ in samples], float)
    if not samples:
        raise SystemExit(f"{name}: no rollout ended within {total} env steps; give it a budget of several rollouts")
    rss = np.array([r for _, r in samples])
    at = {f: float(rss[min(np.searchsorted(steps, f * total), len(rss) - 1)]) for f in (0.1, 0.5, 1.0)}
    growth = at[1.0] - at[0.1]
    per_m = growth / max(0.9 * total, 1) * 1e6
    print(f"{name}: RSS {at[0.1]:.0f} MB at 10 %, {at[0.5]:.0f} MB at 50 %, {at[1.0]:.0f} MB at 100 % "
          f"of {total} steps; growth 10 -> 100 %: {growth:+.1f} MB ({per_m:+.1f} MB per million steps)")
    return {"rss_10": at[0.1], "rss_50": at[0.5], "rss_100": at[1.0], "growth_mb": growth, "per_million": per_m}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="hirl/MultiReacher-v0")
    ap.add_argument("--env-kwargs", default='{"num_targets": 2}')
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--compose-steps", type=int, default=200_000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    kw = json.loads(args.env_kwargs)
    out: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        write_demos(t / "d.hdf5", collect_demos(args.env, env_kwargs=kw, episodes=40, seed=0, progress=False),
                    env_id=args.env, env_kwargs=kw)
        from stable_baselines3.common.callbacks import BaseCallback

        from hirl.options.trainer import IntentionGAN

        dsamples: list[tuple[int, float]] = []

        class Probe(BaseCallback):
            """RSS after each rollout, once hirl's callback has updated D and the posterior."""

            def _on_step(self) -> bool:
                return True

            def _on_rollout_end(self) -> None:
                dsamples.append((int(self.model.num_timesteps), rss_mb()))

        cfg = DiscoverConfig(demos=t / "d.hdf5", out=t / "run", steps=args.steps, progress=False, eval_episodes=0,
                             checkpoint_every=100_000)
        gan = IntentionGAN(config=cfg, demos=load_demos(t / "d.hdf5"))
        gan.learn(callback=Probe())
        out["discover"] = summarise(f"discover {args.env}", dsamples, args.steps)

        from hirl.hierarchy import compose

        write_demos(t / "pm.hdf5", collect_demos("hirl/PointMass-v0", episodes=40, seed=0, progress=False),
                    env_id="hirl/PointMass-v0")
        pm = DiscoverConfig(demos=t / "pm.hdf5", out=t / "pm", steps=10_000, progress=False, eval_episodes=0)
        IntentionGAN(config=pm, demos=load_demos(t / "pm.hdf5")).learn().to_library().save(t / "pm" / "library")
        samples: list[tuple[int, float]] = []

        class ComposeProbe(BaseCallback):
            """RSS after each high-level rollout, at the env steps the options ran so far."""

            def __init__(self) -> None:
                super().__init__()
                self.env_steps = 0

            def _on_step(self) -> bool:
                self.env_steps += sum(int(i.get("option_steps", 1)) for i in self.locals["infos"])
                return True

            def _on_rollout_end(self) -> None:
                samples.append((self.env_steps, rss_mb()))

        compose(ComposeConfig(library=t / "pm" / "library", out=t / "c", steps=args.compose_steps, progress=False,
                              eval_episodes=0, checkpoint_every=50_000), callback=ComposeProbe())
        out["compose"] = summarise("compose hirl/PointMass-v0", samples, args.compose_steps)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
