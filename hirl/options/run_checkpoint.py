"""A discover run's checkpoint, a part of :class:`IntentionGAN`: everything a resume needs to go on as if
never stopped (the learner, D, the posterior, their optimizers, the history, every RNG, the E-step's
labels and g, SAC's replay buffer), written atomically; a resume that would change the run is refused."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from hirl.checkpoint import (
    global_rng_state,
    load_checkpoint,
    save_checkpoint,
    set_global_rng_state,
    set_learner_parameters,
)
from hirl.config import DiscoverConfig, DiscoverSettings
from hirl.demos import DemoSet
from hirl.errors import CheckpointError, ConfigError
from hirl.learner_state import learner_state, restore_learner_state
from hirl.options.bc import BCTerm
from hirl.options.intention import IntentionSpace
from hirl.options.learners import TrainingHistory
from hirl.options.networks import Discriminator, IntentionPosterior
from hirl.options.resume import check_resume_config
from hirl.options.structure import DemoStructure

CHECKPOINT_KIND = "hirl-discover-checkpoint"


class RunCheckpoint:
    """Checkpoint writing and reading of :class:`~hirl.options.trainer.IntentionGAN` (a mixin: the attributes
    below are the run's, set by its constructor)."""

    config: DiscoverConfig
    settings: DiscoverSettings
    demos: DemoSet
    env_id: str
    env_kwargs: dict[str, Any]
    learner: BaseAlgorithm
    venv: VecEnv
    space: IntentionSpace
    discriminator: Discriminator
    posterior: IntentionPosterior
    disc_opt: torch.optim.Optimizer
    post_opt: torch.optim.Optimizer
    history: TrainingHistory
    updates: int
    wall_time: float
    rng: np.random.Generator
    obs_dim: int
    out: Path
    structure: DemoStructure
    _learn_t0: float | None
    _callback: Any
    bc: BCTerm
    _read_checkpoint: dict[str, Any] | None
    _callback_state: dict[str, Any] | None

    @property
    def checkpoint_path(self) -> Path:
        return self.out / "checkpoint.pt"

    push_prior: Callable[[], None]  # (IntentionGAN's: g handed to the rollout envs)

    def save_checkpoint(self, path: Path | None = None) -> Path:
        path = path or self.checkpoint_path
        payload: dict[str, Any] = {
            "config": json.dumps(self.config.to_dict()),
            "demos_sha256": self.demos.sha256(),
            "env_id": self.env_id,
            "env_kwargs": json.dumps(self.env_kwargs),
            **learner_state(self.learner),
            "discriminator": self.discriminator.state_dict(),
            "posterior": self.posterior.state_dict(),
            "disc_opt": self.disc_opt.state_dict(),
            "post_opt": self.post_opt.state_dict(),
            "history": json.dumps(self.history.to_dict()),
            "updates": self.updates,
            # the time of this learn() call so far too: a resumed run's total stays right
            "wall_time": self.wall_time + (time.time() - self._learn_t0 if self._learn_t0 is not None else 0.0),
            "rng": {
                **global_rng_state(),
                "gan": json.dumps(self.rng.bit_generator.state),
                "intention_wrappers": json.dumps(self.venv.env_method("get_rng_state")),
            },
        }
        cb = self._callback
        if cb is not None:  # when D last trained (off-policy)
            payload["callback"] = {"last_disc": int(cb.last_disc if cb.last_disc is not None else -1)}
        st = self.structure
        if st.labels is not None:
            payload["segment_labels"] = torch.as_tensor(st.labels)
            payload["segment_stats"] = json.dumps(st.stats)
        if st.prior is not None:
            payload["prior"] = st.prior.state_dict()
        save_checkpoint(path, payload, kind=CHECKPOINT_KIND)
        return path

    def check_checkpoint(self, ck: dict[str, Any], path: Path) -> None:
        """Refuse to resume the checkpoint ``ck`` (read from ``path``) where this run is not its continuation:
        another env, other settings, other demos, or a budget it is already past."""
        if ck["env_id"] != self.env_id or json.loads(ck["env_kwargs"]) != self.env_kwargs:
            raise CheckpointError(
                f"{path}: made for env {ck['env_id']} {ck['env_kwargs']}, not {self.env_id} "
                f"{json.dumps(self.env_kwargs)}; use a fresh --out or the same --env/--env-kwargs")
        check_resume_config(self.config, json.loads(ck["config"]), path, env_id=self.env_id)
        if "demos_sha256" in ck and ck["demos_sha256"] != self.demos.sha256():
            raise CheckpointError(f"{path}: was trained on other demonstrations than {self.demos.path} (their "
                                  "pairs differ); resume with the demos it was trained on, or use a fresh --out")
        c = self.config
        done = int(ck["num_timesteps"])
        # the learner trains in whole rollouts, so a finished run may be up to one rollout past its --steps
        chunk = c.n_envs * (c.n_steps if c.generator in ("ppo", "trpo") else 1)
        if done >= c.steps + chunk:
            raise ConfigError(f"steps: the checkpoint {path} is at {done} env steps, past --steps {c.steps}; pass "
                              f"--steps {done} to score it as it is, or more to train on")

    def load_checkpoint(self, path: Path) -> None:
        ck, self._read_checkpoint = self._read_checkpoint, None  # the constructor's read of it, once
        if ck is None or path != self.checkpoint_path:
            ck = load_checkpoint(path, kind=CHECKPOINT_KIND)
        self.check_checkpoint(ck, path)
        set_learner_parameters(self.learner, ck["learner"], path)
        try:
            self.discriminator.load_state_dict(ck["discriminator"])
            self.posterior.load_state_dict(ck["posterior"])
            self.bc.posterior_changed()
        except (RuntimeError, ValueError, KeyError) as exc:
            raise CheckpointError(f"{path}: weights do not fit this configuration: {exc}") from None
        self.disc_opt.load_state_dict(ck["disc_opt"])
        self.post_opt.load_state_dict(ck["post_opt"])
        self.history = TrainingHistory.from_dict(json.loads(ck["history"]))
        self.updates = int(ck["updates"])
        self.wall_time = float(ck["wall_time"])
        rng = ck["rng"]
        self.rng.bit_generator.state = json.loads(rng["gan"])
        labels = None
        if "segment_labels" in ck:
            labels = ck["segment_labels"].numpy()
            if len(labels) != len(self.demos):
                raise CheckpointError(f"{path}: its demo labels cover {len(labels)} pairs, the demos "
                                      f"{len(self.demos)}: resume with the same --demos")
        self.structure.restore(labels, json.loads(ck.get("segment_stats") or "{}"), ck.get("prior"))
        if "prior" in ck:
            self.push_prior()
        # the counters, SAC's replay buffer, the episodes under way replayed (g is in the envs by now); where an
        # env cannot replay its episode, fresh episodes, deterministically seeded from the checkpoint's step
        replayed = restore_learner_state(self.learner, ck, path, venv=self.venv,
                                         seed=self.settings.seed + int(ck["num_timesteps"]), parameters=False)
        self._callback = None
        self._callback_state = ck.get("callback") if replayed else None  # else the episodes restart, and the sums
        if not replayed:  # a replay brought the intention wrappers' streams to their saved states already
            for i, st in enumerate(json.loads(rng["intention_wrappers"])):
                self.venv.env_method("set_rng_state", st, indices=[i])
        set_global_rng_state(rng)  # last: building g above draws its initial weights from torch's
