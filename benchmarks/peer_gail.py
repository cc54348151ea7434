"""hirl's discover loop against the `imitation` library's GAIL, side by side in one run.

    python benchmarks/peer_gail.py [--steps 100000] [--n-envs 2] [--peer-venv .peer-venv]

The peer pins old gymnasium (0.29) and SB3 (2.2), so it is not one of hirl's dependencies: this script builds
it a venv of its own (``--peer-venv``, kept for the next run; ~1 min from pip's cache) and drives it over a pipe
(``benchmarks/peer/imitation_gail_worker.py``). Where that venv cannot be built (no network, no wheels), it says
so and exits 0 without a measurement.

Five learners advance in lockstep, one chunk (two PPO rollouts) each in turn, each timed by its own process's
CPU time, so a drift in the machine's speed hits all alike; the first chunk (set-up, first rollout) is not
timed:
  hirl discover   IntentionGAN.learn on hirl/MultiReacher-v0 (2 targets), every setting at its default
  hirl PPO        plain SB3 PPO (MlpPolicy) on the same env and PPO settings, the env's reward
  peer GAIL       imitation's GAIL on gymnasium's Reacher-v4: SB3 PPO with hirl's PPO settings and network,
                  a BasicRewardNet with hirl's discriminator sizes, batch and updates per round
  peer GAIL docs  imitation's GAIL as its documentation's example sets it up (PPO minibatch 64, 5 epochs, 2048-step
                  rollouts; demo batch 1024, 8 discriminator updates per round): what a new user runs
  peer PPO        plain SB3 PPO (the peer venv's SB3) on Reacher-v4, the same settings
The two envs are the same family (MuJoCo's two-link reacher; hirl's has several targets): each one's
simulator alone is timed too, and each side's plain PPO shows what its env and SB3 cost without the GAN.
Prints steps/s and the ratios hirl discover / each peer GAIL and each GAN loop / its own side's PPO.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from discover_throughput import raw_steps_per_s  # (this script's directory is first on the import path)
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

import hirl  # noqa: F401
from hirl.config import DiscoverConfig
from hirl.demos import collect_demos, load_demos, write_demos
from hirl.options.intention import IntentionSpace, IntentionWrapper
from hirl.options.policies import policy_kwargs_of, sb3_policy_kwargs
from hirl.options.trainer import IntentionGAN

WORKER = Path(__file__).resolve().parent / "peer" / "imitation_gail_worker.py"
PEER = ["imitation==1.0.1", "gymnasium[mujoco]~=0.29"]


def build_peer(venv: Path) -> str | None:
    """The peer venv's python, built if missing; None (and a message) where it cannot be built."""
    py = venv / "bin" / "python"
    if py.exists() and subprocess.run([str(py), "-c", "import imitation"], capture_output=True).returncode == 0:
        return str(py)
    print(f"building the peer's venv in {venv} ({' '.join(PEER)}) ...", flush=True)
    steps = [[sys.executable, "-m", "venv", str(venv)],
             [str(py), "-m", "pip", "install", "-q", "torch==2.13.0"],  # the CPU build where it lies on disk
             [str(py), "-m", "pip", "install", "-q", *PEER]]
    for i, cmd in enumerate(steps):
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0 and i != 1:  # (any torch imitation resolves will do)
            tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["?"]
            print(f"skipped: cannot build the peer's venv in {venv} ({' '.join(cmd[2:])}: {tail[0]}); "
                  "no peer measurement", file=sys.stderr)
            return None
    return str(py)


