"""Why an intention fails a locomotion behaviour's test: falls, too slow, or too short, episode by episode.

    python benchmarks/locomotion_failures.py runs/walker3/eval_post_b/library --intention 0 --skill forward

The walker's and humanoid's tests (``hirl/envs/locomotion.py``) pass an episode that lives >= 200 steps
without a fall and keeps the behaviour's mean velocity (forward: mean x velocity >= ``speed``). The
scoring tables give the pass rate only; this runs the option library's intention deterministically on the
scoring episodes with the scoring's own batched rollouts (seeds ``--seed`` ..., as ``hirl discover``
scores, so the pass count is the table's) and sorts each episode into: passed; fell (ended before the
time limit: the env found the body unhealthy); lived but too slow (backward: not backward enough;
balance: moving); other (jump: too few steps in the air). Mean x velocity is from the body's x position
(first to last step). Printed per episode: its length,
mean x velocity and that behaviour's return, then the counts and the mean velocity of each kind.
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

import hirl  # noqa: F401
from hirl.envs.base import skill_info
from hirl.evaluate import run_policy_batch
from hirl.options.library import OptionLibrary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("library", help="an option library directory (hirl discover's LIBRARY)")
    ap.add_argument("--intention", type=int, required=True)
    ap.add_argument("--skill", required=True, help="the behaviour to test it on (forward, backward, jump, balance)")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=10_000)
    ap.add_argument("--stochastic", action="store_true", help="sample actions instead of the policy's mean")
    args = ap.parse_args()
    lib = OptionLibrary.load(args.library)
    env = lib.make_env()
    base = env.unwrapped
    names = skill_info(env).skill_names
    if args.skill not in names:
        raise SystemExit(f"--skill {args.skill!r}: {lib.env_id} has {list(names)}")
    k = names.index(args.skill)
    if not 0 <= args.intention < lib.num_options:
        raise SystemExit(f"--intention {args.intention}: the library has {lib.num_options} intentions")
    code = lib.intention.encode(args.intention)
    r = run_policy_batch(lib.make_env, lambda o, c: lib.act_codes(o, c, deterministic=not args.stochastic),
                         [code], args.episodes, args.seed)  # the scoring's own rollouts (same batching)
    limit = base.spec.max_episode_steps if base.spec is not None else None
    kinds: Counter[str] = Counter()
    speed: dict[str, list[float]] = {}
    for e in range(args.episodes):
        path = r.effector[0, e]
        path = path[~np.isnan(path[:, 0])]  # (x, z) of the body each step
        t = len(path)
        vx = (path[-1, 0] - path[0, 0]) / (max(t - 1, 1) * base.dt)
        fell = limit is None or t < limit  # ended before the time limit: the env found it unhealthy
        if r.success[0, e, k]:
            kind = "passed"
        elif fell:
            kind = "fell"
        elif args.skill in ("forward", "backward"):
            kind = "lived, too slow"
        elif args.skill == "balance":
            kind = "lived, moving"
        else:
            kind = "lived, other"
        kinds[kind] += 1
        speed.setdefault(kind, []).append(vx)
        print(f"episode {args.seed + e}: {t:4d} steps, mean x velocity {vx:5.2f} m/s, {args.skill} return "
              f"{r.returns[0, e, k]:7.0f}  {kind}")
    print(f"\n{lib.env_id}, intention {args.intention} on {args.skill} (test speed {base.speed} m/s), "
          f"{args.episodes} {'stochastic' if args.stochastic else 'deterministic'} episodes:")
    for kind, n in kinds.most_common():
        print(f"  {kind:16s} {n:3d}   mean x velocity {np.mean(speed[kind]):.2f} m/s")


if __name__ == "__main__":
    main()
