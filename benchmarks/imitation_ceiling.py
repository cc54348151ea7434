"""How well can the demos be imitated at all? Imitation from the *true* skill labels against the
demonstrator's own pass rate: the ceiling a discovered option of that skill is measured under, with no
segmentation error at all.

    python benchmarks/imitation_ceiling.py FILE [FILE ...] [--steps 3000 10000] [--episodes 50] [--seeds 0 1 2]
    python benchmarks/imitation_ceiling.py FILE [FILE ...] --gan [--env-steps-per-skill 50000] [--seeds 0 1 2] \
        [--discover '{"bc_coef": 2.0}']

For each demo file: how often the demonstrator passed its skill's test (from the demos' ``replaced``
counts, which `hirl demos` records: the file keeps only the episodes that passed), then, for each BC
budget, each skill's success when a policy cloned from that skill's pairs alone (a 64x64 tanh MLP, mean
squared error, Adam 1e-3, batches of 256: the shape of the warm start) runs deterministically from that
skill's starts, on the file's env, seeds 10000 onwards. The labels are read here on purpose: this is the
upper bound, not the method. Prints one markdown row per file, budget and seed (the seed of the
networks' initialisation and batches; the evaluation episodes are the same for every seed).

``--gan``: instead of BC alone, ``hirl discover`` at every default (the BC warm start, the GAN, g(i|s)) with
its E-step's labelling replaced by the true labels (one intention per skill; the structure handed to the
trainer, :class:`~hirl.options.structure.DemoStructure`), ``--env-steps-per-skill`` x skills env steps, scored
as a run is (:func:`hirl.evaluate.score`, 50 deterministic episodes per intention): the row is the matched
success per skill, so it reads beside a discovered cell of the same file, budget and seed. ``--discover``: other
discover settings (a JSON object of DiscoverConfig fields), to compare how settings imitate the same demos
with the labelling's errors taken out.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from hirl.collect import pass_counts
from hirl.demos import DemoSet, load_demos
from hirl.envs import make_env
from hirl.envs.base import skill_info


def _pass_rate(path: str, names: list[str]) -> str:
    import h5py

    with h5py.File(path, "r") as f:
        attrs = [g.attrs for g in f["data"].values()]
        if not all("replaced" in a for a in attrs):
            return "not recorded"
        counts = pass_counts(attrs)
    kept, tried = sum(k for k, _ in counts.values()), sum(n for _, n in counts.values())
    return f"{100 * kept / tried:.0f} % ({', '.join(f'{counts[n][0]}/{counts[n][1]}' for n in names)})"


def _load(path: str) -> tuple[DemoSet, gym.Env]:
    """The demo file, checked against its own env as `hirl discover` checks it (once per file: every budget and
    seed trains on it)."""
    probe = load_demos(path)
    env = make_env(probe.env_id, **probe.env_kwargs)
    return load_demos(path, env=env), env


def _clone(obs: np.ndarray, act: np.ndarray, steps: int, seed: int, loss_kind: str, hidden: int = 64) -> nn.Module:
    """``loss_kind``: "mse", or "nll", the Gaussian's with a learned state-independent log std (a policy's)."""
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(obs.shape[1], hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                        nn.Linear(hidden, act.shape[1]))
    log_std = nn.Parameter(torch.zeros(act.shape[1]))
    opt = torch.optim.Adam([*net.parameters(), log_std], lr=1e-3)
    x, y = torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(act, dtype=torch.float32)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        idx = torch.as_tensor(rng.integers(0, len(x), 256))
        err = net(x[idx]) - y[idx]
        loss = (err**2).mean() if loss_kind == "mse" else (0.5 * (err / log_std.exp()) ** 2 + log_std).sum(1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net


def _success(env, skill: int, net: nn.Module, episodes: int) -> float:
    base = skill_info(env)
    options = getattr(base, "skill_reset_options", None)
    low, high = env.action_space.low, env.action_space.high
    wins = 0
    for e in range(episodes):
        obs, _ = env.reset(seed=10_000 + e, options=options(skill) if options else None)
        done, info = False, {}
        while not done:
            with torch.no_grad():
                a = net(torch.as_tensor(obs, dtype=torch.float32)).numpy()
            obs, _, terminated, truncated, info = env.step(np.clip(a, low, high))
            done = terminated or truncated
        wins += bool(info["skill_success"][skill])
    return wins / episodes


def _gan(demos: DemoSet, steps_per_skill: int, seed: int, episodes: int, settings: dict) -> list[float]:
    """The default discover on ``demos`` with the true labels as its E-step's; -> matched success per skill."""
    import tempfile

    from hirl.config import DiscoverConfig, config_from_dict
    from hirl.evaluate import score
    from hirl.options.intention import IntentionSpace
    from hirl.options.segments import Segmentation
    from hirl.options.structure import DemoStructure
    from hirl.options.trainer import IntentionGAN

    n = len(demos.skill_names)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = config_from_dict(DiscoverConfig, {"demos": demos.path, "out": tmp, "intentions": n, "seed": seed,
                                                "steps": max(steps_per_skill * n, 1), "progress": False,
                                                "eval_episodes": 0, "force": True, **settings},
                               source="--discover")
        truth = Segmentation(labels=demos.labels.astype(np.int64), log_likelihood=float("nan"), iterations=0)
        structure = DemoStructure(cfg, demos.unlabelled(), IntentionSpace(num_intentions=n),
                                  int(demos.obs.shape[1]), truth)
        gan = IntentionGAN(config=cfg, demos=demos, structure=structure)
        gan.learn(steps=steps_per_skill * n, progress=False, checkpoint=False)  # 0: the warm start alone
        m = score(gan.to_library(), episodes=episodes, demos=demos)
    return [float(x) for x in m["per_skill_success"]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--steps", type=int, nargs="+", default=[3000, 10000], help="BC gradient steps per skill")
    ap.add_argument("--episodes", type=int, default=50, help="deterministic episodes per skill")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--loss", choices=["mse", "nll"], default="mse", help="BC: the loss (nll: a Gaussian policy's)")
    ap.add_argument("--gan", action="store_true", help="the default discover with the true labels, not BC alone")
    ap.add_argument("--env-steps-per-skill", type=int, default=50_000,
                    help="--gan: the discover budget per skill (0: the BC warm start alone)")
    ap.add_argument("--discover", type=json.loads, default={}, help="--gan: other discover settings, a JSON object")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.gan:
        print(f"discover settings: {json.dumps(args.discover) if args.discover else 'the defaults'}")
        print("| demos | demonstrator passed (per skill) | env steps | seed | discover with the true labels: matched "
              "success per skill | worst | time (s) |")
        print("|---|---|---|---|---|---|---|")
        for path in args.files:
            d, env = _load(path)
            env.close()
            rate = _pass_rate(path, list(d.skill_names))
            for seed in args.seeds:
                t0 = time.time()
                succ = _gan(d, args.env_steps_per_skill, seed, args.episodes, args.discover)
                n = len(succ)
                print(f"| {path} | {rate} | {args.env_steps_per_skill * n} | {seed} | "
                      f"{', '.join(f'{x:.2f}' for x in succ)} | {min(succ):.2f} | {time.time() - t0:.0f} |", flush=True)
        return
    print("| demos | demonstrator passed (per skill) | BC steps | seed | BC from the true labels: success per skill | "
          "worst | time (s) |")
    print("|---|---|---|---|---|---|---|")
    for path in args.files:
        d, env = _load(path)
        names = list(d.skill_names)
        rate = _pass_rate(path, names)
        for steps in args.steps:
            for seed in args.seeds:
                t0 = time.time()
                succ = []
                for k in range(len(names)):
                    mask = d.labels == k
                    net = _clone(d.obs[mask], d.actions[mask], steps, 1000 * seed + k, args.loss)
                    succ.append(_success(env, k, net, args.episodes))
                print(f"| {path} | {rate} | {steps} | {seed} | {', '.join(f'{s:.2f}' for s in succ)} | "
                      f"{min(succ):.2f} | {time.time() - t0:.0f} |", flush=True)
        env.close()


if __name__ == "__main__":
    main()
