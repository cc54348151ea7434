"""Typed configurations. One dataclass per command; one docstring line per field (shown by ``--help``).

A config file (TOML or JSON) gives defaults, command-line flags override them; unknown keys and values
out of range are a :class:`~hirl.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import tyro

from hirl.errors import ConfigError


def _fits(value: Any, hint: Any) -> bool:
    """Whether ``value`` is of the (resolved) type ``hint``: int, float (an int too), bool, str, Path,
    Literal, ``X | None``, ``tuple[X, ...]``; other hints are not checked."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, a) for a in args)
    if origin is Literal:
        return value in args
    if origin is tuple:
        return isinstance(value, tuple) and all(_fits(v, args[0]) for v in value)
    if origin is not None and typing.get_origin(hint) is typing.Annotated:
        return _fits(value, args[0])
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint in (str, Path):
        return isinstance(value, hint)
    return True


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls, include_extras=False)


def _type_name(hint: Any) -> str:
    if typing.get_origin(hint) is Literal:
        return " or ".join(repr(a) for a in typing.get_args(hint))
    return getattr(hint, "__name__", None) or str(hint).replace("pathlib.", "").replace("typing.", "")


def check_fields(cfg: Any) -> None:
    """The rules every config obeys, whatever the command: each value of its declared type, every number
    finite, a seed >= 0. Raises a :class:`ConfigError` naming the first key that breaks one."""
    hints = _hints(type(cfg))  # type: ignore[arg-type]
    for f in dataclasses.fields(cfg):
        value, hint = getattr(cfg, f.name), hints[f.name]
        if not _fits(value, hint):
            raise ConfigError(f"{f.name}: must be {_type_name(hint)}, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{f.name}: must be a finite number, got {value}")
        if f.name == "seed" and value < 0:
            raise ConfigError(f"seed: must be >= 0, got {value}")


Generator = Literal["ppo", "trpo", "sac"]
RewardForm = Literal["gail", "logd", "logit"]
TaskReward = Literal["sparse", "shaped"]
VecEnvKind = Literal["dummy", "subproc"]
BCCodes = Literal["posterior", "policy", "segment"]
Segment = Literal["episodes", "switches", "none", "gmm"]
Prior = Literal["state", "uniform"]
OptionNets = Literal["separate", "shared"]


