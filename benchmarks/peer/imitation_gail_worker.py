"""The peer's side of ``benchmarks/peer_gail.py``: the `imitation` library's GAIL on gymnasium's Reacher.

Runs inside the peer's own venv (imitation pins gymnasium 0.29 and SB3 2.2; hirl is not importable there), driven
by the benchmark over stdin/stdout, one JSON object per line:

    {"cmd": "setup", "n_envs": 2, "n_steps": 1024, ...}   -> {"ok": true, "versions": {...}}
    {"cmd": "raw", "seconds": 3}                           -> {"steps_per_s": ...}   (env.step alone, wall)
    {"cmd": "gail", "which": "matched", "steps": 4096}     -> {"cpu": ..., "steps": ...}
    {"cmd": "ppo", "steps": 4096}                          -> {"cpu": ..., "steps": ...}
    {"cmd": "quit"}

``gail`` trains GAIL for that many more generator env steps, ``which`` one of two: ``matched`` (hirl's PPO
settings and network, its discriminator's sizes, batch and updates per round) or ``docs`` (the GAIL example of
imitation's documentation: PPO batch 64, 5 epochs, lr 4e-4, gamma 0.95, its default 2048-step rollouts; the
reward net's default sizes; demo batch 1024, 8 discriminator updates per round); ``ppo`` plain SB3 PPO on the
env's reward with the matched settings; ``cpu`` is this process's CPU time for the call. The demonstrations
are random-action rollouts: what they hold does not change what a step costs.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch


def _demos(env_id: str, episodes: int) -> Any:
    from imitation.data import types

    env = gym.make(env_id)
    obs, acts, next_obs, dones = [], [], [], []
    for ep in range(episodes):
        o, _ = env.reset(seed=ep)
        done = False
        while not done:
            a = env.action_space.sample()
            o2, _, term, trunc, _ = env.step(a)
            done = term or trunc
            obs.append(o)
            acts.append(a)
            next_obs.append(o2)
            dones.append(done)
            o = o2
    n = len(obs)
    return types.Transitions(obs=np.asarray(obs, np.float32), acts=np.asarray(acts, np.float32),
                             infos=np.array([{}] * n), next_obs=np.asarray(next_obs, np.float32),
                             dones=np.asarray(dones, bool))


class Worker:
    def __init__(self) -> None:
        self.gail: dict[str, Any] = {}
        self.ppo: Any = None
        self.gail_started = False
        self.ppo_started = False

    def setup(self, msg: dict[str, Any]) -> dict[str, Any]:
        import imitation
        import stable_baselines3
        from imitation.algorithms.adversarial.gail import GAIL
        from imitation.rewards.reward_nets import BasicRewardNet
        from imitation.util.networks import RunningNorm
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import DummyVecEnv

        torch.set_num_threads(1)
        self.env_id = msg["env"]
        n_envs = int(msg["n_envs"])
        ppo_kw = {"n_steps": int(msg["n_steps"]), "batch_size": int(msg["batch_size"]),
                  "n_epochs": int(msg["n_epochs"]), "gamma": float(msg["gamma"]),
                  "gae_lambda": float(msg["gae_lambda"]), "learning_rate": float(msg["learning_rate"]),
                  "policy_kwargs": {"net_arch": {"pi": list(msg["policy_hidden"]), "vf": list(msg["policy_hidden"])}},
                  "seed": 0, "device": "cpu"}

        def venv() -> DummyVecEnv:
            return DummyVecEnv([lambda: gym.make(self.env_id)] * n_envs)

        demos = _demos(self.env_id, int(msg["demo_episodes"]))
        # "matched": hirl's PPO settings and network, its discriminator's sizes, batch and updates per round;
        # "docs": the GAIL example of imitation's documentation, as a new user starts
        matched_env, docs_env = venv(), venv()
        for e in (matched_env, docs_env):
            e.seed(0)
        self.gail = {
            "matched": GAIL(demonstrations=demos, demo_batch_size=int(msg["disc_batch"]),
                            n_disc_updates_per_round=int(msg["disc_updates"]), venv=matched_env,
                            gen_algo=PPO("MlpPolicy", matched_env, **ppo_kw),
                            reward_net=BasicRewardNet(matched_env.observation_space, matched_env.action_space,
                                                      normalize_input_layer=RunningNorm,
                                                      hid_sizes=tuple(msg["disc_hidden"])),
                            allow_variable_horizon=True),
            "docs": GAIL(demonstrations=demos, demo_batch_size=1024, gen_replay_buffer_capacity=512,
                         n_disc_updates_per_round=8, venv=docs_env,
                         gen_algo=PPO("MlpPolicy", docs_env, batch_size=64, ent_coef=0.0, learning_rate=0.0004,
                                      gamma=0.95, n_epochs=5, seed=0, device="cpu"),
                         reward_net=BasicRewardNet(docs_env.observation_space, docs_env.action_space,
                                                   normalize_input_layer=RunningNorm),
                         allow_variable_horizon=True)}
        ppo_env = venv()
        ppo_env.seed(0)
        self.ppo = PPO("MlpPolicy", ppo_env, **ppo_kw)
        return {"ok": True, "versions": {"imitation": imitation.__version__, "gymnasium": gym.__version__,
                                         "stable_baselines3": stable_baselines3.__version__,
                                         "torch": torch.__version__}}

    def raw(self, msg: dict[str, Any]) -> dict[str, Any]:
        env = gym.make(self.env_id)
        env.reset(seed=0)
        n, t = 0, time.perf_counter()
        while time.perf_counter() - t < float(msg["seconds"]):
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            n += 1
            if term or trunc:
                env.reset()
        return {"steps_per_s": n / (time.perf_counter() - t)}

    def gail_chunk(self, msg: dict[str, Any]) -> dict[str, Any]:
        gail = self.gail[msg["which"]]
        t = time.process_time()
        gail.train(int(msg["steps"]))
        return {"cpu": time.process_time() - t, "steps": int(gail.gen_algo.num_timesteps)}

    def ppo_chunk(self, msg: dict[str, Any]) -> dict[str, Any]:
        t = time.process_time()
        self.ppo.learn(int(msg["steps"]), reset_num_timesteps=not self.ppo_started)
        self.ppo_started = True
        return {"cpu": time.process_time() - t, "steps": int(self.ppo.num_timesteps)}


def main() -> None:
    reply_to = sys.stdout
    sys.stdout = sys.stderr  # the libraries' own prints (imitation's logger, progress bars) stay off the replies
    worker = Worker()
    handlers = {"setup": worker.setup, "raw": worker.raw, "gail": worker.gail_chunk, "ppo": worker.ppo_chunk}
    for line in sys.stdin:
        msg = json.loads(line)
        if msg["cmd"] == "quit":
            break
        try:
            reply = handlers[msg["cmd"]](msg)
        except Exception as exc:  # reported to the benchmark, which prints it
            reply = {"error": f"{type(exc).__name__}: {exc}"}
        print(json.dumps(reply), file=reply_to, flush=True)


if __name__ == "__main__":
    main()
