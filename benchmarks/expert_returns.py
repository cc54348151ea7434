"""Training-episode returns of `hirl experts` SAC runs, from their checkpoints (a figure).

    python benchmarks/expert_returns.py OUT.png DIR/forward.ckpt [DIR/balance.ckpt ...]

Each checkpoint (with or without its replay buffer) keeps the return of every training episode and the
env step it ended at; this plots their mean over 50 episodes against env steps and prints, per run, the
episodes, the mean of the last 50 and the step count. Made benchmarks/results/humanoid_experts_returns.png.
"""

from __future__ import annotations

import json
import sys

import matplotlib
import numpy as np

from hirl.checkpoint import load_checkpoint
from hirl.experts import CHECKPOINT_KIND

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def main() -> None:
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    out, paths = sys.argv[1], sys.argv[2:]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for path in paths:
        ck = load_checkpoint(path, kind=CHECKPOINT_KIND)
        returns, steps = (np.asarray(x) for x in json.loads(ck["returns"]))
        w = min(50, len(returns))
        name = path.rsplit("/", 1)[-1].split(".")[0]
        ax.plot(steps[w - 1:] / 1e3, np.convolve(returns, np.ones(w) / w, mode="valid"),
                label=f"{name} ({len(returns)} episodes)")
        print(f"{name}: {len(returns)} episodes, last {w} mean return {returns[-w:].mean():.1f}, "
              f"{int(ck['num_timesteps'])} env steps")
    ax.set_xlabel("SAC env steps (thousands)")
    ax.set_ylabel("training episode return (mean of 50)")
    ax.set_title(f"{ck['env_id']} SAC experts")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main()
