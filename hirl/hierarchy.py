"""Stage two, composition: a high-level policy that picks among the frozen options of an option library.

- :class:`OptionEnv` is the env's full task seen through the options: its action picks an intention
  (``Discrete(K)`` for categorical intentions, a ``Box`` on ``[-1, 1]^d`` for continuous ones) and one step
  runs the frozen low-level policy pi(a|s,i) for ``option_steps`` env steps (fewer if the episode ends).
  Observations are the env's; the reward is the task's, summed over the option's steps.
- :func:`full_task_env` builds the task: the env's ``FULL_TASK`` (the gripper-pusher's block on the table,
  160 steps) with ``terminate_on_success``; reward ``sparse`` (1 on success) or ``shaped``
  (``info["shaped_reward"]``, the env's dense one).
- :func:`compose` trains SB3 PPO on it (progress bar, tensorboard, atomic checkpoints, ``resume``) and saves
  an :class:`Agent`; with ``flat_baseline`` also flat PPO from scratch on the same task and env-step budget.
- :func:`evaluate_agent` scores an agent's full-task success over seeded episodes.

An agent on disk is a directory: ``agent.json`` (kind, env, spaces, settings, metrics), ``policy.pt``
(tensors only, loaded with ``weights_only=True``) and, for a hierarchical agent, ``options/``: a copy of
the option library it was trained over, so the agent stands alone.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import DummyVecEnv
from tqdm.auto import tqdm

from hirl.checkpoint import (
    atomic_write_bytes,
    global_rng_state,
    load_checkpoint,
    read_json_meta,
    save_checkpoint,
    set_global_rng_state,
)
from hirl.config import ComposeConfig, parse_env_kwargs
from hirl.envs import full_task_of, make_env
from hirl.errors import CheckpointError, HirlError, NonFiniteError
from hirl.learner_state import learner_state, restore_learner_state
from hirl.options.library import OptionLibrary
from hirl.progress import StepBar
from hirl.spaces import describe_space, space_from_description

AGENT_KIND = "hirl-agent"
CHECKPOINT_KIND = "hirl-compose-checkpoint"
FORMAT_VERSION = 1


# -- the task and the option-picking env -------------------------------------------------------------------
class TaskReward(gym.Wrapper):
    """Replace the env's reward by ``info["shaped_reward"]`` (the env's dense full-task reward)."""

    def step(self, action):
        obs, _, term, trunc, info = self.env.step(action)
        if "shaped_reward" not in info:
            raise HirlError(f"{self.env.unwrapped.__class__.__name__} gives no info['shaped_reward']; "
                            "use --reward sparse")
        return obs, float(info["shaped_reward"]), term, trunc, info


def task_kwargs(env_id: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The env's full-task kwargs (``FULL_TASK`` on its class) with early termination on success."""
    task = full_task_of(env_id)
    if task is None:
        raise HirlError(f"{env_id} has no chained full task (no FULL_TASK on the env class) to compose options on")
    return {**task, "terminate_on_success": True, **(overrides or {})}


def full_task_env(env_id: str, env_kwargs: dict[str, Any], *, reward: str = "sparse", **extra: Any) -> gym.Env:
    """The full task (``env_kwargs`` as :func:`task_kwargs` gives them), with the chosen reward."""
    env = make_env(env_id, **{**env_kwargs, **extra})
    if reward == "shaped":
        env = TaskReward(env)
    elif reward != "sparse":
        raise HirlError(f"reward must be 'sparse' or 'shaped', got {reward!r}")
    return env


