"""Experts trained by hirl itself: SB3 SAC on one behaviour's labelled task (``hirl experts``).

For envs without scripted experts (Walker-2D, Humanoid) each behaviour's expert is SAC trained on
:class:`~hirl.envs.base.SkillTaskWrapper` (the env with that behaviour's reward, no label in the
observation). Training shows progress, logs to tensorboard, checkpoints atomically (weights, optimizers,
entropy coefficient, replay buffer, RNG states) and resumes with ``resume=True``. The result is
``DIR/<skill>.pt``: the actor's tensors only (a few hundred kB, weights-only loading) with the spaces
and the measured return, which the env's ``make_expert`` loads. SIGINT or SIGTERM during training stops
the run at the next env step with a checkpoint and the expert written (a second signal stops at once), so
a long run can be stopped at any time without losing the steps since its last periodic checkpoint.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor

from hirl.checkpoint import (
    global_rng_state,
    load_checkpoint,
    save_checkpoint,
    set_global_rng_state,
    set_learner_parameters,
    stop_on_signal,
)
from hirl.envs import make_env
from hirl.envs.base import SkillTaskWrapper, skill_info
from hirl.envs.episode_record import EpisodeRecorder
from hirl.envs.expert_policy import EXPERT_KIND
from hirl.errors import CheckpointError
from hirl.learner_state import learner_state, restore_learner_state
from hirl.progress import StepBar
from hirl.spaces import describe_space

CHECKPOINT_KIND = "hirl-expert-checkpoint"


def _before_of(ck: dict[str, Any]) -> dict[str, Any]:
    """The env steps and wall seconds a checkpoint's run was warm-started with (none if it predates them)."""
    return json.loads(ck["before"]) if "before" in ck else {"env_steps": 0, "wall_time": 0.0}


class _ExpertCallback(BaseCallback):
    def __init__(self, run: ExpertRun, progress: bool):
        super().__init__()
        self.run = run
        self.bar = StepBar(enabled=progress, desc=f"expert {run.skill_name}")
        self.ret = run.episode_return  # the episode under way's return so far (a resume's replayed one)
        self.halted = False
        """A stop was requested: the checkpoint was written at a rollout start and SB3's loop ends."""

    def _on_training_start(self) -> None:
        self.bar.open(self.run.steps, self.model.num_timesteps)

    def _on_rollout_start(self) -> None:
        # between two env steps, each stored and trained on: where a checkpoint holds a consistent state
        run = self.run
        if run.stop_requested:
            self.halted = True  # _on_step ends the loop before the next transition is kept
        if self.halted or self.model.num_timesteps - run.last_ckpt >= run.checkpoint_every:
            run.episode_return = self.ret
            run.save_checkpoint()

    def _on_step(self) -> bool:
        self.ret += float(self.locals["rewards"][0])
        if self.locals["dones"][0]:
            self.run.returns.append(round(self.ret, 2))
            self.run.return_steps.append(int(self.model.num_timesteps))
            self.logger.record("expert/episode_return", self.ret)
            self.ret = 0.0
        recent = self.run.returns[-10:]
        self.bar.advance_to(self.model.num_timesteps, **({"return": f"{np.mean(recent):.0f}"} if recent else {}))
        return not self.halted

    def close(self) -> None:
        self.bar.close()


