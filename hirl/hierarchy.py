"""Stage two, composition: a high-level policy that picks among the frozen options of an option library.
The agent, its option env and its evaluation are :mod:`hirl.agent`'s; the training is here.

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
import os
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
from stable_baselines3.common.vec_env import DummyVecEnv

from hirl.agent import (
    AGENT_KIND,
    FORMAT_VERSION,
    Agent,
    OptionEnv,
    TaskReward,
    agent_policy,
    evaluate_agent,
    format_agent_table,
    full_task_env,
    task_kwargs,
)
from hirl.checkpoint import (
    atomic_write_bytes,
    global_rng_state,
    load_checkpoint,
    save_checkpoint,
    set_global_rng_state,
)
from hirl.config import HELD_OUT_SEED, ComposeConfig, parse_env_kwargs
from hirl.config.compose import RUN_OPTIONS as COMPOSE_RUN_OPTIONS
from hirl.config.rules import refuse_changed_settings
from hirl.envs import make_env
from hirl.envs.episode_record import EpisodeRecorder
from hirl.errors import CheckpointError, HirlError, NonFiniteError
from hirl.learner_state import learner_state, restore_learner_state
from hirl.options.library import OptionLibrary, library_dir
from hirl.progress import StepBar
from hirl.spawn import start, stop

CHECKPOINT_KIND = "hirl-compose-checkpoint"

class _ComposeCallback(BaseCallback):
    """Counts env steps (options run several), shows progress, records full-task success, checkpoints, and
    stops at the env-step budget."""

    def __init__(self, run: _Run, *, progress: bool, position: int = 0):
        super().__init__()
        self.run = run
        self.bar = StepBar(enabled=progress, desc=f"compose {run.kind}", position=position)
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
            return EpisodeRecorder(Monitor(env))  # a checkpoint keeps the episode under way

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
        refuse_changed_settings(self.cfg.settings.to_dict(), json.loads(ck["config"]), p, COMPOSE_RUN_OPTIONS)
        self.env_steps, self.wall_time = int(ck["env_steps"]), float(ck["wall_time"])
        self.history = json.loads(ck["history"])
        set_global_rng_state(ck["rng"])
        # the episodes under way replayed; where they cannot be, fresh ones seeded from the checkpoint's env step
        restore_learner_state(self.learner, ck, p, venv=self.venv, seed=self.cfg.seed + self.env_steps)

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

    def learn(self, *, resume: bool, callback: BaseCallback | None = None, position: int = 0) -> Agent:
        if resume:
            if not self.checkpoint_path.exists():
                raise CheckpointError(f"--resume: no checkpoint at {self.checkpoint_path}; run without --resume")
            self.load_checkpoint()
        elif self.kind == "hierarchical" and self.cfg.prior_init and self.library is not None \
                and self.library.prior is not None and self.library.intention.categorical:
            self.warm_start_from_prior(self.cfg.prior_init)
        if self.env_steps < self.budget:
            cb = _ComposeCallback(self, progress=self.cfg.progress, position=position)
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
        policy = agent_policy(self.venv.observation_space, self.venv.action_space, self.cfg.policy_hidden)
        policy.load_state_dict(self.learner.policy.state_dict())
        training = {"env_steps": self.env_steps, "decisions": int(self.learner.num_timesteps),
                    "wall_time": self.wall_time, "seed": self.cfg.seed, **self.history}
        return Agent(kind=self.kind, policy=policy, env_id=self.env_id, env_kwargs=self.env_kwargs,
                     reward=self.cfg.reward, option_steps=self.cfg.option_steps, policy_hidden=self.cfg.policy_hidden,
                     library=self.library, config=self.cfg.to_dict(), training=training)


def load_library_for(cfg: ComposeConfig) -> tuple[OptionLibrary, str, dict[str, Any]]:
    """The library ``cfg`` names, the env id and the full-task kwargs; refuses options of another env."""
    lib_dir = library_dir(cfg.library)
    lib = OptionLibrary.load(lib_dir)
    env_id = cfg.env or lib.env_id
    if env_id != lib.env_id:
        raise HirlError(f"option library {lib_dir} was discovered on {lib.env_id}, not {env_id}: options only "
                        f"compose on their own env (discover options on {env_id} first)")
    kw = compose_task_kwargs(cfg, env_id, lib.env_kwargs)
    probe = make_env(env_id, **kw)
    try:
        lib.check_env(probe)
    finally:
        probe.close()
    return lib, env_id, kw


def compose_task_kwargs(cfg: ComposeConfig, env_id: str, options_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The env kwargs of ``cfg``'s composition: the options' own (as a library stores them, JSON's types), the
    env's full task's, and ``cfg.env_kwargs``."""
    return {**json.loads(json.dumps(options_kwargs)), **task_kwargs(env_id), **parse_env_kwargs(cfg.env_kwargs)}