class OptionEnv(gym.Wrapper):
    """The full task through a library's frozen options: one step = one option for ``option_steps`` env steps.

    ``info`` of a step is the last env step's, plus ``option_steps`` (env steps this option ran) and
    ``option`` (the intention picked). ``on_env_step(obs, info)``, if given, is called after every env step
    (for videos). The library's weights never change: it is frozen and only its forward pass is used.
    """

    def __init__(self, env: gym.Env, library: OptionLibrary, *, option_steps: int = 10, deterministic: bool = True,
                 on_env_step: Callable[[np.ndarray, dict[str, Any]], None] | None = None):
        super().__init__(env)
        library.check_env(env)
        if option_steps < 1:
            raise ValueError(f"option_steps must be >= 1, got {option_steps}")
        self.library, self.option_steps, self.deterministic = library, int(option_steps), deterministic
        self.on_env_step = on_env_step
        space = library.intention
        self.action_space = (gym.spaces.Discrete(space.num_intentions) if space.categorical
                             else gym.spaces.Box(-1.0, 1.0, shape=(space.continuous_dim,), dtype=np.float32))
        self._obs: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs = np.asarray(obs, np.float32)
        return obs, info

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("OptionEnv.step before reset")
        space = self.library.intention
        option = int(np.asarray(action).item()) if space.categorical else np.clip(
            np.asarray(action, np.float32).reshape(-1), -1.0, 1.0)
        code = space.encode(option)
        total, n = 0.0, 0
        obs, term, trunc = self._obs, False, False
        info: dict[str, Any] = {}
        for _ in range(self.option_steps):
            a = self.library.act_codes(obs[None], code[None], deterministic=self.deterministic)[0]
            obs, r, term, trunc, info = self.env.step(a)
            obs = np.asarray(obs, np.float32)
            total += float(r)
            n += 1
            if self.on_env_step is not None:
                self.on_env_step(obs, info)
            if term or trunc:
                break
        self._obs = obs
        info = {**info, "option_steps": n, "option": option}
        return obs, total, term, trunc, info


# -- agents --------------------------------------------------------------------------------------------------
def _policy(obs_space: gym.Space, act_space: gym.Space, hidden: tuple[int, ...]) -> ActorCriticPolicy:
    arch = list(hidden)
    return ActorCriticPolicy(obs_space, act_space, lambda _: 0.0, net_arch={"pi": arch, "vf": arch})