class ExpertRun:
    """SAC on one skill's labelled task, with checkpoints in ``out / <skill>.ckpt``."""

    def __init__(self, *, env_id: str, env_kwargs: dict[str, Any], skill: int, out: Path, steps: int, seed: int = 0,
                 checkpoint_every: int = 20_000, learning_starts: int = 10_000, net_arch: tuple[int, ...] = (256, 256)):
        self.env_id, self.env_kwargs, self.skill, self.out = env_id, dict(env_kwargs), int(skill), Path(out)
        self.steps, self.seed, self.checkpoint_every = int(steps), int(seed), int(checkpoint_every)
        env = self._task_env()
        self.skill_name = skill_info(env).skill_names[self.skill]
        # SB3's episode monitor inside, the record of the episode under way outside (a checkpoint keeps it)
        self.env = EpisodeRecorder(Monitor(env))
        self.net_arch = list(net_arch)
        self.learner = SAC("MlpPolicy", self.env, seed=seed, device="cpu", verbose=0, learning_starts=learning_starts,
                           tensorboard_log=str(self.out / "tb"), policy_kwargs={"net_arch": self.net_arch})
        self.returns: list[float] = []
        self.return_steps: list[int] = []
        self.wall_time = 0.0
        self.last_ckpt = 0
        self.episode_return = 0.0
        """The episode under way's return so far, as of the last checkpoint (kept in it)."""
        self._t0: float | None = None
        self.init_from: str | None = None
        self.before: dict[str, Any] = _before_of({})
        """Env steps and wall seconds of the runs this one was warm-started from (see :meth:`totals`)."""
        self.stop_requested = False
        """Set by SIGINT / SIGTERM during :meth:`learn` (:func:`~hirl.checkpoint.stop_on_signal`) or by the
        caller: stop at the next env step."""

    def _task_env(self) -> SkillTaskWrapper:
        """The env on this run's skill's task: its reward, no label in the observation."""
        env = make_env(self.env_id, **{k: v for k, v in self.env_kwargs.items() if k != "experts"})
        return SkillTaskWrapper(env, self.skill, label_in_obs=False)

    def _count_before(self, env_steps: int, wall_time: float) -> None:
        """Add env steps and wall seconds spent outside this run's SAC (a warm start's source, a refill)."""
        self.before = {"env_steps": int(self.before["env_steps"]) + int(env_steps),
                       "wall_time": float(self.before["wall_time"]) + float(wall_time)}

    @property
    def checkpoint_path(self) -> Path:
        return self.out / f"{self.skill_name}.ckpt"

    def _log_ent_coef(self) -> torch.Tensor:
        t = self.learner.log_ent_coef  # SAC's learned entropy coefficient (not in its state dicts)
        assert t is not None
        return t

    @property
    def expert_path(self) -> Path:
        return self.out / f"{self.skill_name}.pt"

    def save_checkpoint(self, path: Path | None = None, *, replay: bool = True) -> None:
        """Checkpoint to ``path`` (default :attr:`checkpoint_path`). ``replay=False`` leaves the replay buffer
        out (a few MB, small enough to ship): such a copy continues only through :meth:`warm_start`."""
        m = self.learner
        save_checkpoint(self.checkpoint_path if path is None else path, {
            "env_id": self.env_id, "skill": self.skill, **learner_state(m, replay=replay),
            "episode_return": float(self.episode_return), "wall_time": self.elapsed,
            "returns": json.dumps([self.returns, self.return_steps]), "has_replay": bool(replay),
            "rng": global_rng_state(), "init_from": self.init_from or "",
            "before": json.dumps(self.before)}, kind=CHECKPOINT_KIND)
        if path is None:
            self.last_ckpt = int(m.num_timesteps)

    @property
    def elapsed(self) -> float:
        """Wall seconds of training in this run (without the runs it was warm-started from)."""
        return self.wall_time + (time.time() - self._t0 if self._t0 is not None else 0.0)

    def totals(self) -> dict[str, float]:
        """Env steps and wall seconds of SAC in all: this run's plus those of the runs it was warm-started
        from (each ``--init-from`` adds its source's totals)."""
        return {"env_steps": self.before["env_steps"] + int(self.learner.num_timesteps),
                "wall_time": self.before["wall_time"] + self.elapsed}

    def load_checkpoint(self) -> None:
        p = self.checkpoint_path
        ck = load_checkpoint(p, kind=CHECKPOINT_KIND)
        self._load_networks(p, ck, "use another --out")
        if not ck.get("has_replay", True):
            raise CheckpointError(f"{p}: has no replay buffer (a --ship copy), so it cannot be resumed; start a "
                                  f"run from it with --init-from {p} and another --out")
        m = self.learner
        self.wall_time = float(ck["wall_time"])
        self.returns, self.return_steps = json.loads(ck["returns"])
        self.init_from = ck.get("init_from") or None
        self.before = _before_of(ck)
        set_global_rng_state(ck["rng"])
        assert m.env is not None
        replayed = restore_learner_state(m, ck, p, venv=m.env, seed=self.seed + int(ck["num_timesteps"]),
                                         parameters=False)
        self.episode_return = float(ck.get("episode_return", 0.0)) if replayed else 0.0
        self.last_ckpt = m.num_timesteps

    def _load_networks(self, path: str | Path, ck: dict[str, Any], fix: str) -> None:
        """Set the SAC networks and entropy coefficient from checkpoint ``ck`` (read from ``path``)."""
        if ck["env_id"] != self.env_id or int(ck["skill"]) != self.skill:
            raise CheckpointError(f"{path}: a checkpoint of {ck['env_id']} skill {ck['skill']}, not {self.env_id} "
                                  f"skill {self.skill}; {fix}")
        set_learner_parameters(self.learner, ck["learner"] if "learner" in ck else ck["params"], path)
        with torch.no_grad():
            self._log_ent_coef().copy_(ck["log_ent_coef"])

    def warm_start(self, path: str | Path) -> None:
        """Start from the networks and entropy coefficient of another run's checkpoint of the same env and
        skill (e.g. after the skill's reward was changed); the replay buffer and the step count start afresh."""
        ck = load_checkpoint(path, kind=CHECKPOINT_KIND)
        self._load_networks(path, ck, "--init-from needs one of the same env and skill")
        self.init_from = str(path)
        self.before = _before_of(ck)
        self._count_before(int(ck["num_timesteps"]), float(ck["wall_time"]))

    def refill(self, steps: int, *, seed: int | None = None) -> int:
        """Put ``steps`` env steps of the current policy (its stochastic actions, as SAC collects) in the replay
        buffer, with no gradient step: after :meth:`warm_start`, whose buffer starts empty, SAC's first updates
        then see the data of the policy they continue instead of a few thousand random actions. The steps and
        wall seconds count with the warm start's in :meth:`totals`. Returns the episodes the refill ended."""
        m = self.learner
        buffer = m.replay_buffer
        assert buffer is not None
        env = self._task_env()
        t0, episodes = time.time(), 0
        obs, _ = env.reset(seed=self.seed + 7_777 if seed is None else seed)
        try:
            for _ in range(int(steps)):
                action, _ = m.predict(obs, deterministic=False)
                next_obs, reward, terminated, truncated, _ = env.step(action)
                # as SB3 stores a transition: the action scaled to [-1, 1], a time limit marked as no terminal
                buffer.add(obs[None], next_obs[None], m.policy.scale_action(action)[None],
                           np.array([reward], dtype=np.float32), np.array([terminated or truncated]),
                           [{"TimeLimit.truncated": bool(truncated and not terminated)}])
                obs = next_obs
                if terminated or truncated:
                    episodes += 1
                    obs, _ = env.reset()
        finally:
            env.close()
        self._count_before(steps, time.time() - t0)
        return episodes

    @property
    def stopped(self) -> bool:
        """Whether :meth:`learn` ended before ``steps`` because a stop was requested (see :attr:`stop_requested`)."""
        return self.stop_requested and self.learner.num_timesteps < self.steps

    def learn(self, *, resume: bool = False, progress: bool = True, callback: BaseCallback | None = None) -> Path:
        """Train up to ``steps`` env steps (from the checkpoint with ``resume``); write the checkpoint and the
        expert, also when a signal stopped it early (:attr:`stopped`). ``callback``: an extra SB3 callback, run
        after hirl's own."""
        self.out.mkdir(parents=True, exist_ok=True)
        if resume:
            if not self.checkpoint_path.exists():
                raise CheckpointError(f"--resume: no checkpoint at {self.checkpoint_path}; run without --resume")
            self.load_checkpoint()
        if self.learner.num_timesteps < self.steps:
            cb = _ExpertCallback(self, progress)
            self._t0 = time.time()
            try:
                with stop_on_signal(self):
                    self.learner.learn(total_timesteps=self.steps - self.learner.num_timesteps,
                                       callback=cb if callback is None else [cb, callback],
                                       reset_num_timesteps=not resume, tb_log_name=self.skill_name)
            finally:
                self.wall_time += time.time() - self._t0
                self._t0 = None
                cb.close()
            if not cb.halted:  # a stopped run wrote its checkpoint at the rollout boundary
                self.episode_return = cb.ret
                self.save_checkpoint()
        return self.save_expert()

    def save_expert(self, path: Path | None = None) -> Path:
        """Write the expert (actor and meta) to ``path`` (default :attr:`expert_path`)."""
        totals = self.totals()
        meta = {"env_id": self.env_id, "skill": self.skill, "skill_name": self.skill_name, "algo": "sac",
                "net_arch": self.net_arch, "observation_space": describe_space(self.env.observation_space),
                "action_space": describe_space(self.env.action_space), "env_steps": int(self.learner.num_timesteps),
                "wall_time": self.wall_time, "seed": self.seed, "init_from": self.init_from,
                "total_env_steps": totals["env_steps"], "total_wall_time": totals["wall_time"],
                "last_returns": self.returns[-10:]}
        path = self.expert_path if path is None else path
        save_checkpoint(path, {"meta": json.dumps(meta), "actor": self.learner.actor.state_dict()}, kind=EXPERT_KIND)
        return path

    def ship(self, directory: str | Path) -> tuple[Path, Path]:
        """Copies small enough for git: ``directory/<skill>.pt`` (the expert) and ``directory/<skill>.ckpt``
        (the checkpoint without its replay buffer), which a later run continues with ``--init-from``."""
        directory = Path(directory)
        ckpt, expert = directory / f"{self.skill_name}.ckpt", directory / f"{self.skill_name}.pt"
        self.save_checkpoint(ckpt, replay=False)
        self.save_expert(expert)
        return ckpt, expert