def compose(cfg: ComposeConfig, *, callback: BaseCallback | None = None, flat: Any = None,
            waiting: Callable[[], None] | None = None) -> dict[str, Agent]:
    """Train the hierarchical agent (and with ``flat_baseline`` the flat one), save them under ``cfg.out``
    (``agent/``, ``flat/``), score them and the manual switch on the same seeded episodes, and write
    ``summary.json``. Returns the agents by kind.

    ``callback``: an extra SB3 callback, run after hirl's own in each training (hierarchical, then flat;
    SB3 re-initialises it for each). SB3's ``num_timesteps`` counts high-level decisions; the env steps an
    option ran are each step's ``infos[i]["option_steps"]``.

    ``flat``: the process of :func:`start_flat_baseline` for this ``cfg``, started before the options existed
    (``hirl run`` starts it with discovery): compose waits for its agent instead of training one. ``waiting``: called
    once this process's own work is done and it waits for the flat baseline's process (its core is free)."""
    torch.set_num_threads(cfg.torch_threads)
    lib, env_id, kw = load_library_for(cfg)
    out = cfg.out
    if (out / "agent" / "agent.json").exists() and not (cfg.force or cfg.resume):
        raise HirlError(f"{out / 'agent'} already holds an agent; pass --force to overwrite or --resume")
    if (out / "checkpoint_hierarchical.pt").exists() and not (cfg.resume or cfg.force):
        raise HirlError(f"{out} holds a checkpoint; pass --resume to continue it or --force to start over")
    out.mkdir(parents=True, exist_ok=True)
    if cfg.force and not cfg.resume:
        for sub in ("agent",) if flat is not None else ("agent", "flat"):
            shutil.rmtree(out / sub, ignore_errors=True)
    atomic_write_bytes(out / "config.json", json.dumps(cfg.to_dict(), indent=1).encode())
    kinds = ["hierarchical"] + (["flat"] if cfg.flat_baseline else [])
    agents: dict[str, Agent] = {}
    summary: dict[str, Any] = {"env_id": env_id, "env_kwargs": kw, "budget_env_steps": cfg.steps,
                               "seed": cfg.seed, "reward": cfg.reward, "option_steps": cfg.option_steps}
    # flat PPO beside the hierarchical training, in a process of its own, where there is a core for it and no
    # extra callback to run in both (each training is seeded at its start, so the agents are the same)
    beside = cfg.parallel and len(kinds) == 2 and callback is None and (os.cpu_count() or 1) >= 2
    if flat is not None and not cfg.flat_baseline:
        raise ValueError("compose: a flat baseline's process was given for a config without flat_baseline")
    if flat is None and beside:
        flat = start(_flat_in_own_process, cfg, name="hirl-compose-flat")
    try:
        for kind in kinds if flat is None else kinds[:1]:
            agents[kind] = _train_kind(cfg, kind, lib, env_id, kw, callback=callback)
        if flat is not None:
            if cfg.eval_episodes and lib.prior is not None:  # on this core while the flat process works
                summary["learned_switch"] = _switch("learned", lib, cfg, kw)
            if waiting is not None:
                waiting()
            flat.join()
            if flat.exitcode != 0:
                raise HirlError(f"compose {out}: the flat baseline's process failed (exit code {flat.exitcode}; "
                                f"its message is above); --resume continues from its last checkpoint")
            agents["flat"] = Agent.load(out / "flat")
            if json.dumps(agents["flat"].env_kwargs, sort_keys=True) != json.dumps(kw, sort_keys=True):
                raise HirlError(f"compose {out}: the flat baseline was trained on {agents['flat'].env_kwargs}, not the "
                                f"task of these options ({kw}); run compose with --force")
            if (out / _SWITCH_FILE).exists():  # the flat process scored the manual switch after its own training
                summary["manual_switch"] = json.loads((out / _SWITCH_FILE).read_text())
                (out / _SWITCH_FILE).unlink()
    finally:
        stop(flat)
    for kind, agent in agents.items():
        summary[kind] = {**agent.metrics, "env_steps": agent.training["env_steps"],
                         "wall_time": agent.training["wall_time"]}
    if cfg.eval_episodes:
        if "manual_switch" not in summary:
            summary["manual_switch"] = _switch("manual", lib, cfg, kw)
        if lib.prior is not None and "learned_switch" not in summary:
            summary["learned_switch"] = _switch("learned", lib, cfg, kw)
    atomic_write_bytes(out / "summary.json", json.dumps(summary, indent=1).encode())
    return agents


