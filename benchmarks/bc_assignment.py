"""Which intention does the behaviour-cloning term train on each demonstrated skill, at a checkpoint?

    python benchmarks/bc_assignment.py runs/walker3/pc0.2_h256/config.json runs/walker3/pc0.2_h256/checkpoint.pt

For both BC code modes (``--bc-codes posterior``: argmax p(i|s,a); ``policy``: the intention whose policy
explains the pair best, hard EM) prints, per hidden skill of the demo file, the share of its pairs each
intention is given, and the NMI of that assignment with the labels. A mode whose rows are near uniform
(NMI ~0) trains every intention on every skill: BC then pulls the intentions together, not apart.
The labels are read only to score. The checkpoint is loaded into a scratch folder; nothing is written
next to it.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
from sklearn.metrics import normalized_mutual_info_score as nmi

from hirl.config import DiscoverConfig, config_from_dict
from hirl.demos import load_demos
from hirl.options.trainer import IntentionGAN


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("config", type=Path, help="the run's config.json")
    ap.add_argument("checkpoint", type=Path, help="its checkpoint.pt")
    ap.add_argument("--demos", type=Path, default=None, help="demo file (default: the config's)")
    args = ap.parse_args()
    values = json.loads(args.config.read_text())
    with tempfile.TemporaryDirectory() as tmp:
        values.update(out=tmp, resume=False, force=True, progress=False)
        if args.demos is not None:
            values["demos"] = str(args.demos)
        cfg = config_from_dict(DiscoverConfig, values, source=str(args.config))
        demos = load_demos(cfg.demos)
        if not (demos.labels >= 0).all():
            raise SystemExit(f"{cfg.demos}: has no hidden skill labels to score against")
        gan = IntentionGAN(config=cfg, demos=demos)
        gan.load_checkpoint(args.checkpoint)
        k = gan.space.num_intentions
        print(f"{args.checkpoint}: {gan.learner.num_timesteps} env steps, {len(demos.labels)} pairs, "
              f"this run's BC codes: {cfg.bc_codes or 'default'}")
        for mode in ("posterior", "policy"):
            got = gan.bc.demo_assignments(mode)
            print(f"\n{mode}: NMI with the skills {nmi(demos.labels, got):.2f}")
            for skill in np.unique(demos.labels):
                share = np.bincount(got[demos.labels == skill], minlength=k) / (demos.labels == skill).sum()
                name = demos.skill_names[skill] if skill < len(demos.skill_names) else skill
                print(f"  {name}: " + "  ".join(f"i{i} {v:.2f}" for i, v in enumerate(share)))


if __name__ == "__main__":
    main()