def expert_returns(env_id: str, env_kwargs: dict[str, Any], *, skills: list[int] | None = None, episodes: int = 10,
                   seed: int = 50_000) -> dict[str, dict[str, float]]:
    """Each skill's expert (from ``env_kwargs["experts"]``; ``skills``: which, default all) on its own skill,
    as demos use it (the env's ``make_expert``): mean return, success, episode length, the fraction of
    episodes that ended in a fall (terminated before the time limit) and, where the env reports it, the
    mean x velocity."""
    env = make_env(env_id, **env_kwargs)
    base = skill_info(env)
    out: dict[str, dict[str, float]] = {}
    for k in range(len(base.skill_names)) if skills is None else skills:
        rets, succ, lengths, falls, vx = [], [], [], [], []
        for e in range(episodes):
            rng = np.random.default_rng(seed + e)
            ep = {"return": 0.0, "steps": 0, "vx": 0.0}

            def on(info: dict[str, Any], k: int = k, ep: dict[str, float] = ep) -> None:
                ep["return"] += float(info["skill_rewards"][k])
                ep["steps"] += 1
                ep["vx"] += float(info.get("x_velocity", np.nan))

            info, terminated = _run_with(env, k, rng, seed + e, on)
            rets.append(ep["return"])
            succ.append(bool(info["skill_success"][k]))
            lengths.append(ep["steps"])
            falls.append(terminated)
            vx.append(ep["vx"] / max(ep["steps"], 1))
        out[base.skill_names[k]] = {"return": float(np.mean(rets)), "success": float(np.mean(succ)),
                                    "length": float(np.mean(lengths)), "max_length": float(max(lengths)),
                                    "falls": float(np.mean(falls)), "x_velocity": float(np.mean(vx))}
    env.close()
    return out


def _run_with(env: gym.Env, skill: int, rng: np.random.Generator, seed: int, on_step: Any
              ) -> tuple[dict[str, Any], bool]:
    """One episode of ``skill``'s expert: the last info, and whether it ended by termination (a fall)."""
    obs, info = env.reset(seed=seed)
    expert = skill_info(env).make_expert(skill, rng)
    term = trunc = False
    while not (term or trunc):
        obs, _, term, trunc, info = env.step(expert(obs))
        on_step(info)
    return info, bool(term)