def _switch(kind: str, lib: OptionLibrary, cfg: ComposeConfig, kw: dict[str, Any]) -> dict[str, Any]:
    """The paper's manual switch (or why not) or the learned one (g alone), on the composition's task and seeds."""
    from hirl.switching import learned_switch, manual_switch_or_why_not

    if kind == "manual":
        return manual_switch_or_why_not(lib, episodes=cfg.eval_episodes, seed=HELD_OUT_SEED, env_kwargs=kw,
                                        progress=cfg.progress)
    return learned_switch(lib, episodes=cfg.eval_episodes, env_kwargs=kw, progress=cfg.progress)


def _train_kind(cfg: ComposeConfig, kind: str, lib: OptionLibrary | None, env_id: str, kw: dict[str, Any], *,
                callback: BaseCallback | None = None, position: int = 0) -> Agent:
    """Train one kind (hierarchical over the library's options, or flat), save it under ``cfg.out`` (``agent/``,
    ``flat/``) and score it on the full task."""
    out = cfg.out / ("agent" if kind == "hierarchical" else "flat")
    resume = cfg.resume and (cfg.out / f"checkpoint_{kind}.pt").exists()
    run = _Run(kind=kind, cfg=cfg, env_id=env_id, env_kwargs=kw, library=lib if kind == "hierarchical" else None,
               out=out)
    agent = run.learn(resume=resume, callback=callback, position=position)
    agent.save(out)
    if cfg.eval_episodes:
        agent.save_metrics(evaluate_agent(agent, episodes=cfg.eval_episodes, progress=cfg.progress))
    return agent


_SWITCH_FILE = "manual_switch.json"
"""Where the flat baseline's process leaves the manual switch's scores for ``compose`` (removed once read)."""


def _flat_in_own_process(cfg: ComposeConfig) -> None:
    """The flat baseline of ``compose(cfg)``, trained, saved and scored, then the manual switch scored on the
    same episodes as in ``compose`` (so both cores work while the hierarchical agent is scored): a spawned
    process's entry point."""
    torch.set_num_threads(cfg.torch_threads)
    lib, env_id, kw = load_library_for(cfg)
    _train_kind(cfg, "flat", lib, env_id, kw, position=1)
    if cfg.eval_episodes:
        switch = _switch("manual", lib, cfg, kw)
        atomic_write_bytes(cfg.out / _SWITCH_FILE, json.dumps(switch).encode())


def start_flat_baseline(cfg: ComposeConfig, env_id: str, options_kwargs: dict[str, Any], *, nice: int = 19) -> Any:
    """The flat baseline of ``compose(cfg)`` on ``env_id``'s full task (:func:`compose_task_kwargs` of the options'
    env kwargs), trained, saved and scored in a spawned process at a lower priority (``nice``): it needs no options,
    so it can start before they exist and work where the jobs ahead of it leave a core idle. Pass the process to
    ``compose(cfg, flat=...)``."""
    return start(_flat_before_options, cfg, env_id, compose_task_kwargs(cfg, env_id, options_kwargs),
                 name="hirl-compose-flat", nice=nice)


def _flat_before_options(cfg: ComposeConfig, env_id: str, kw: dict[str, Any]) -> None:
    torch.set_num_threads(cfg.torch_threads)
    _train_kind(cfg, "flat", None, env_id, kw, position=2)


__all__ = ["AGENT_KIND", "CHECKPOINT_KIND", "FORMAT_VERSION", "Agent", "OptionEnv", "TaskReward", "compose",
           "compose_task_kwargs", "evaluate_agent", "format_agent_table", "full_task_env", "load_library_for",
           "start_flat_baseline", "task_kwargs"]