@dataclass
class DiscoverConfig:
    """Discover options from unlabelled demonstrations with the multi-modal imitation GAN."""

    demos: Path = Path("demos.hdf5")
    """Demonstration file (HDF5, made by `hirl demos` or robomimic-style)."""
    out: Path = Path("runs/discover")
    """Output directory: the option library, checkpoints, tensorboard logs."""
    env: str | None = None
    """Gymnasium env id; default: the one recorded in the demo file."""
    env_kwargs: str | None = None
    """JSON object of env keyword arguments; default: the demo file's."""
    intentions: int = 2
    """Number of categorical intentions K (ignored with --continuous)."""
    continuous: bool = False
    """Use one continuous intention, uniform on [-1, 1], instead of K categories."""
    lambda_i: float = 0.2
    """Weight of the latent intention cost log p(i|s,a); 0 is the plain GAIL baseline."""
    steps: int = 300_000
    """Environment steps of generator training."""
    seed: int = 0
    """Random seed (envs, networks, sampling)."""
    generator: Generator = "ppo"
    """RL learner of the policy: ppo, trpo (sb3-contrib, as in the paper) or sac (off-policy, relabelled)."""
    n_envs: int = 2
    """Parallel environments."""
    vec_env: VecEnvKind = "dummy"
    """dummy: all envs in this process (best for fast envs); subproc: one process per env (pays for slow
    simulators such as robosuite: the learner's update and the envs' stepping overlap)."""
    reward_form: RewardForm = "gail"
    """GAIL reward from D: gail = -log(1-D), logd = log D, logit = log D - log(1-D)."""
    policy_hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the policy (and value/critic) networks."""
    disc_hidden: tuple[int, ...] = (128, 128)
    """Hidden layer sizes of the discriminator D(s,a)."""
    posterior_hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the intention posterior p(i|s,a)."""
    disc_lr: float = 3e-4
    """Adam learning rate of the discriminator."""
    posterior_lr: float = 1e-3
    """Adam learning rate of the posterior."""
    disc_batch: int = 256
    """Pairs of each kind (expert, policy) per discriminator/posterior minibatch."""
    disc_updates: int = 8
    """Discriminator minibatch steps per update (per rollout for ppo/trpo, per --disc-every steps for sac)."""
    posterior_updates: int = 8
    """Posterior minibatch steps per update."""
    disc_every: int = 256
    """sac only: env steps between discriminator/posterior updates."""
    noise_start: float = 1.0
    """Instance-noise std (normalised input units) added to D's inputs at the start of training."""
    noise_end: float = 0.0
    """Instance-noise std at the end of the annealing."""
    noise_anneal: float = 0.5
    """Fraction of training over which the noise anneals linearly from start to end."""
    grad_penalty: float = 0.0
    """Gradient-penalty weight on D (0 = off)."""
    learning_rate: float = 3e-4
    """Learning rate of the RL learner."""
    n_steps: int = 1024
    """ppo/trpo: rollout length per env."""
    batch_size: int = 256
    """ppo/sac minibatch size."""
    n_epochs: int = 10
    """ppo: epochs per rollout."""
    gamma: float = 0.9
    """Discount factor (0.9: short-horizon credit, which precise reaching needs; see docs/results.md)."""
    normalize_obs: bool = True
    """Normalise the policy's env observation with fixed statistics of the demonstrations."""
    gae_lambda: float = 0.95
    """ppo/trpo: GAE lambda."""
    ent_coef: float = 0.0
    """ppo: entropy coefficient (the paper's lambda_H)."""
    log_std_init: float = -1.0
    """ppo/trpo: initial log std of the Gaussian policy."""
    buffer_size: int = 300_000
    """sac: replay buffer size."""
    learning_starts: int = 2_000
    """sac: env steps before learning starts."""
    bc_steps: int = 0
    """Unsupervised behaviour-cloning warm start: gradient steps before the GAN (0 = off). With lambda_I > 0
    it fits a mixture over the intentions, with lambda_I = 0 plain BC (see hirl.options.warmstart)."""
    prior: Prior = "state"
    """How the intention is drawn in the policy's rollouts (categorical, lambda_I > 0): state = from a learned
    g(i|s) at each reset and again where the running option ends (g(i|s) < --termination), g fitted to the
    intentions the E-step infers on the demo episodes (hirl.options.prior); uniform = the paper's: uniform,
    once per episode, independent of the state, over shuffled pairs. lambda_I = 0 (GAIL) is always uniform."""
    segment: Segment | None = None
    """Labels of the demo pairs behind the warm start, the posterior's pre-training, g and the BC term (no
    hidden labels read; categorical, lambda_I > 0). episodes = hard EM with one intention per demo episode
    (demos of one skill each); switches = hard EM with Viterbi segments inside each demo (demos that chain
    skills); gmm = a Gaussian mixture over the standardised (s, a) pairs; none = no labels (the warm start
    fits a mixture over the intentions). Default: episodes with --prior state, none with --prior uniform."""
    option_networks: OptionNets | None = None
    """ppo/trpo, categorical: separate = one actor network per intention (each option fitted on its own pairs
    only: what it does outside its region owes nothing to the others' data); shared = SB3's one MLP with the
    code as an input (the paper's). Default: separate with --prior state, shared otherwise."""
    termination: float = 0.1
    """--prior state: an option ends where g(its intention | s) drops below this (0 = never ends)."""
    explore: float = 0.0
    """--prior state: share of training episodes whose intention is drawn uniformly and kept to the end, so
    every option also acts outside the region g gives it; there the discriminator's term is off and only the
    intention cost (a posterior that also learns the demos' labels) rewards it, meant to teach an option not to do
    another option's skill. 0 = off (the default: on the gripper-pusher 0.2 did not keep the push option from
    grasping; see docs/results.md)."""
    switch_cost: float = 20.0
    """--segment switches: nats a switch of intention costs inside one demo in the Viterbi E-step."""
    bc_coef: float = 0.5
    """Weight of a behaviour-cloning term in the generator's actor loss (0 = off: the paper's method). Every
    gradient step adds bc_coef * NLL(a_E | s_E, i*) on an expert minibatch, i* = the posterior's guess
    argmax p(i|s_E,a_E) (no labels); with lambda_I = 0 every intention clones the whole mixture instead.
    ppo and sac only (pass 0 with trpo)."""
    bc_batch: int = 256
    """Expert pairs per BC minibatch (one per generator gradient step)."""
    bc_every: int = 1
    """Add the BC term at every k-th generator gradient step only, with k times the weight (fewer BC calls:
    the term's cost is per call)."""
    bc_codes: BCCodes | None = None
    """Which intention a BC pair trains (lambda_I > 0; default: segment where --segment labels the demos,
    else posterior for categorical intentions and policy for continuous ones): segment = the pair's label
    from --segment; posterior = argmax p(i|s,a) (continuous: the posterior mean); policy = the intention whose
    current policy explains the expert action best, argmax_i pi(a|s,i) (hard EM; continuous: the best of 5
    code values per dimension)."""
    bc_coef_end: float | None = None
    """BC weight at the end of training, reached linearly from bc_coef (default: bc_coef, constant)."""
    checkpoint_every: int = 50_000
    """Env steps between checkpoints (atomic; --resume continues from the last one)."""
    eval_episodes: int = 20
    """Episodes per intention for the evaluation written into the library (0 = skip)."""
    torch_threads: int = 1
    """torch intra-op threads (1 is fastest for these small nets on 2 cores)."""
    progress: bool = True
    """Show a progress bar."""
    progress_position: int = 0
    """Line of the progress bar (for runs side by side)."""
    resume: bool = False
    """Continue from the last checkpoint in --out."""
    force: bool = False
    """Overwrite an existing option library in --out."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        check_fields(self)

        def need(cond: bool, key: str, msg: str) -> None:
            if not cond:
                raise ConfigError(f"{key}: {msg}")

        need(self.intentions >= 1, "intentions", f"K must be >= 1, got {self.intentions}")
        need(self.lambda_i >= 0, "lambda_i", f"must be >= 0 (0 is the GAIL baseline), got {self.lambda_i}")
        need(self.steps > 0, "steps", f"the budget must be > 0, got {self.steps}")
        need(self.n_envs >= 1, "n_envs", f"must be >= 1, got {self.n_envs}")
        need(self.vec_env in ("dummy", "subproc"), "vec_env", f"dummy or subproc, got {self.vec_env!r}")
        need(self.prior in ("state", "uniform"), "prior", f"state or uniform, got {self.prior!r}")
        need(self.segment in (None, "episodes", "switches", "none", "gmm"), "segment",
             f"episodes, switches, none or gmm, got {self.segment!r}")
        need(self.segment in (None, "none") or not self.continuous, "segment",
             f"{self.segment} segments into K categories; use it without --continuous (or --segment none)")
        need(self.bc_codes in (None, "posterior", "policy", "segment"), "bc_codes",
             f"posterior, policy or segment, got {self.bc_codes!r}")
        need(self.bc_codes != "segment" or self.segment_mode not in ("none",), "bc_codes",
             "segment codes need labels of the demos: pass --segment episodes, switches or gmm")
        need(0 <= self.termination < 1, "termination", f"must be in [0, 1), got {self.termination}")
        need(0 <= self.explore < 1, "explore", f"must be in [0, 1), got {self.explore}")
        need(self.option_networks != "separate" or (not self.continuous and self.generator != "sac"),
             "option_networks", "separate networks need categorical intentions and ppo or trpo")
        need(self.switch_cost >= 0, "switch_cost", f"must be >= 0, got {self.switch_cost}")
        need(self.generator in ("ppo", "trpo", "sac"), "generator", f"ppo, trpo or sac, got {self.generator!r}")
        need(self.reward_form in ("gail", "logd", "logit"), "reward_form", f"gail, logd or logit, got "
             f"{self.reward_form!r}")
        for key in ("disc_lr", "posterior_lr", "learning_rate"):
            need(getattr(self, key) > 0, key, f"must be > 0, got {getattr(self, key)}")
        for key in ("disc_batch", "bc_batch", "bc_every", "n_steps", "batch_size", "n_epochs", "checkpoint_every",
                    "buffer_size", "disc_every", "torch_threads"):
            need(getattr(self, key) >= 1, key, f"must be >= 1, got {getattr(self, key)}")
        for key in ("disc_updates", "posterior_updates", "eval_episodes", "learning_starts", "bc_steps"):
            need(getattr(self, key) >= 0, key, f"must be >= 0, got {getattr(self, key)}")
        need(self.noise_start >= 0 and self.noise_end >= 0, "noise_start", "noise stds must be >= 0")
        need(0 < self.noise_anneal <= 1, "noise_anneal", f"must be in (0, 1], got {self.noise_anneal}")
        need(self.bc_coef >= 0, "bc_coef", f"must be >= 0 (0 = off), got {self.bc_coef}")
        need(self.generator != "trpo" or self.bc_coef == (self.bc_coef_end or 0) == 0, "bc_coef",
             "the BC term needs ppo or sac (TRPO's actor moves by line search): pass --bc-coef 0 with trpo")
        need(self.bc_coef_end is None or self.bc_coef_end >= 0, "bc_coef_end",
             f"must be >= 0, got {self.bc_coef_end}")
        need(0 < self.gamma <= 1, "gamma", f"must be in (0, 1], got {self.gamma}")
        if self.env_kwargs is not None:
            parse_env_kwargs(self.env_kwargs)

    def env_kwargs_dict(self) -> dict[str, Any] | None:
        return None if self.env_kwargs is None else parse_env_kwargs(self.env_kwargs)

    @property
    def segment_mode(self) -> str:
        """--segment as it applies: its default resolved, none where the run has no latent structure."""
        if self.continuous or self.lambda_i <= 0:  # no latent structure beyond GAIL
            return "none"
        if self.segment is None:
            return "episodes" if self.prior == "state" else "none"
        return self.segment

    @property
    def separate_networks(self) -> bool:
        """Whether the policy has one actor network per intention (--option-networks, default resolved)."""
        if self.continuous or self.generator == "sac":
            return False
        return (self.option_networks or ("separate" if self.state_prior else "shared")) == "separate"

    @property
    def state_prior(self) -> bool:
        """Whether rollouts draw the intention from a learned g(i|s) (needs demo labels to fit g on)."""
        return self.prior == "state" and self.segment_mode != "none"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, Path):
                d[k] = str(v)
            elif isinstance(v, tuple):
                d[k] = list(v)
        return d


def _need_all(cfg: Any, **least: float) -> None:
    """Each named key at least its given value; the first that is not is a :class:`ConfigError` naming it."""
    for key, low in least.items():
        value = getattr(cfg, key)
        if value < low:
            raise ConfigError(f"{key}: must be >= {low:g}, got {value}")


def parse_env_kwargs(text: str | None) -> dict[str, Any]:
    if text is None or text == "":
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(
            f"env_kwargs: not valid JSON ({exc}); example: --env-kwargs '{{\"num_targets\": 2}}'") from None
    if not isinstance(value, dict):
        raise ConfigError(f"env_kwargs: must be a JSON object, got {type(value).__name__}")
    return value


def read_config_file(path: str | Path) -> dict[str, Any]:
    """Read a TOML (``.toml``) or JSON (``.json``) config file into a dict (keys as in the dataclass, '-' or
    '_'); the suffix says which, any other suffix is refused."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {p}: no such file")
    kind = {".toml": "TOML", ".json": "JSON"}.get(p.suffix.lower())
    if kind is None:
        raise ConfigError(f"config file {p}: the suffix says the format, .toml or .json; rename it")
    try:
        raw = tomllib.loads(p.read_text()) if kind == "TOML" else json.loads(p.read_text())
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {p}: not valid {kind} ({exc})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"config file {p}: the config must be a table/object of keys")
    return {str(k).replace("-", "_"): v for k, v in raw.items()}


