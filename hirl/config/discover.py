"""``hirl discover``'s configuration, each field with one docstring line (``--help``).

Two parts: :class:`DiscoverSettings`, the method's hyper-parameters (frozen: what a run trains, recorded in its
checkpoint and library; a resume refuses any change), and the run options :class:`DiscoverConfig` adds to them
(:data:`RUN_OPTIONS`: where the demos are and the outputs go, the budget, checkpoints, progress, resume). The
command line and config files see one flat set of keys."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

from hirl.config.rules import (
    BCCodes,
    Doubtful,
    Generator,
    OptionNets,
    Prior,
    RewardForm,
    Segment,
    VecEnvKind,
    check_fields,
    parse_env_kwargs,
    settings_dict,
)
from hirl.errors import ConfigError


@dataclass(frozen=True)
class DiscoverSettings:
    """The method's hyper-parameters: what a discover run trains."""

    intentions: int = 2
    """Number of categorical intentions K. With --segment episodes (the default with --prior state) the skills
    expected: the policy gets one intention per behaviour the E-step finds (see --estep-clusters), which may be
    more or fewer. With --continuous it only sets the E-step's start under --segment episodes."""
    continuous: bool = False
    """Use one continuous intention, uniform on [-1, 1], instead of K categories (the paper's: no labels of the
    demos; with --segment episodes the BC term anchors each group the E-step finds on a code of its own, the
    middles of equal parts of [-1, 1])."""
    lambda_i: float = 0.2
    """Weight of the latent intention cost log p(i|s,a); 0 is the plain GAIL baseline."""
    seed: int = 0
    """Random seed (envs, networks, sampling)."""
    generator: Generator = "ppo"
    """RL learner of the policy: ppo, trpo (sb3-contrib, as in the paper) or sac (off-policy, relabelled)."""
    n_envs: int = 2
    """Parallel environments."""
    start_cache: int = 256
    """Settled starts per start mode that the training envs reset from, for envs whose reset spends control
    steps on its set-up (the gripper-pusher's in-hand start carries the block ~30 steps): each slot is set up
    once, from its own seed, then restored; the goal stays a fresh draw (hirl.envs.start_cache). 0 = every
    training reset runs its own set-up. Demos, scoring and figures always do."""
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
    """Discount factor (0.9: short-horizon credit, which precise reaching needs)."""
    normalize_obs: bool = True
    """Normalise the policy's env observation with fixed statistics of the demonstrations."""
    obs_std_floor: float = 0.0
    """Floor each state dimension's std, wherever the demo states are standardised (the E-step's BC policies and
    k-means summaries; with normalize_obs, the policy's normaliser), at this multiple of the median std of the
    dimensions the demos vary (0 = off: only a tiny floor). Standardised to unit variance, a dimension that
    varies little from episode to episode (a target's position) is as large an input as any: k-means then
    groups the episodes by it and a cloned policy tells the demo episodes apart by it; floored, it keeps its
    size relative to the rest."""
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
    bc_steps: int = 3_000
    """Unsupervised behaviour-cloning warm start: gradient steps before the GAN (0 = off, the paper's). Each
    pair is cloned into its E-step label's intention (--segment), with no labels a mixture over the
    intentions, with lambda_I = 0 plain BC (see hirl.options.warmstart; docs/results.md, "Time to a result",
    measures it)."""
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
    fits a mixture over the intentions). Default: episodes with --prior state, none with --prior uniform.
    --continuous: none by default; episodes anchors the BC codes on the E-step's groups (no g: the intention
    stays uniform)."""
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
    another option's skill. 0 = off, the default."""
    switch_cost: float = 20.0
    """--segment switches: nats a switch of intention costs inside one demo in the Viterbi E-step."""
    merge_threshold: float = 1.0
    """--segment episodes: after the E-step, merge intentions whose policies are interchangeable on each
    other's held-out demo episodes (the log-likelihood lost, in nats per pair and action dimension). Down to
    --intentions groups, two join where their cost is under half of this or at most 0.7 of the cheapest cost
    between either and any other group; below --intentions, only where both hold (with more intentions than
    skills the demos then use the effective number; the last two groups never join); 0: no merging."""
    doubtful: Doubtful = "keep"
    """--segment episodes: what becomes of the demo episodes whose E-step label is in doubt, those whose actions
    another group's policy, fitted on half of that group's episodes, explains better than their own group's policy
    fitted on the other half (at most half of a group's episodes): keep their labels; skip them in the BC warm
    start, the BC term and the posterior's training on the demos' labels (g(i|s) and D still see them); or
    relabel each with the group that explains it best."""
    estep_clusters: int | None = None
    """--segment episodes: the intentions the E-step starts from (default: 2 K). Those interchangeable on each
    other's demos are merged (--merge-threshold), and the policy gets one intention per group left: as many as
    the demos hold distinct behaviours, e.g. 4 for 3 targets where one is reached in two styles. Pass K for an
    E-step at K (the policy then has K intentions unless some merge)."""
    bc_coef: float = 0.5
    """Weight of a behaviour-cloning term in the generator's actor loss (0 = off: the paper's method). Every
    gradient step adds bc_coef * NLL(a_E | s_E, i*) on an expert minibatch, i* = the posterior's guess
    argmax p(i|s_E,a_E) (no labels); with lambda_I = 0 every intention clones the whole mixture instead.
    ppo and sac only (pass 0 with trpo)."""
    bc_batch: int = 256
    """Expert pairs per BC minibatch (one per generator gradient step)."""
    bc_obs_noise: float = 0.0
    """Gaussian noise on the states of the expert pairs the BC warm start and the BC term clone, in units of each
    state dimension's standard deviation over the demos (0 = off): a policy that normalises its inputs by the
    demos' statistics can tell demo episodes apart by a dimension that varies little (a target's position), and
    clone each episode's own detours; the noise blurs them, but on Reacher it also costs the options their
    precision (worse at 0.3 and 0.1: docs/results.md, "What the normalisation does to a cloned policy")."""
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

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        check_fields(self)

        def need(cond: bool, key: str, msg: str) -> None:
            if not cond:
                raise ConfigError(f"{key}: {msg}")

        need(self.intentions >= 1, "intentions", f"K must be >= 1, got {self.intentions}")
        need(self.lambda_i >= 0, "lambda_i", f"must be >= 0 (0 is the GAIL baseline), got {self.lambda_i}")
        need(self.n_envs >= 1, "n_envs", f"must be >= 1, got {self.n_envs}")
        need(self.start_cache >= 0, "start_cache", f"must be >= 0 (0 = off), got {self.start_cache}")
        need(self.prior in ("state", "uniform"), "prior", f"state or uniform, got {self.prior!r}")
        need(self.segment in (None, "episodes", "switches", "none", "gmm"), "segment",
             f"episodes, switches, none or gmm, got {self.segment!r}")
        need(self.segment in (None, "none", "episodes") or not self.continuous, "segment",
             f"{self.segment} segments into K categories; with --continuous use --segment episodes (each group "
             "anchored on a code of its own) or none")
        need(self.bc_codes in (None, "posterior", "policy", "segment"), "bc_codes",
             f"posterior, policy or segment, got {self.bc_codes!r}")
        need(self.bc_codes != "segment" or self.segment_mode not in ("none",), "bc_codes",
             "segment codes need labels of the demos: pass --segment episodes, switches or gmm")
        need(0 <= self.termination < 1, "termination", f"must be in [0, 1), got {self.termination}")
        need(0 <= self.explore < 1, "explore", f"must be in [0, 1), got {self.explore}")
        need(self.option_networks != "separate" or (not self.continuous and self.generator != "sac"),
             "option_networks", "separate networks need categorical intentions and ppo or trpo")
        need(self.doubtful in ("keep", "skip", "relabel"), "doubtful", f"keep, skip or relabel, got {self.doubtful!r}")
        need(self.doubtful == "keep" or self.segment_mode == "episodes", "doubtful",
             f"{self.doubtful} checks the E-step's labels of the demo episodes: it needs --segment episodes (the "
             "default with --prior state)")
        need(self.switch_cost >= 0, "switch_cost", f"must be >= 0, got {self.switch_cost}")
        need(self.merge_threshold >= 0, "merge_threshold", f"must be >= 0, got {self.merge_threshold}")
        need(self.estep_clusters is None or self.estep_clusters >= 1, "estep_clusters",
             f"must be >= 1, got {self.estep_clusters}")
        need(self.generator in ("ppo", "trpo", "sac"), "generator", f"ppo, trpo or sac, got {self.generator!r}")
        need(self.reward_form in ("gail", "logd", "logit"), "reward_form", f"gail, logd or logit, got "
             f"{self.reward_form!r}")
        for key in ("disc_lr", "posterior_lr", "learning_rate"):
            need(getattr(self, key) > 0, key, f"must be > 0, got {getattr(self, key)}")
        for key in ("disc_batch", "bc_batch", "bc_every", "n_steps", "batch_size", "n_epochs", "buffer_size",
                    "disc_every"):
            need(getattr(self, key) >= 1, key, f"must be >= 1, got {getattr(self, key)}")
        for key in ("disc_updates", "posterior_updates", "learning_starts", "bc_steps"):
            need(getattr(self, key) >= 0, key, f"must be >= 0, got {getattr(self, key)}")
        need(self.noise_start >= 0 and self.noise_end >= 0, "noise_start", "noise stds must be >= 0")
        need(0 < self.noise_anneal <= 1, "noise_anneal", f"must be in (0, 1], got {self.noise_anneal}")
        need(self.bc_coef >= 0, "bc_coef", f"must be >= 0 (0 = off), got {self.bc_coef}")
        need(self.obs_std_floor >= 0, "obs_std_floor", f"must be >= 0 (0 = off), got {self.obs_std_floor}")
        need(self.bc_obs_noise >= 0, "bc_obs_noise", f"must be >= 0 (0 = off), got {self.bc_obs_noise}")
        need(self.generator != "trpo" or self.bc_coef == (self.bc_coef_end or 0) == 0, "bc_coef",
             "the BC term needs ppo or sac (TRPO's actor moves by line search): pass --bc-coef 0 with trpo")
        need(self.bc_coef_end is None or self.bc_coef_end >= 0, "bc_coef_end",
             f"must be >= 0, got {self.bc_coef_end}")
        need(0 < self.gamma <= 1, "gamma", f"must be in (0, 1], got {self.gamma}")

    @property
    def segment_mode(self) -> str:
        """--segment as it applies: its default resolved, none where the run has no latent structure."""
        if self.lambda_i <= 0:  # no latent structure beyond GAIL
            return "none"
        if self.continuous:  # the paper's by default; episodes anchors the BC codes on the E-step's groups
            return "episodes" if self.segment == "episodes" else "none"
        if self.segment is None:
            return "episodes" if self.prior == "state" else "none"
        return self.segment

    @property
    def estep_k(self) -> int:
        """The E-step's number of intentions: --estep-clusters, default resolved (--segment episodes), else K."""
        if self.segment_mode == "episodes":
            return self.estep_clusters or 2 * self.intentions
        return self.intentions

    @property
    def separate_networks(self) -> bool:
        """Whether the policy has one actor network per intention (--option-networks, default resolved)."""
        if self.continuous or self.generator == "sac":
            return False
        return (self.option_networks or ("separate" if self.state_prior else "shared")) == "separate"

    @property
    def state_prior(self) -> bool:
        """Whether rollouts draw the intention from a learned g(i|s) (needs demo labels to fit g on)."""
        return self.prior == "state" and self.segment_mode != "none" and not self.continuous

    def to_dict(self) -> dict[str, Any]:
        return settings_dict(self)


