"""A composed agent and the env it acts in: :class:`OptionEnv` (the full task seen through the frozen options:
an action picks an option, which runs for ``option_steps`` env steps), :func:`full_task_env` (the env's
``FULL_TASK`` with its sparse or shaped reward), :class:`Agent` (a hierarchical or flat PPO policy, saved as a
directory that stands alone) and :func:`evaluate_agent` (full-task success over seeded episodes). The
training is :mod:`hirl.hierarchy`'s.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.policies import ActorCriticPolicy
from tqdm.auto import tqdm

from hirl.checkpoint import (
    atomic_write_bytes,
    load_checkpoint,
    read_json_meta,
    save_checkpoint,
)
from hirl.config import HELD_OUT_SEED
from hirl.envs import full_task_of, make_env
from hirl.errors import CheckpointError, HirlError
from hirl.options.library import OptionLibrary
from hirl.spaces import describe_space, space_from_description

AGENT_KIND = "hirl-agent"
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
def agent_policy(obs_space: gym.Space, act_space: gym.Space, hidden: tuple[int, ...]) -> ActorCriticPolicy:
    """The PPO policy network of an agent (hierarchical or flat), as saved and loaded."""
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
        policy = agent_policy(obs_space, act_space, hidden)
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
def evaluate_agent(agent: Agent, *, episodes: int = 100, seed: int = HELD_OUT_SEED, deterministic: bool = True,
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