class Peer:
    """The worker process in the peer's venv."""

    def __init__(self, python: str, log: Path):
        self.log = log.open("w")
        self.proc = subprocess.Popen([python, str(WORKER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.log, text=True)

    def ask(self, cmd: str, **kw: Any) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps({"cmd": cmd, **kw}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"the peer's worker died (its log: {self.log.name})")
        reply = json.loads(line)
        if "error" in reply:
            raise SystemExit(f"the peer's worker failed on {cmd}: {reply['error']} (its log: {self.log.name})")
        return reply

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps({"cmd": "quit"}) + "\n")
        self.proc.stdin.close()
        self.proc.wait(timeout=30)
        self.log.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=100_000, help="env steps per learner")
    ap.add_argument("--n-envs", type=int, default=2)
    ap.add_argument("--peer-venv", type=Path, default=Path(__file__).resolve().parents[1] / ".peer-venv")
    args = ap.parse_args()
    python = build_peer(args.peer_venv)
    if python is None:
        return
    torch.set_num_threads(1)
    env_id, kw = "hirl/MultiReacher-v0", {"num_targets": 2}
    tmp = Path(tempfile.mkdtemp())
    demos_path = tmp / "demos.hdf5"
    write_demos(demos_path, collect_demos(env_id, env_kwargs=kw, episodes=50, seed=0, progress=False),
                env_id=env_id, env_kwargs=kw)
    cfg = DiscoverConfig(demos=demos_path, out=tmp / "discover", steps=args.steps, n_envs=args.n_envs,
                         progress=False, eval_episodes=0, checkpoint_every=10**9)
    hp = cfg.settings
    chunk = 2 * hp.n_steps * args.n_envs
    rounds = max(2, args.steps // chunk)
    peer = Peer(python, tmp / "peer.log")
    try:
        versions = peer.ask("setup", env="Reacher-v4", n_envs=args.n_envs, n_steps=hp.n_steps,
                            batch_size=hp.batch_size, n_epochs=hp.n_epochs, gamma=hp.gamma,
                            gae_lambda=hp.gae_lambda, learning_rate=hp.learning_rate,
                            policy_hidden=list(hp.policy_hidden), disc_hidden=list(hp.disc_hidden),
                            disc_batch=hp.disc_batch, disc_updates=hp.disc_updates, demo_episodes=50)["versions"]
        raw_peer = peer.ask("raw", seconds=3)["steps_per_s"]
        raw_hirl = raw_steps_per_s(env_id, kw)

        gan = IntentionGAN(config=dataclasses.replace(cfg, steps=rounds * chunk), demos=load_demos(demos_path))
        venv = DummyVecEnv([lambda: IntentionWrapper(gym.make(env_id, **kw), IntentionSpace(2))] * args.n_envs)
        ppo = PPO("MlpPolicy", venv, n_steps=hp.n_steps, batch_size=hp.batch_size, n_epochs=hp.n_epochs,
                  gamma=hp.gamma, gae_lambda=hp.gae_lambda, learning_rate=hp.learning_rate,
                  policy_kwargs=sb3_policy_kwargs(policy_kwargs_of(hp)), seed=0, device="cpu")

        def local(learn: Any) -> float:
            t = time.process_time()
            learn()
            return time.process_time() - t

        learners = {
            "hirl discover": lambda r: local(lambda: gan.learn(steps=chunk, progress=False, checkpoint=False)),
            "hirl PPO": lambda r: local(lambda: ppo.learn(chunk, reset_num_timesteps=r == 0)),
            "peer GAIL": lambda r: peer.ask("gail", which="matched", steps=chunk)["cpu"],
            "peer GAIL docs": lambda r: peer.ask("gail", which="docs", steps=chunk)["cpu"],
            "peer PPO": lambda r: peer.ask("ppo", steps=chunk)["cpu"],
        }
        secs: dict[str, list[float]] = {k: [] for k in learners}
        for r in range(rounds):
            for key, learn in learners.items():
                s = learn(r)
                if r:
                    secs[key].append(s)
    finally:
        peer.close()
    rate = {k: (rounds - 1) * chunk / sum(v) for k, v in secs.items()}

    def vs(peer_key: str) -> str:
        per_round = [p / h for h, p in zip(secs["hirl discover"], secs[peer_key], strict=True)]
        q1, q3 = np.percentile(per_round, [25, 75])
        return (f"{rate['hirl discover'] / rate[peer_key]:.2f}   (median over rounds {np.median(per_round):.2f}, "
                f"quartiles {q1:.2f}-{q3:.2f})")

    print(f"{args.n_envs} envs, {rounds - 1} timed rounds of {chunk} env steps per learner, 1 torch thread, "
          f"CPU time of each learner's process; peer: {', '.join(f'{k} {v}' for k, v in versions.items())}")
    print(f"raw simulator   hirl/MultiReacher-v0 (2 targets) {raw_hirl:8.0f} steps/s   Reacher-v4 (peer venv) "
          f"{raw_peer:8.0f} steps/s  (wall, before the lockstep)")
    for k in learners:
        print(f"{k:<15} {rate[k]:8.0f} env steps/s")
    print(f"hirl discover / peer GAIL      = {vs('peer GAIL')}")
    print(f"hirl discover / peer GAIL docs = {vs('peer GAIL docs')}")
    print(f"hirl discover / hirl PPO  = {rate['hirl discover'] / rate['hirl PPO']:.3f}")
    print(f"peer GAIL / peer PPO      = {rate['peer GAIL'] / rate['peer PPO']:.3f}   (docs' example "
          f"{rate['peer GAIL docs'] / rate['peer PPO']:.3f})")
    print(f"hirl PPO / peer PPO       = {rate['hirl PPO'] / rate['peer PPO']:.3f}   (the two sides' env and SB3)")


if __name__ == "__main__":
    main()