class Agent:
    """A trained full-task agent: ``hierarchical`` (a policy over the options of ``library``) or ``flat``."""

    def __init__(self, *, kind: str, policy: ActorCriticPolicy, env_id: str, env_kwargs: dict[str, Any],
                 reward: str, option_steps: int, policy_hidden: tuple[int, ...], library: OptionLibrary | None,
                 config: dict[str, Any], metrics: dict[str, Any] | None = None,
                 training: dict[str, Any] | None = None, path: str | None = None):
        if kind not in ("hierarchical", "flat"):
            raise ValueError(f"kind must be 'hierarchical' or 'flat', got {kind!r}")
        if kind == "hierarchical" and library is None:
            raise ValueError("a hierarchical agent needs its option library")
        self.kind, self.policy, self.env_id, self.env_kwargs = kind, policy, env_id, dict(env_kwargs)
        self.reward, self.option_steps, self.policy_hidden = reward, int(option_steps), tuple(policy_hidden)
        self.library, self.config = library, dict(config)
        self.metrics, self.training, self.path = dict(metrics or {}), dict(training or {}), path
        self.policy.set_training_mode(False)

    def make_env(self, *, on_env_step: Callable[[np.ndarray, dict[str, Any]], None] | None = None,
                 **extra: Any) -> gym.Env:
        """The env this agent acts in: the full task, seen through the options for a hierarchical agent."""
        env = full_task_env(self.env_id, self.env_kwargs, reward=self.reward, **extra)
        if self.kind == "flat":
            if on_env_step is not None:
                env = _StepHook(env, on_env_step)
            return env
        assert self.library is not None
        return OptionEnv(env, self.library, option_steps=self.option_steps, on_env_step=on_env_step)

    def act(self, obs: np.ndarray, *, deterministic: bool = True) -> np.ndarray:
        action, _ = self.policy.predict(np.asarray(obs, np.float32), deterministic=deterministic)
        return np.asarray(action)

    def meta(self) -> dict[str, Any]:
        return {"format": FORMAT_VERSION, "kind": AGENT_KIND, "agent": self.kind, "env_id": self.env_id,
                "env_kwargs": self.env_kwargs, "reward": self.reward, "option_steps": self.option_steps,
                "policy_hidden": list(self.policy_hidden),
                "observation_space": describe_space(self.policy.observation_space),
                "action_space": describe_space(self.policy.action_space),
                "library": "options" if self.library is not None else None,
                "library_fingerprint": self.library.state_fingerprint() if self.library is not None else None,
                "config": self.config, "metrics": self.metrics, "training": self.training}

    def save(self, directory: str | Path) -> Path:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        if self.library is not None:
            src = Path(self.library.path) if self.library.path else None
            if src is None or src.resolve() != (d / "options").resolve():
                self.library.save(d / "options")
        save_checkpoint(d / "policy.pt", {"policy": self.policy.state_dict()}, kind=AGENT_KIND)
        atomic_write_bytes(d / "agent.json", json.dumps(self.meta(), indent=1).encode())
        self.path = str(d)
        return d

    def save_metrics(self, metrics: dict[str, Any]) -> None:
        self.metrics = dict(metrics)
        if self.path:
            atomic_write_bytes(Path(self.path) / "agent.json", json.dumps(self.meta(), indent=1).encode())

    @staticmethod
    def is_agent_dir(directory: str | Path) -> bool:
        return (Path(directory) / "agent.json").exists()

    @classmethod
    def load(cls, directory: str | Path) -> Agent:
        d = Path(directory)
        meta_path = d / "agent.json"
        meta = read_json_meta(meta_path, kind=AGENT_KIND, version=FORMAT_VERSION, what="agent",
                              missing=f"{d}: not an agent (no agent.json); make one with `hirl compose`")
        try:
            kind = meta["agent"]
            obs_space = space_from_description(meta["observation_space"])
            a = meta["action_space"]
            act_space = gym.spaces.Discrete(int(a["n"])) if a["type"] == "Discrete" else space_from_description(a)
            hidden = tuple(int(h) for h in meta["policy_hidden"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{meta_path}: missing or malformed field ({exc})") from None
        library = None
        if kind == "hierarchical":
            library = OptionLibrary.load(d / str(meta.get("library") or "options"))
            want = meta.get("library_fingerprint")
            if want is not None and not np.isclose(library.state_fingerprint(), float(want), rtol=1e-9, atol=1e-9):
                raise CheckpointError(f"{d / 'options'}: these options are not the ones the agent was trained "
                                      "over (weights differ); restore the agent's options/ folder")
        policy = _policy(obs_space, act_space, hidden)
        w = load_checkpoint(d / "policy.pt", kind=AGENT_KIND)
        try:
            policy.load_state_dict(w["policy"])
        except (RuntimeError, KeyError) as exc:
            raise CheckpointError(f"{d / 'policy.pt'}: weights do not match agent.json ({exc})") from None
        return cls(kind=kind, policy=policy, env_id=meta["env_id"], env_kwargs=meta.get("env_kwargs", {}),
                   reward=meta.get("reward", "sparse"), option_steps=int(meta.get("option_steps", 1)),
                   policy_hidden=hidden, library=library, config=meta.get("config", {}),
                   metrics=meta.get("metrics", {}), training=meta.get("training", {}), path=str(d))


class _StepHook(gym.Wrapper):
    def __init__(self, env: gym.Env, hook: Callable[[np.ndarray, dict[str, Any]], None]):
        super().__init__(env)
        self.hook = hook

    def step(self, action):
        out = self.env.step(action)
        self.hook(out[0], out[4])
        return out


# -- evaluation --------------------------------------------------------------------------------------------------
def evaluate_agent(agent: Agent, *, episodes: int = 100, seed: int = 10_000, deterministic: bool = True,
                   progress: bool = False) -> dict[str, Any]:
    """Full-task success over episodes seeded ``seed .. seed+episodes-1`` (success = the task's
    ``is_success`` when the episode ends; the task ends on success), env steps and, for a hierarchical
    agent, which options it picked."""
    env = agent.make_env()
    success = np.zeros(episodes, bool)
    env_steps = np.zeros(episodes, int)
    picks: list[list[Any]] = []
    for e in tqdm(range(episodes), desc=f"evaluate {agent.kind} agent", unit="ep", disable=not progress, leave=False):
        obs, _ = env.reset(seed=seed + e)
        done, seq = False, []
        info: dict[str, Any] = {}
        while not done:
            action = agent.act(obs, deterministic=deterministic)
            obs, _, term, trunc, info = env.step(action)
            env_steps[e] += int(info.get("option_steps", 1))
            if agent.kind == "hierarchical":
                seq.append(int(info["option"]) if agent.library and agent.library.intention.categorical
                           else float(np.asarray(info["option"]).ravel()[0]))
            done = term or trunc
        success[e] = bool(info.get("is_success", False))
        picks.append(seq)
    env.close()
    out: dict[str, Any] = {"agent": agent.kind, "full_task_success": float(success.mean()), "episodes": episodes,
                           "seed": seed, "mean_env_steps": float(env_steps.mean()),
                           "mean_env_steps_success": float(env_steps[success].mean()) if success.any() else None}
    if agent.kind == "hierarchical" and agent.library is not None and agent.library.intention.categorical:
        flat = [p for seq in picks for p in seq]
        k = agent.library.num_options
        out["option_use"] = [float(np.mean([p == i for p in flat])) if flat else 0.0 for i in range(k)]
        out["first_option"] = [float(np.mean([s[0] == i for s in picks if s])) for i in range(k)]
        wins = [seq for seq, ok in zip(picks, success, strict=True) if ok]
        out["option_in_successes"] = [float(np.mean([i in seq for seq in wins])) if wins else 0.0 for i in range(k)]
        out["example_plan"] = picks[0]
    return out


def format_agent_table(m: dict[str, Any]) -> str:
    lines = [f"{m['agent']} agent: full-task success {m['full_task_success']:.2f} over {m['episodes']} episodes "
             f"(seeds {m['seed']}..{m['seed'] + m['episodes'] - 1}), mean env steps {m['mean_env_steps']:.0f}"]
    if "option_use" in m:
        lines.append("option use " + "  ".join(f"{i}: {u:.2f}" for i, u in enumerate(m["option_use"]))
                     + f"   first option {m['first_option']}   plan of episode 0: {m['example_plan']}")
    if "option_in_successes" in m:
        lines.append("share of successful episodes that ran each option: "
                     + "  ".join(f"{i}: {u:.2f}" for i, u in enumerate(m["option_in_successes"])))
    return "\n".join(lines)


# -- training ----------------------------------------------------------------------------------------------------
class _ComposeCallback(BaseCallback):
    """Counts env steps (options run several), shows progress, records full-task success, checkpoints, and
    stops at the env-step budget."""

    def __init__(self, run: _Run, *, progress: bool):
        super().__init__()
        self.run = run
        self.bar = StepBar(enabled=progress, desc=f"compose {run.kind}")
        self.last_ckpt = 0

    def _on_training_start(self) -> None:
        self.last_ckpt = self.run.env_steps
        self.bar.open(self.run.budget, self.run.env_steps)

    def close_bar(self) -> None:
        self.bar.close()

    def _on_step(self) -> bool:
        run = self.run
        infos, dones = self.locals["infos"], self.locals["dones"]
        rewards = np.asarray(self.locals["rewards"], float)
        if not np.isfinite(rewards).all():
            raise NonFiniteError(f"non-finite task reward at env step {run.env_steps} ({run.kind} compose)")
        if not np.isfinite(np.asarray(self.locals["new_obs"], float)).all():
            raise NonFiniteError(f"non-finite observation from the env at env step {run.env_steps} "
                                 f"({run.kind} compose)")
        run.env_steps += int(sum(int(i.get("option_steps", 1)) for i in infos))
        for e in np.flatnonzero(dones):
            run.history["episode_env_steps"].append(run.env_steps)
            run.history["episode_success"].append(bool(infos[e].get("is_success", False)))
        recent = run.history["episode_success"][-50:]
        if recent:
            self.logger.record("compose/success_rate_50", float(np.mean(recent)))
        self.logger.record("compose/env_steps", run.env_steps)
        self.bar.advance_to(run.env_steps, **({"success": f"{np.mean(recent):.2f}"} if recent else {}))
        return run.env_steps < run.budget

    def _on_rollout_start(self) -> None:
        if self.run.env_steps - self.last_ckpt >= self.run.checkpoint_every:
            self.last_ckpt = self.run.env_steps
            self.run.save_checkpoint()


class _Run:
    """One PPO training (hierarchical or flat) with its checkpoint."""

    def __init__(self, *, kind: str, cfg: ComposeConfig, env_id: str, env_kwargs: dict[str, Any],
                 library: OptionLibrary | None, out: Path):
        self.kind, self.cfg, self.env_id, self.env_kwargs, self.library = kind, cfg, env_id, env_kwargs, library
        self.out = out
        self.budget, self.checkpoint_every = cfg.steps, cfg.checkpoint_every
        self.env_steps = 0
        self.wall_time = 0.0
        self._t0: float | None = None
        self.history: dict[str, list[Any]] = {"episode_env_steps": [], "episode_success": []}
        per_decision = 1 if kind == "hierarchical" else cfg.option_steps  # env steps per PPO step

        def make_env() -> gym.Env:
            env = full_task_env(env_id, env_kwargs, reward=cfg.reward)
            if kind == "hierarchical":
                assert library is not None
                env = OptionEnv(env, library, option_steps=cfg.option_steps)
            return Monitor(env)

        self.venv = DummyVecEnv([make_env] * cfg.n_envs)
        self.venv.seed(cfg.seed)
        arch = list(cfg.policy_hidden)
        self.learner = PPO("MlpPolicy", self.venv, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps * per_decision,
                           batch_size=cfg.batch_size, n_epochs=cfg.n_epochs,
                           gamma=cfg.gamma if kind == "hierarchical" else cfg.gamma ** (1.0 / cfg.option_steps),
                           ent_coef=cfg.ent_coef, seed=cfg.seed, device="cpu", verbose=0,
                           tensorboard_log=str(out.parent / "tb"), policy_kwargs={"net_arch": {"pi": arch, "vf": arch}})

    @property
    def checkpoint_path(self) -> Path:
        return self.out.parent / f"checkpoint_{self.kind}.pt"

    def save_checkpoint(self) -> None:
        wall = self.wall_time + (time.time() - self._t0 if self._t0 is not None else 0.0)
        save_checkpoint(self.checkpoint_path, {
            "agent": self.kind, "env_id": self.env_id, "env_kwargs": json.dumps(self.env_kwargs),
            "config": json.dumps(self.cfg.to_dict()),
            "library_fingerprint": self.library.state_fingerprint() if self.library is not None else 0.0,
            **learner_state(self.learner), "env_steps": int(self.env_steps),
            "wall_time": wall, "history": json.dumps(self.history), "rng": global_rng_state()}, kind=CHECKPOINT_KIND)

    def load_checkpoint(self) -> None:
        p = self.checkpoint_path
        ck = load_checkpoint(p, kind=CHECKPOINT_KIND)
        if ck["agent"] != self.kind or ck["env_id"] != self.env_id or json.loads(ck["env_kwargs"]) != self.env_kwargs:
            raise CheckpointError(f"{p}: a {ck['agent']} checkpoint for {ck['env_id']} {ck['env_kwargs']}, not this "
                                  f"run ({self.kind}, {self.env_id} {json.dumps(self.env_kwargs)}); use a fresh --out")
        if self.library is not None and not np.isclose(float(ck["library_fingerprint"]),
                                                       self.library.state_fingerprint(), rtol=1e-9, atol=1e-9):
            raise CheckpointError(f"{p}: was trained over other options than {self.library.path}; use a fresh --out")
        saved = json.loads(ck["config"])
        for key in ("option_steps", "reward", "policy_hidden", "n_envs", "n_steps"):
            if saved.get(key) != self.cfg.to_dict()[key]:
                raise CheckpointError(f"{p}: checkpoint has {key}={saved.get(key)!r}, this run "
                                      f"{self.cfg.to_dict()[key]!r}; resume with the same settings or a fresh --out")
        self.env_steps, self.wall_time = int(ck["env_steps"]), float(ck["wall_time"])
        self.history = json.loads(ck["history"])
        set_global_rng_state(ck["rng"])
        # fresh episodes, seeded from the checkpoint's env step (a high-level step is option_steps env steps)
        restore_learner_state(self.learner, ck, p, venv=self.venv, seed=self.cfg.seed + self.env_steps
                              - int(ck["num_timesteps"]))

    def warm_start_from_prior(self, episodes: int, steps: int = 500) -> dict[str, Any]:
        """Behaviour-clone the high-level policy towards argmax g(.|s) on the decision states of ``episodes``
        task episodes run by that choice (seeds ``seed + 50000 ..``; fewer where they would spend more than a
        tenth of the budget), if those choices solve the task in at
        least half of them (g knows where options start, not always the task's order: where every option
        may start alike, its argmax at the start is arbitrary). Their env steps count in the budget."""
        lib = self.library
        assert lib is not None and lib.prior is not None
        env = full_task_env(self.env_id, self.env_kwargs, reward=self.cfg.reward)
        opt_env = OptionEnv(env, lib, option_steps=self.cfg.option_steps)
        states, targets, wins = [], [], 0
        cap = max(1, self.budget // 10)  # at most a tenth of the budget (at least one episode)
        for e in range(episodes):
            if e and self.env_steps >= cap:
                episodes = e
                break
            obs, _ = opt_env.reset(seed=self.cfg.seed + 50_000 + e)
            done, info = False, {}
            while not done:
                choice = int(lib.prior_probs(obs).argmax())
                states.append(np.asarray(obs, np.float32))
                targets.append(choice)
                obs, _, term, trunc, info = opt_env.step(choice)
                self.env_steps += int(info["option_steps"])
                done = term or trunc
            wins += bool(info.get("is_success", False))
        opt_env.close()
        rate = wins / max(1, episodes)
        out: dict[str, Any] = {"episodes": episodes, "decisions": len(states), "env_steps": self.env_steps,
                               "success_of_g_choices": rate, "used": rate >= 0.5}
        self.history["prior_init"] = [out]
        if rate < 0.5:
            return out
        policy = self.learner.policy
        x = torch.as_tensor(np.stack(states))
        y = torch.as_tensor(targets)
        adam = torch.optim.Adam(policy.parameters(), lr=1e-3)
        gen = torch.Generator().manual_seed(self.cfg.seed)
        for _ in range(steps):
            b = torch.randint(0, len(x), (min(256, len(x)),), generator=gen)
            loss = -policy.get_distribution(x[b]).log_prob(y[b]).mean()
            adam.zero_grad()
            loss.backward()
            adam.step()
        with torch.no_grad():
            pred = policy.get_distribution(x).mode()
            out["bc_accuracy"] = float((pred == y).float().mean())
        return out

    def learn(self, *, resume: bool, callback: BaseCallback | None = None) -> Agent:
        if resume:
            if not self.checkpoint_path.exists():
                raise CheckpointError(f"--resume: no checkpoint at {self.checkpoint_path}; run without --resume")
            self.load_checkpoint()
        elif self.kind == "hierarchical" and self.cfg.prior_init and self.library is not None \
                and self.library.prior is not None and self.library.intention.categorical:
            self.warm_start_from_prior(self.cfg.prior_init)
        if self.env_steps < self.budget:
            cb = _ComposeCallback(self, progress=self.cfg.progress)
            self._t0 = time.time()
            try:
                # SB3 counts decisions; the callback stops at the env-step budget first
                self.learner.learn(total_timesteps=self.budget, callback=cb if callback is None else [cb, callback],
                                   tb_log_name=self.kind,
                                   reset_num_timesteps=not resume)
            finally:
                self.wall_time += time.time() - self._t0
                self._t0 = None
                cb.close_bar()
            self.save_checkpoint()
        policy = _policy(self.venv.observation_space, self.venv.action_space, self.cfg.policy_hidden)
        policy.load_state_dict(self.learner.policy.state_dict())
        training = {"env_steps": self.env_steps, "decisions": int(self.learner.num_timesteps),
                    "wall_time": self.wall_time, "seed": self.cfg.seed, **self.history}
        return Agent(kind=self.kind, policy=policy, env_id=self.env_id, env_kwargs=self.env_kwargs,
                     reward=self.cfg.reward, option_steps=self.cfg.option_steps, policy_hidden=self.cfg.policy_hidden,
                     library=self.library, config=self.cfg.to_dict(), training=training)


def load_library_for(cfg: ComposeConfig) -> tuple[OptionLibrary, str, dict[str, Any]]:
    """The library ``cfg`` names, the env id and the full-task kwargs; refuses options of another env."""
    d = cfg.library
    lib_dir = d / "library" if (d / "library" / "library.json").exists() else d
    lib = OptionLibrary.load(lib_dir)
    env_id = cfg.env or lib.env_id
    if env_id != lib.env_id:
        raise HirlError(f"option library {lib_dir} was discovered on {lib.env_id}, not {env_id}: options only "
                        f"compose on their own env (discover options on {env_id} first)")
    kw = {**lib.env_kwargs, **task_kwargs(env_id), **parse_env_kwargs(cfg.env_kwargs)}
    probe = make_env(env_id, **kw)
    try:
        lib.check_env(probe)
    finally:
        probe.close()
    return lib, env_id, kw


def compose(cfg: ComposeConfig, *, callback: BaseCallback | None = None) -> dict[str, Agent]:
    """Train the hierarchical agent (and with ``flat_baseline`` the flat one), save them under ``cfg.out``
    (``agent/``, ``flat/``), score them and the manual switch on the same seeded episodes, and write
    ``summary.json``. Returns the agents by kind.

    ``callback``: an extra SB3 callback, run after hirl's own in each training (hierarchical, then flat;
    SB3 re-initialises it for each). SB3's ``num_timesteps`` counts high-level decisions; the env steps an
    option ran are each step's ``infos[i]["option_steps"]``."""
    torch.set_num_threads(cfg.torch_threads)
    lib, env_id, kw = load_library_for(cfg)
    out = cfg.out
    if (out / "agent" / "agent.json").exists() and not (cfg.force or cfg.resume):
        raise HirlError(f"{out / 'agent'} already holds an agent; pass --force to overwrite or --resume")
    if (out / "checkpoint_hierarchical.pt").exists() and not (cfg.resume or cfg.force):
        raise HirlError(f"{out} holds a checkpoint; pass --resume to continue it or --force to start over")
    out.mkdir(parents=True, exist_ok=True)
    if cfg.force and not cfg.resume:
        for sub in ("agent", "flat"):
            shutil.rmtree(out / sub, ignore_errors=True)
    atomic_write_bytes(out / "config.json", json.dumps(cfg.to_dict(), indent=1).encode())
    kinds = ["hierarchical"] + (["flat"] if cfg.flat_baseline else [])
    agents: dict[str, Agent] = {}
    summary: dict[str, Any] = {"env_id": env_id, "env_kwargs": kw, "budget_env_steps": cfg.steps,
                               "seed": cfg.seed, "reward": cfg.reward, "option_steps": cfg.option_steps}
    for kind in kinds:
        resume = cfg.resume and (out / f"checkpoint_{kind}.pt").exists()
        run = _Run(kind=kind, cfg=cfg, env_id=env_id, env_kwargs=kw, library=lib if kind == "hierarchical" else None,
                   out=out / ("agent" if kind == "hierarchical" else "flat"))
        agent = run.learn(resume=resume, callback=callback)
        agent.save(out / ("agent" if kind == "hierarchical" else "flat"))
        if cfg.eval_episodes:
            agent.save_metrics(evaluate_agent(agent, episodes=cfg.eval_episodes, progress=cfg.progress))
        agents[kind] = agent
        summary[kind] = {**agent.metrics, "env_steps": agent.training["env_steps"],
                         "wall_time": agent.training["wall_time"]}
    if cfg.eval_episodes:
        summary["manual_switch"] = manual_switch_on_task(lib, episodes=cfg.eval_episodes, env_kwargs=kw,
                                                         progress=cfg.progress)
        if lib.prior is not None:
            from hirl.evaluate import learned_switch

            summary["learned_switch"] = learned_switch(lib, episodes=cfg.eval_episodes, env_kwargs=kw,
                                                       progress=cfg.progress)
    atomic_write_bytes(out / "summary.json", json.dumps(summary, indent=1).encode())
    return agents


def manual_switch_on_task(lib: OptionLibrary, *, episodes: int, env_kwargs: dict[str, Any],
                          seed: int = 10_000, progress: bool = False) -> dict[str, Any]:
    """The paper's manual switch scored on the composition's task and seeds (ends on success), or why not."""
    from hirl.evaluate import manual_switch

    try:
        return manual_switch(lib, episodes=episodes, seed=seed, env_kwargs=env_kwargs, progress=progress)
    except ValueError as exc:  # no matched intentions: the library was not scored
        return {"skipped": str(exc)}
