"""The other commands' configurations (demos, evaluate, experts, report, sweep, and the main job)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import tyro

from hirl.config.discover import DiscoverSettings
from hirl.config.rules import HELD_OUT_SEED, Generator, Prior, _need_all, check_fields, parse_env_kwargs
from hirl.errors import ConfigError


@dataclass
class DemosConfig:
    """Roll out the env's scripted experts, skills in turn, and write a mixed demonstration file."""

    env: str = "hirl/MultiReacher-v0"
    """Gymnasium env id (a hirl multi-skill env)."""
    out: Path = Path("demos.hdf5")
    """Output: an HDF5 file, or with --format minari a Minari dataset's directory named NAME-vN."""
    format: Literal["hdf5", "minari"] = "hdf5"
    """hdf5: hirl's robomimic-style file; minari: a local Minari dataset (the env spec recorded, each step's
    hidden skill in the episodes' infos). `hirl discover --demos` reads both."""
    episodes: int = 200
    """Number of demonstrations (split evenly over the skills)."""
    env_kwargs: str | None = None
    """JSON object of env keyword arguments, e.g. '{"num_targets": 2}'."""
    seed: int = 0
    """Random seed (reset seeds and expert noise)."""
    skills: tuple[int, ...] = ()
    """Skills to include (default: all)."""
    end_on_success: tuple[int, ...] = ()
    """Skills whose demos stop once their success test holds (e.g. the gripper-pusher's grasp: 0)."""
    after_success: int = 0
    """--end-on-success skills: steps their demos go on after the test first holds (0: stop there)."""
    chain: bool = False
    """Full-task demos: every demo chains the skills' experts on the env's full task (each until its success
    test holds; the gripper-pusher's grasp then push from the table). Where it switched is recorded only in
    hidden per-step labels, for scoring. Discover them with --segment switches."""
    keep_failed: bool = False
    """Keep expert episodes that fail their skill's test (each demo records its success); by default they
    are replaced by new episodes. For experts still in training, e.g. the humanoid's."""
    rough: bool = False
    """Rough demos, as a person teleoperating gives: action noise 0.06, pauses of 3-9 steps (0.6 % of the
    steps start one), 1 % random actions, detours of 5-10 steps (0.4 %); a demonstrator that passes most of its
    episodes (hirl.rough.ROUGH; hirl.rough.STRESS is five times rougher). Recorded in the file."""
    roughness: str | None = None
    """JSON object of roughness settings over --rough's (or over none): noise, pause, pause_steps, epsilon,
    detour, detour_steps, e.g. '{"noise": 0.5, "pause": 0.1}'."""
    force: bool = False
    """Overwrite an existing file."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.episodes < 1:
            raise ConfigError(f"episodes: must be >= 1, got {self.episodes}")
        if self.after_success < 0:
            raise ConfigError(f"after_success: must be >= 0, got {self.after_success}")
        parse_env_kwargs(self.env_kwargs)
        self.roughness_settings()

    def roughness_settings(self) -> Any:
        """The :class:`~hirl.rough.Roughness` of --rough and --roughness (None: the experts as they are)."""
        from hirl.rough import ROUGH, Roughness

        base = ROUGH.to_dict() if self.rough else {}
        if self.roughness is not None:
            try:
                extra = json.loads(self.roughness)
            except ValueError as exc:
                raise ConfigError(f"roughness: not valid JSON ({exc}); e.g. '{{\"noise\": 0.5}}'") from None
            if not isinstance(extra, dict):
                raise ConfigError("roughness: must be a JSON object, e.g. '{\"noise\": 0.5}'")
            base.update(extra)
        return Roughness.from_dict(base) if base else None


@dataclass
class EvaluateConfig:
    """Score an option library (what each intention does, coverage, per-skill success, NMI) or an agent made
    by `hirl compose` (full-task success)."""

    library: tyro.conf.Positional[Path] = field(default=Path("runs/discover"))
    """Option library directory (made by `hirl discover`) or agent directory (made by `hirl compose`)."""
    episodes: int = 50
    """Evaluation episodes per intention."""
    seed: int = HELD_OUT_SEED
    """Seed of the first evaluation episode (the same seeds for every intention)."""
    json: bool = False
    """Print the metrics as one JSON object on stdout."""
    deterministic: bool = True
    """Use the policy's mean action."""
    codes: int = 11
    """A continuous intention: the codes scored per dimension, evenly over [-1, 1] (11: 0.2 apart; 21: 0.1 apart,
    which holds the BC term's codes -0.5 and 0.5). Categorical intentions score every category."""
    video: Path | None = None
    """A hierarchical or flat agent (made by `hirl compose`): also write one full-task episode as a GIF here."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.episodes < 1:
            raise ConfigError(f"episodes: must be >= 1, got {self.episodes}")
        if self.codes < 2:
            raise ConfigError(f"codes: must be >= 2 (the grid holds -1 and 1), got {self.codes}")


@dataclass
class ExpertsConfig:
    """Train one expert per behaviour with SB3 SAC on the labelled task (envs without scripted experts)."""

    env: str = "hirl/MultiWalker-v0"
    """Gymnasium env id (hirl/MultiWalker-v0, hirl/MultiHumanoid-v0)."""
    env_kwargs: str | None = None
    """JSON env kwargs."""
    out: Path = Path("experts/walker")
    """Directory of the experts (<skill>.pt) and their checkpoints (<skill>.ckpt); pass it to the env as
    --env-kwargs '{"experts": "DIR"}'."""
    skills: tuple[int, ...] = ()
    """Skills to train (default: all, one after the other; run several processes for several cores)."""
    steps: int = 300_000
    """Env steps of SAC per skill."""
    seed: int = 0
    """Random seed."""
    learning_starts: int = 10_000
    """SAC: env steps of random actions before learning."""
    checkpoint_every: int = 20_000
    """Env steps between checkpoints (atomic; --resume continues)."""
    eval_episodes: int = 10
    """Episodes to measure each expert after training (0 = skip): return, success, length, falls (the
    expert as demos use it: its mean action plus noise 0.05; seeds 50000, ...)."""
    eval_only: bool = False
    """Train nothing: only measure the experts already in --out (those of --skills, default all present)."""
    progress: bool = True
    """Show a progress bar."""
    resume: bool = False
    """Continue from the checkpoints in --out."""
    force: bool = False
    """Overwrite existing experts."""
    init_from: Path | None = None
    """Start a new run from the networks of another run's checkpoint (<skill>.ckpt) of the same env and
    skill, e.g. after changing the skill's reward or from a --ship copy (fresh replay buffer and step count;
    the source's steps and wall time are carried into the expert's totals; one skill only)."""
    refill: int = 0
    """With --init-from: env steps of the warm-started policy (its own stochastic actions, no gradient steps)
    put in the fresh replay buffer before training, so that SAC's first updates see the data of the policy it
    continues; pair it with --learning-starts 0 (SAC's own warm-up takes random actions). 0 = off."""
    ship: Path | None = None
    """After training, also write <skill>.pt and <skill>.ckpt without its replay buffer (small enough for
    git) to this directory; a later run continues from it with --init-from."""

    def __post_init__(self) -> None:
        check_fields(self)
        _need_all(self, steps=1, checkpoint_every=1, learning_starts=0, eval_episodes=0, refill=0)
        if self.refill and self.init_from is None:
            raise ConfigError(f"--refill {self.refill}: it refills the replay buffer of a run started with "
                              "--init-from; pass --init-from CHECKPOINT, or leave --refill out")
        if self.eval_only and (self.eval_episodes < 1 or self.init_from is not None or self.ship is not None
                               or self.resume or self.force):
            raise ConfigError("--eval-only measures the experts in --out: it needs --eval-episodes >= 1 and takes "
                              "none of --init-from, --ship, --resume, --force")
        parse_env_kwargs(self.env_kwargs)


@dataclass
class ReportConfig:
    """Figures that mirror the paper's from one or more option libraries (e.g. with and without λ_I)."""

    libraries: tyro.conf.Positional[tuple[Path, ...]] = ()
    """Option library directories; the first is the main one, the others are compared beside it."""
    out: Path = Path("runs/report")
    """Directory for the figures and report.md."""
    episodes: int = 10
    """Episodes per intention for the rollout figures."""
    switch_episodes: int = 100
    """Episodes of the manual switch (chained tasks such as the gripper-pusher)."""
    compose: Path | None = None
    """A `hirl compose` output directory to report beside (its summary and a video of its agent)."""
    seed: int = 20_000
    """Seed of the first rollout episode."""

    def __post_init__(self) -> None:
        check_fields(self)
        _need_all(self, episodes=1, switch_episodes=1)


MAIN_JOB_KWARGS: dict[str, dict[str, Any]] = {
    "hirl/GripperPusher-v0": {"carry_height": [0.01, 0.11], "carry_steps": 30},
}
"""The main job's env kwargs when none are given: the gripper-pusher's push demos then start as low as 1 cm
over the table, where a grasp leaves the block (from the env's default 5-11 cm only, the learnt push does
not take over from every grasp)."""


@dataclass
class RunConfig:
    """The main job: demos -> discover (options with state-dependent intentions, beside the paper's
    configuration) -> compose -> report."""

    env: str = "hirl/GripperPusher-v0"
    """Gymnasium env id (the Reacher job: --env hirl/MultiReacher-v0 --env-kwargs '{"num_targets": 2}')."""
    env_kwargs: str | None = None
    """JSON env kwargs (default for the gripper-pusher: in-hand starts 1-11 cm over the table, see MAIN_JOB_KWARGS;
    other envs: none)."""
    out: Path = Path("runs/main")
    """Output directory (demos, libraries, agents, report)."""
    episodes: int = 200
    """Expert demonstrations."""
    intentions: int = 2
    """Categorical intentions K."""
    lambda_i: float = 0.5
    """Intention-cost weight of the main run and of the paper-configuration baseline (GAIL uses 0)."""
    prior: Prior = "state"
    """How the main run draws its intentions (see `hirl discover --help`): state (g(i|s) fitted to the E-step's
    labels of the demo episodes) or uniform (the paper's)."""
    steps: int = 100_000
    """Env steps per discover run."""
    bc_steps: int = DiscoverSettings.bc_steps
    """Unsupervised BC warm-start steps of each discover run (0 = off)."""
    end_on_success: tuple[int, ...] = (0,)
    """Skills whose demos stop once done (default: the first skill of a chained task, the gripper-pusher's grasp;
    ignored for envs without a FULL_TASK)."""
    after_success: int = 10
    """Steps those demos go on after their test first holds (the grasp expert keeps the block lifted, so the
    grasp option sees the hold that its own success test asks for at the episode's end)."""
    generator: Generator = "ppo"
    """RL learner of the policy."""
    seed: int = 0
    """Random seed."""
    baseline: Literal["paper", "gail", "none"] = "paper"
    """The discover run beside the main one, same demos, seed and budget: paper = the paper's configuration
    (intention uniform once per episode over shuffled pairs, same λ_I); gail = λ_I 0; none."""
    parallel: bool = True
    """Run the two discover runs side by side in two processes (one core each)."""
    eval_episodes: int = 50
    """Evaluation episodes per intention and start (and of the composed agent, its baselines and switches)."""
    compose: bool = True
    """Compose the main run's options on the env's full task (envs with a FULL_TASK, e.g. the gripper-pusher)."""
    compose_steps: int = 40_000
    """Env steps of the high-level PPO (and of the flat PPO baseline)."""
    option_steps: int = 10
    """Env steps per high-level decision."""
    flat_baseline: bool = True
    """Also train flat PPO on the full task with the same env steps."""
    config: Path | None = None
    """Optional discover config file (TOML/JSON) for the other settings."""
    resume: bool = False
    """Resume interrupted runs."""
    force: bool = False
    """Overwrite existing outputs."""

    def __post_init__(self) -> None:
        check_fields(self)
        _need_all(self, steps=1, episodes=1, intentions=1, lambda_i=0, compose_steps=1, option_steps=1, bc_steps=0,
                  eval_episodes=0, after_success=0)
        parse_env_kwargs(self.env_kwargs)


@dataclass
class SweepConfig:
    """Run a grid (or a list) of discover and/or compose trials on Ray Tune; write one results table and
    figure."""

    sweep: tyro.conf.Positional[Path] = field(default=Path("sweep.toml"))
    """Sweep file (TOML or JSON): [discover] and/or [compose] keys as in those commands, and [grid] (every
    combination) or [[trials]] (a list). See docs/sweeps.md."""
    out: Path = Path("runs/sweep")
    """Output directory: trials/NAME/{discover,compose} (normal output directories), results.csv/.md,
    summary.csv, sweep.png, and Tune's experiment state in tune/."""
    address: str | None = None
    """An existing Ray cluster to run on (e.g. ray://HEAD:10001 or HEAD:6379); default: a local Ray that hirl
    starts, one trial per core."""
    connect_timeout: float = 30.0
    """Seconds to wait for the Ray cluster at --address to answer before giving up with one line."""
    concurrent: int = 0
    """Trials at once (0: one per core here, or as many as the cluster's CPUs allow)."""
    trial_timeout: float = 0.0
    """Seconds a trial may run (0: no bound). One that runs longer (a hung env, say) is stopped and reported
    as timed out while the others finish; --resume runs it again from its own checkpoint."""
    resume: bool = False
    """Continue an interrupted sweep in --out (the same sweep file): finished trials are kept, the others go on
    from their own checkpoints."""
    force: bool = False
    """Start over in an --out that holds a sweep."""
    progress: bool = True
    """Show a progress bar over the trials."""
    table: bool = False
    """Only write the tables and the figure of the trials done so far (no Ray; for a sweep still running)."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.concurrent < 0:
            raise ConfigError(f"concurrent: must be >= 0, got {self.concurrent}")
        if not self.trial_timeout >= 0:
            raise ConfigError(f"trial_timeout: must be >= 0 seconds (0: no bound), got {self.trial_timeout}")
        if not self.connect_timeout > 0:
            raise ConfigError(f"connect_timeout: must be > 0 seconds, got {self.connect_timeout}")
        if self.resume and self.force:
            raise ConfigError("resume and force: choose one (--resume continues the sweep, --force starts over)")
