"""``hirl compose``'s configuration: :class:`ComposeSettings`, the high-level learner's hyper-parameters
(frozen: what a composition trains; a resume refuses any change), and the run options :class:`ComposeConfig`
adds to them (:data:`RUN_OPTIONS`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import tyro

from hirl.config.rules import TaskReward, check_fields, parse_env_kwargs, settings_dict
from hirl.errors import ConfigError


@dataclass(frozen=True)
class ComposeSettings:
    """The high-level learner's hyper-parameters: what a composition trains."""

    option_steps: int = 10
    """Env steps an option runs per high-level decision (fewer when the episode ends first)."""
    reward: TaskReward = "sparse"
    """Task reward: sparse (1 when the task succeeds; the episode then ends) or shaped (the env's dense one)."""
    seed: int = 0
    """Random seed (envs, networks)."""
    n_envs: int = 2
    """Parallel full-task environments (in this process)."""
    learning_rate: float = 3e-4
    """PPO learning rate."""
    n_steps: int = 128
    """PPO rollout length per env (high-level decisions; flat: env steps x --option-steps)."""
    batch_size: int = 64
    """PPO minibatch size."""
    n_epochs: int = 10
    """PPO epochs per rollout."""
    gamma: float = 0.99
    """Discount per decision (flat PPO: per env step, gamma ** (1 / option_steps))."""
    ent_coef: float = 0.01
    """PPO entropy coefficient."""
    policy_hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the high-level (and flat) policy and value networks."""
    prior_init: int = 20
    """Options with a state-dependent prior g(i|s): episodes of the task run by g's own choice (argmax g at each
    decision) whose decision states warm-start the high-level policy (behaviour cloning towards argmax g)
    before PPO, where g's choices solve the task in at least half of them; their env steps count in --steps.
    0 = off (PPO from scratch)."""
    flat_baseline: bool = False
    """Also train flat PPO from scratch on the same task with the same env-step budget (in --out/flat)."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        check_fields(self)

        def need(cond: bool, key: str, msg: str) -> None:
            if not cond:
                raise ConfigError(f"{key}: {msg}")

        need(self.prior_init >= 0, "prior_init", f"must be >= 0, got {self.prior_init}")
        need(self.option_steps >= 1, "option_steps", f"must be >= 1, got {self.option_steps}")
        need(self.reward in ("sparse", "shaped"), "reward", f"sparse or shaped, got {self.reward!r}")
        for key in ("n_envs", "n_steps", "batch_size", "n_epochs"):
            need(getattr(self, key) >= 1, key, f"must be >= 1, got {getattr(self, key)}")
        need(self.learning_rate > 0, "learning_rate", f"must be > 0, got {self.learning_rate}")
        need(0 < self.gamma <= 1, "gamma", f"must be in (0, 1], got {self.gamma}")
        need(self.ent_coef >= 0, "ent_coef", f"must be >= 0, got {self.ent_coef}")

    def to_dict(self) -> dict[str, Any]:
        return settings_dict(self)


SETTINGS = tuple(f.name for f in dataclasses.fields(ComposeSettings))
"""The keys of :class:`ComposeSettings`."""


@dataclass(frozen=True)
class ComposeConfig(ComposeSettings):
    """Learn a PPO high-level policy that picks the frozen options of a library, on the env's full task.

    The learner's settings come first in --help, then the run options (library, --out, --steps, --resume ...)."""

    library: tyro.conf.Positional[Path] = field(default=Path("runs/discover"))
    """Option library directory (made by `hirl discover`; a discover --out directory works too)."""
    out: Path = Path("runs/compose")
    """Output directory: the hierarchical agent, checkpoints, tensorboard logs."""
    env: str | None = None
    """Gymnasium env id of the full task; default: the library's (another env is refused)."""
    env_kwargs: str | None = None
    """JSON env kwargs on top of the library's and the env's full task (FULL_TASK on the env class)."""
    steps: int = 100_000
    """Budget in low-level env steps (each option runs up to --option-steps of them per decision)."""
    eval_episodes: int = 100
    """Full-task evaluation episodes written into the agent (0 = skip); the manual switch is scored beside."""
    checkpoint_every: int = 20_000
    """Low-level env steps between checkpoints (atomic; --resume continues from the last one)."""
    parallel: bool = True
    """With --flat-baseline: train flat PPO in a process of its own beside the hierarchical agent (the same
    agents as one after the other: each training is seeded at its start)."""
    torch_threads: int = 1
    """torch intra-op threads."""
    progress: bool = True
    """Show a progress bar."""
    resume: bool = False
    """Continue from the last checkpoint in --out."""
    force: bool = False
    """Overwrite an existing agent in --out."""


    def validate(self) -> None:
        super().validate()
        if self.steps <= 0:
            raise ConfigError(f"steps: the budget must be > 0, got {self.steps}")
        for key in ("checkpoint_every", "torch_threads"):
            if getattr(self, key) < 1:
                raise ConfigError(f"{key}: must be >= 1, got {getattr(self, key)}")
        if self.eval_episodes < 0:
            raise ConfigError(f"eval_episodes: must be >= 0, got {self.eval_episodes}")
        parse_env_kwargs(self.env_kwargs)

    @cached_property
    def settings(self) -> ComposeSettings:
        """The hyper-parameters alone, without the run options."""
        return ComposeSettings(**{k: getattr(self, k) for k in SETTINGS})


RUN_OPTIONS = tuple(f.name for f in dataclasses.fields(ComposeConfig) if f.name not in SETTINGS)
"""The keys :class:`ComposeConfig` adds to the settings."""
