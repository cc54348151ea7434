"""A discover run's checkpoint: everything a resume needs to go on as if never stopped (the learner, D, the
posterior, their optimizers, the history, every RNG, the E-step's labels and g, SAC's replay buffer), as a
function of the run's state (:class:`RunState`, which the trainer hands over), written atomically; a resume that
would change the run is refused (:func:`check_checkpoint`) before the state is restored in place
(:func:`restore_checkpoint`)."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from hirl.checkpoint import global_rng_state, save_checkpoint, set_global_rng_state, set_learner_parameters
from hirl.config import DiscoverConfig
from hirl.demos import DemoSet
from hirl.errors import CheckpointError, ConfigError
from hirl.learner_state import learner_state, restore_learner_state
from hirl.options.adversary import Adversary
from hirl.options.learners import TrainingHistory
from hirl.options.resume import check_resume_config
from hirl.options.structure import DemoStructure

CHECKPOINT_KIND = "hirl-discover-checkpoint"


@dataclasses.dataclass(frozen=True)
class RunState:
    """What a discover run's checkpoint holds, as the run hands it over
    (:meth:`~hirl.options.trainer.IntentionGAN.run_state`): its parts, which a resume restores in place, and
    its counters, which :func:`restore_checkpoint` returns."""

    config: DiscoverConfig
    demos: DemoSet
    env_id: str
    env_kwargs: dict[str, Any]
    learner: BaseAlgorithm
    venv: VecEnv
    adversary: Adversary
    structure: DemoStructure
    rng: np.random.Generator
    """The run's own stream (D's, the posterior's and the BC term's batches)."""
    history: TrainingHistory
    updates: int
    wall_time: float
    """Training time so far, the learn() call under way included."""
    callback: dict[str, int] | None = None
    """The callback's counters (when D last trained, off-policy), where one was made."""


@dataclasses.dataclass(frozen=True)
class Restored:
    """The counters a checkpoint gives back (its parts are restored in place)."""

    history: TrainingHistory
    updates: int
    wall_time: float
    callback: dict[str, int] | None
    """For the next callback made; None where the episodes under way could not be replayed (they restart)."""


def write_checkpoint(path: Path, state: RunState) -> Path:
    adv, st = state.adversary, state.structure
    payload: dict[str, Any] = {
        "config": json.dumps(state.config.to_dict()),
        "demos_sha256": state.demos.sha256(),
        "env_id": state.env_id,
        "env_kwargs": json.dumps(state.env_kwargs),
        **learner_state(state.learner),
        "discriminator": adv.discriminator.state_dict(),
        "posterior": adv.posterior.state_dict(),
        "disc_opt": adv.disc_opt.state_dict(),
        "post_opt": adv.post_opt.state_dict(),
        "history": json.dumps(state.history.to_dict()),
        "updates": state.updates,
        "wall_time": state.wall_time,
        "rng": {
            **global_rng_state(),
            "gan": json.dumps(state.rng.bit_generator.state),
            "intention_wrappers": json.dumps(state.venv.env_method("get_rng_state")),
        },
    }
    if state.callback is not None:
        payload["callback"] = state.callback
    if st.labels is not None:
        payload["segment_labels"] = torch.as_tensor(st.labels)
        payload["segment_stats"] = json.dumps(st.stats)
        if st.doubtful:
            payload["segment_doubtful"] = json.dumps(st.doubtful)
    if st.prior is not None:
        payload["prior"] = st.prior.state_dict()
    save_checkpoint(path, payload, kind=CHECKPOINT_KIND)
    return path


def check_checkpoint(ck: dict[str, Any], path: Path, config: DiscoverConfig, demos: DemoSet, env_id: str,
                     env_kwargs: dict[str, Any]) -> None:
    """Refuse to resume the checkpoint ``ck`` (read from ``path``) where the run ``config`` makes is not its
    continuation: another env, other settings, other demos, or a budget it is already past."""
    if ck["env_id"] != env_id or json.loads(ck["env_kwargs"]) != env_kwargs:
        raise CheckpointError(
            f"{path}: made for env {ck['env_id']} {ck['env_kwargs']}, not {env_id} "
            f"{json.dumps(env_kwargs)}; use a fresh --out or the same --env/--env-kwargs")
    check_resume_config(config, json.loads(ck["config"]), path, env_id=env_id)
    if "demos_sha256" in ck and ck["demos_sha256"] != demos.sha256():
        raise CheckpointError(f"{path}: was trained on other demonstrations than {demos.path} (their "
                              "pairs differ); resume with the demos it was trained on, or use a fresh --out")
    c = config
    done = int(ck["num_timesteps"])
    # the learner trains in whole rollouts, so a finished run may be up to one rollout past its --steps
    chunk = c.n_envs * (c.n_steps if c.generator in ("ppo", "trpo") else 1)
    if done >= c.steps + chunk:
        raise ConfigError(f"steps: the checkpoint {path} is at {done} env steps, past --steps {c.steps}; pass "
                          f"--steps {done} to score it as it is, or more to train on")


def restore_checkpoint(ck: dict[str, Any], path: Path, state: RunState, *, push_prior: Callable[[], None]) -> Restored:
    """Load the checked checkpoint ``ck`` into the run's parts (``state``); ``push_prior`` is called once g is in
    (to hand it to the rollout envs)."""
    adv = state.adversary
    set_learner_parameters(state.learner, ck["learner"], path)
    try:
        adv.discriminator.load_state_dict(ck["discriminator"])
        adv.posterior.load_state_dict(ck["posterior"])
    except (RuntimeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{path}: weights do not fit this configuration: {exc}") from None
    adv.disc_opt.load_state_dict(ck["disc_opt"])
    adv.post_opt.load_state_dict(ck["post_opt"])
    rng = ck["rng"]
    state.rng.bit_generator.state = json.loads(rng["gan"])
    labels = None
    if "segment_labels" in ck:
        labels = ck["segment_labels"].numpy()
        if len(labels) != len(state.demos):
            raise CheckpointError(f"{path}: its demo labels cover {len(labels)} pairs, the demos "
                                  f"{len(state.demos)}: resume with the same --demos")
    state.structure.restore(labels, json.loads(ck.get("segment_stats") or "{}"), ck.get("prior"))
    if "prior" in ck:
        push_prior()
    # the counters, SAC's replay buffer, the episodes under way replayed (g is in the envs by now); where an
    # env cannot replay its episode, fresh episodes, deterministically seeded from the checkpoint's step
    replayed = restore_learner_state(state.learner, ck, path, venv=state.venv,
                                     seed=state.config.seed + int(ck["num_timesteps"]), parameters=False)
    if not replayed:  # a replay brought the intention wrappers' streams to their saved states already
        for i, st in enumerate(json.loads(rng["intention_wrappers"])):
            state.venv.env_method("set_rng_state", st, indices=[i])
    set_global_rng_state(rng)  # last: building g above draws its initial weights from torch's
    return Restored(history=TrainingHistory.from_dict(json.loads(ck["history"])), updates=int(ck["updates"]),
                    wall_time=float(ck["wall_time"]), callback=ck.get("callback") if replayed else None)