SETTINGS = tuple(f.name for f in dataclasses.fields(DiscoverSettings))
"""The keys of :class:`DiscoverSettings`."""


@dataclass(frozen=True)
class DiscoverConfig(DiscoverSettings):
    """Discover options from unlabelled demonstrations with the multi-modal imitation GAN.

    The method's settings come first in --help, then the run options (--demos, --out, --steps, --resume ...)."""

    demos: Path = Path("demos.hdf5")
    """Demonstration file (HDF5, made by `hirl demos` or robomimic-style)."""
    out: Path = Path("runs/discover")
    """Output directory: the option library, checkpoints, tensorboard logs."""
    env: str | None = None
    """Gymnasium env id; default: the one recorded in the demo file."""
    env_kwargs: str | None = None
    """JSON object of env keyword arguments; default: the demo file's."""
    steps: int = 300_000
    """Environment steps of generator training."""
    vec_env: VecEnvKind = "dummy"
    """dummy: all envs in this process (best for fast envs); subproc: one process per env (pays for slow
    simulators such as robosuite: the learner's update and the envs' stepping overlap)."""
    checkpoint_every: int = 50_000
    """Env steps between checkpoints (atomic; --resume continues from the last one)."""
    eval_episodes: int = 20
    """Episodes per intention for the evaluation written into the library (0 = skip)."""
    reference_returns: Path | None = None
    """JSON of the experts' and random actions' mean returns on the evaluation's seeds (`hirl run` writes one for
    its runs); read instead of measured where it was measured on this env, kwargs, episodes and seed."""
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


    def validate(self) -> None:
        super().validate()
        for key, low in (("steps", 1), ("checkpoint_every", 1), ("torch_threads", 1), ("eval_episodes", 0)):
            if getattr(self, key) < low:
                what = "the budget must be > 0" if key == "steps" else f"must be >= {low}"
                raise ConfigError(f"{key}: {what}, got {getattr(self, key)}")
        if self.vec_env not in ("dummy", "subproc"):
            raise ConfigError(f"vec_env: dummy or subproc, got {self.vec_env!r}")
        if self.env_kwargs is not None:
            parse_env_kwargs(self.env_kwargs)

    @cached_property
    def settings(self) -> DiscoverSettings:
        """The hyper-parameters alone, without the run options."""
        return DiscoverSettings(**{k: getattr(self, k) for k in SETTINGS})

    def env_kwargs_dict(self) -> dict[str, Any] | None:
        return None if self.env_kwargs is None else parse_env_kwargs(self.env_kwargs)


RUN_OPTIONS = tuple(f.name for f in dataclasses.fields(DiscoverConfig) if f.name not in SETTINGS)
"""The keys :class:`DiscoverConfig` adds to the settings: where things go, how long to train, how to report."""