def config_from_dict(cls: type, values: dict[str, Any], *, source: str = "config") -> Any:
    """Build ``cls`` from ``values``, refusing unknown keys by name."""
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {unknown}; known keys: {sorted(names)}")
    kwargs = {}
    for k, v in values.items():
        f = names[k]
        if f.type in ("Path", "Path | None") and v is not None:
            v = Path(v)
        elif isinstance(v, list):
            v = tuple(v)
        elif k == "env_kwargs" and isinstance(v, dict):
            v = json.dumps(v)
        kwargs[k] = v
    return cls(**kwargs)


@dataclass
class DemosConfig:
    """Roll out the env's scripted experts, skills in turn, and write a mixed demonstration file."""

    env: str = "hirl/MultiReacher-v0"
    """Gymnasium env id (a hirl multi-skill env)."""
    out: Path = Path("demos.hdf5")
    """Output HDF5 file."""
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


@dataclass
class EvaluateConfig:
    """Score an option library (what each intention does, coverage, per-skill success, NMI) or an agent made
    by `hirl compose` (full-task success)."""

    library: tyro.conf.Positional[Path] = field(default=Path("runs/discover"))
    """Option library directory (made by `hirl discover`) or agent directory (made by `hirl compose`)."""
    episodes: int = 50
    """Evaluation episodes per intention."""
    seed: int = 10_000
    """Seed of the first evaluation episode (the same seeds for every intention)."""
    json: bool = False
    """Print the metrics as one JSON object on stdout."""
    deterministic: bool = True
    """Use the policy's mean action."""
    video: Path | None = None
    """A hierarchical or flat agent (made by `hirl compose`): also write one full-task episode as a GIF here."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.episodes < 1:
            raise ConfigError(f"episodes: must be >= 1, got {self.episodes}")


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
    ship: Path | None = None
    """After training, also write <skill>.pt and <skill>.ckpt without its replay buffer (small enough for
    git) to this directory; a later run continues from it with --init-from."""

    def __post_init__(self) -> None:
        check_fields(self)
        _need_all(self, steps=1, checkpoint_every=1, learning_starts=0, eval_episodes=0)
        if self.eval_only and (self.eval_episodes < 1 or self.init_from is not None or self.ship is not None
                               or self.resume or self.force):
            raise ConfigError("--eval-only measures the experts in --out: it needs --eval-episodes >= 1 and takes "
                              "none of --init-from, --ship, --resume, --force")
        parse_env_kwargs(self.env_kwargs)


@dataclass
class ComposeConfig:
    """Learn a PPO high-level policy that picks the frozen options of a library, on the env's full task."""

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
    eval_episodes: int = 100
    """Full-task evaluation episodes written into the agent (0 = skip); the manual switch is scored beside."""
    checkpoint_every: int = 20_000
    """Low-level env steps between checkpoints (atomic; --resume continues from the last one)."""
    torch_threads: int = 1
    """torch intra-op threads."""
    progress: bool = True
    """Show a progress bar."""
    resume: bool = False
    """Continue from the last checkpoint in --out."""
    force: bool = False
    """Overwrite an existing agent in --out."""

    def __post_init__(self) -> None:
        check_fields(self)

        def need(cond: bool, key: str, msg: str) -> None:
            if not cond:
                raise ConfigError(f"{key}: {msg}")

        need(self.steps > 0, "steps", f"the budget must be > 0, got {self.steps}")
        need(self.prior_init >= 0, "prior_init", f"must be >= 0, got {self.prior_init}")
        need(self.option_steps >= 1, "option_steps", f"must be >= 1, got {self.option_steps}")
        need(self.reward in ("sparse", "shaped"), "reward", f"sparse or shaped, got {self.reward!r}")
        for key in ("n_envs", "n_steps", "batch_size", "n_epochs", "checkpoint_every", "torch_threads"):
            need(getattr(self, key) >= 1, key, f"must be >= 1, got {getattr(self, key)}")
        need(self.learning_rate > 0, "learning_rate", f"must be > 0, got {self.learning_rate}")
        need(0 < self.gamma <= 1, "gamma", f"must be in (0, 1], got {self.gamma}")
        need(self.ent_coef >= 0, "ent_coef", f"must be >= 0, got {self.ent_coef}")
        need(self.eval_episodes >= 0, "eval_episodes", f"must be >= 0, got {self.eval_episodes}")
        parse_env_kwargs(self.env_kwargs)

    def to_dict(self) -> dict[str, Any]:
        return DiscoverConfig.to_dict(self)  # type: ignore[arg-type]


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
over the table, where a grasp leaves the block (with the env's default 5-11 cm the learnt push fails after
some grasps; docs/results.md)."""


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
    steps: int = 150_000
    """Env steps per discover run."""
    bc_steps: int = 3_000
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
    eval_episodes: int = 100
    """Evaluation episodes per intention (and of the composed agent)."""
    compose: bool = True
    """Compose the main run's options on the env's full task (envs with a FULL_TASK, e.g. the gripper-pusher)."""
    compose_steps: int = 60_000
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
