"""IntentionGAN: the multi-modal imitation GAN of Hausman et al. (2017), composed around an SB3 learner.

Pieces (each small and replaceable):

- the generator: any stable-baselines3 learner -- PPO (default), sb3-contrib TRPO (the paper's), or
  SAC (off-policy, rewards relabelled at sample time) -- training pi(a | s, i) on ``[s, code(i)]``;
- :class:`~hirl.options.intention.IntentionWrapper` draws i ~ p(i) per episode;
- :class:`~hirl.options.networks.Discriminator` D(s,a) with annealed Gaussian instance noise;
- :class:`~hirl.options.networks.IntentionPosterior` p(i|s,a), trained on the policy's own pairs;
- :class:`~hirl.options.reward.LearnedReward` = D-reward + lambda_I log p(i|s,a).

The :class:`_GANCallback` hooks them into the learner: it trains D and the posterior on each rollout
(on-policy) or every ``disc_every`` steps (off-policy), relabels rewards, logs the paper's two
instability signs (discriminator accuracy, posterior loss), keeps the per-intention ground-truth returns
for the figures (scoring only), shows progress and writes atomic checkpoints.
"""

from __future__ import annotations

import json
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv
from tqdm.auto import tqdm

from hirl.checkpoint import (
    global_rng_state,
    load_checkpoint,
    save_checkpoint,
    set_global_rng_state,
    stop_on_signal,
)
from hirl.config import DiscoverConfig
from hirl.demos import DemoSet
from hirl.envs import make_env
from hirl.errors import CheckpointError, ConfigError, HirlError, NonFiniteError
from hirl.options.features import set_policy_normalizer
from hirl.options.intention import IntentionSpace, IntentionWrapper
from hirl.options.networks import Discriminator, IntentionPosterior
from hirl.options.policies import FoldedBCPolicy, policy_class_of, policy_kwargs_of, sb3_policy_kwargs
from hirl.options.resume import check_resume_config
from hirl.options.reward import LearnedReward, RelabelingReplayBuffer, relabel_rollout

CHECKPOINT_KIND = "hirl-discover-checkpoint"


def intention_space_of(config: DiscoverConfig) -> IntentionSpace:
    if config.continuous:
        return IntentionSpace(num_intentions=0, continuous_dim=1)
    return IntentionSpace(num_intentions=config.intentions)


def make_intention_env(env_id: str, env_kwargs: dict[str, Any], space: IntentionSpace) -> gym.Env:
    return IntentionWrapper(make_env(env_id, **env_kwargs), space)


def build_learner(config: DiscoverConfig, venv: VecEnv, tb_dir: str | None, obs_dim: int) -> BaseAlgorithm:
    pk = policy_kwargs_of(config, obs_dim)
    policy_cls = policy_class_of(pk)
    common: dict[str, Any] = {"seed": config.seed, "device": "cpu", "verbose": 0, "tensorboard_log": tb_dir,
                              "policy_kwargs": sb3_policy_kwargs(pk),
                              "gamma": config.gamma,
                              "learning_rate": config.learning_rate}
    if config.generator == "ppo":
        return PPO(policy_cls, venv, n_steps=config.n_steps, batch_size=config.batch_size,
                   n_epochs=config.n_epochs, gae_lambda=config.gae_lambda, ent_coef=config.ent_coef, **common)
    if config.generator == "trpo":
        from sb3_contrib import TRPO

        return TRPO(policy_cls, venv, n_steps=config.n_steps, gae_lambda=config.gae_lambda,
                    batch_size=min(config.batch_size * 4, config.n_steps * config.n_envs), **common)
    if config.generator == "sac":
        return SAC("MlpPolicy", venv, buffer_size=config.buffer_size, batch_size=config.batch_size,
                   learning_starts=config.learning_starts, replay_buffer_class=RelabelingReplayBuffer, **common)
    raise HirlError(f"unknown generator {config.generator!r}")


@dataclass
class TrainingHistory:
    """What training logged, for the report (scoring-only fields are marked)."""

    steps: list[int] = field(default_factory=list)
    disc_accuracy: list[float] = field(default_factory=list)
    posterior_loss: list[float] = field(default_factory=list)
    posterior_accuracy: list[float] = field(default_factory=list)
    noise_std: list[float] = field(default_factory=list)
    reward_disc: list[float] = field(default_factory=list)
    reward_intention: list[float] = field(default_factory=list)
    # scoring only: per finished episode, the intention code and every skill's true return / success
    episode_steps: list[int] = field(default_factory=list)
    episode_code: list[list[float]] = field(default_factory=list)
    episode_returns: list[list[float]] = field(default_factory=list)
    episode_success: list[list[bool]] = field(default_factory=list)

    def to_dict(self) -> dict[str, list[Any]]:
        return {k: list(v) for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainingHistory:
        h = cls()
        for k, v in d.items():
            if hasattr(h, k):
                setattr(h, k, list(v))
        return h


class IntentionGAN:
    """Discover K intentions (options) from unlabelled demonstrations.

    >>> gan = IntentionGAN(config=cfg, demos=load_demos(path))       # doctest: +SKIP
    >>> gan.learn()                                                  # doctest: +SKIP
    >>> library = gan.to_library()                                   # doctest: +SKIP
    """

    def __init__(self, *, config: DiscoverConfig, demos: DemoSet, env_id: str | None = None,
                 env_kwargs: dict[str, Any] | None = None):
        self.config = config
        self.demos = demos
        self.env_id = env_id or config.env or demos.env_id
        kw = env_kwargs if env_kwargs is not None else config.env_kwargs_dict()
        self.env_kwargs = dict(demos.env_kwargs if kw is None else kw)
        self.space = intention_space_of(config)
        self.out = Path(config.out)
        torch.set_num_threads(config.torch_threads)
        self._seed_everything(config.seed)

        probe = make_env(self.env_id, **self.env_kwargs)
        demos.check_env(probe)
        obs_space, act_space = probe.observation_space, probe.action_space
        assert isinstance(obs_space, gym.spaces.Box) and isinstance(act_space, gym.spaces.Box)
        self.env_observation_space, self.env_action_space = obs_space, act_space
        probe.close()
        self.obs_dim = int(obs_space.shape[0])
        self.act_dim = int(act_space.shape[0])

        fns = [lambda: make_intention_env(self.env_id, self.env_kwargs, self.space) for _ in range(config.n_envs)]
        self.venv = SubprocVecEnv(fns) if config.vec_env == "subproc" else DummyVecEnv(fns)
        self.venv.seed(config.seed)
        tb = str(self.out / "tb")
        self.learner = build_learner(config, self.venv, tb, self.obs_dim)
        if config.normalize_obs:
            set_policy_normalizer(self.learner.policy, demos.obs)

        self.discriminator = Discriminator(self.obs_dim, self.act_dim, config.disc_hidden)
        self.posterior = IntentionPosterior(
            self.obs_dim, self.act_dim, hidden=config.posterior_hidden,
            num_intentions=self.space.num_intentions if self.space.categorical else 0,
            continuous_dim=self.space.continuous_dim)
        exp = torch.as_tensor(np.concatenate([demos.obs, demos.actions], 1))
        self.discriminator.norm.fit(exp)
        self.posterior.norm.fit(exp)
        self.disc_opt = torch.optim.Adam(self.discriminator.parameters(), lr=config.disc_lr)
        self.post_opt = torch.optim.Adam(self.posterior.parameters(), lr=config.posterior_lr)
        self.reward_fn = LearnedReward(self.discriminator, self.posterior, obs_dim=self.obs_dim,
                                       lambda_i=config.lambda_i, form=config.reward_form,
                                       action_low=act_space.low, action_high=act_space.high)
        if isinstance(self.learner, SAC):
            assert isinstance(self.learner.replay_buffer, RelabelingReplayBuffer)
            low, high = act_space.low, act_space.high

            def sac_reward(obs: torch.Tensor, scaled: torch.Tensor) -> torch.Tensor:
                # SAC stores actions scaled to [-1, 1]; D and the posterior see env actions
                act = torch.as_tensor(low) + 0.5 * (scaled + 1.0) * torch.as_tensor(high - low)
                return self.reward_fn(obs, act)

            self.learner.replay_buffer.reward_fn = sac_reward
        self.expert_obs = torch.as_tensor(demos.obs)
        self.expert_act = torch.as_tensor(demos.actions)
        self.rng = np.random.default_rng(np.random.SeedSequence([config.seed, 0xD15C]))
        self.history = TrainingHistory()
        self.last_stats: dict[str, float] = {}
        self.updates = 0
        self.wall_time = 0.0
        self._learn_t0: float | None = None
        self._callback: _GANCallback | None = None
        self._structured = False  # infer_structure done (once per run; a checkpoint holds its result)
        self.stop_requested = False
        """Set by SIGINT / SIGTERM during :meth:`learn` (or by the caller): stop at the next rollout boundary
        with the checkpoint written there (see :attr:`stopped`)."""
        self.stopped_at: int | None = None
        """The env step of that checkpoint, once a stop happened."""
        self.bc_curve: list[float] = []
        self.segment_stats: dict[str, float] = {}
        self.segment_labels: np.ndarray | None = None
        """The demo pairs' intentions from ``--segment`` (None: no labelling)."""
        self.prior: Any = None
        """The state-dependent prior g(i|s) (an :class:`~hirl.options.prior.IntentionPrior`; None: uniform)."""
        self._bc_pending: list[torch.Tensor] = []  # BC losses since the last bc_stats (checked there)
        self._codes_cache: tuple[int, torch.Tensor] | None = None
        self._segment_onehot: torch.Tensor | None = None
        self._posterior_version = 0  # bumped whenever the posterior's weights change
        # lambda_I = 0: every intention code clones every pair (categories, or 5 values per continuous dim)
        self._bc_grid = torch.as_tensor(np.stack(self.space.evaluation_points(per_dim=5)), dtype=torch.float32)
        self._bc_mode = config.bc_codes or ("segment" if config.segment_mode in ("episodes", "switches") else
                                            "posterior" if self.space.categorical else "policy")
        if config.bc_coef > 0 or (config.bc_coef_end or 0) > 0:
            self._install_bc()

    def _policy_actions(self, act: torch.Tensor) -> torch.Tensor:
        """Env actions -> the units the learner's distribution is over (SAC: scaled to [-1, 1])."""
        if not isinstance(self.learner, SAC):
            return act
        low = torch.as_tensor(self.env_action_space.low)
        high = torch.as_tensor(self.env_action_space.high)
        return 2.0 * (act - low) / (high - low) - 1.0

    def infer_structure(self) -> dict[str, float]:
        """Label the demo pairs (``--segment``: the E-step on the demo episodes, or a Gaussian mixture), fit the
        state-dependent prior g(i|s) to the labels (``--prior state``) and hand it to the rollout envs. Called
        once, before the warm start; a checkpoint keeps the result. Returns what it measured (the labels' NMI
        with the demos' hidden labels is computed for the report only, never used)."""
        c = self.config
        mode = c.segment_mode
        stats: dict[str, float] = {}
        if mode in ("episodes", "switches"):
            from hirl.options.segmentation import infer_intentions

            seg = infer_intentions(self.demos.obs, self.demos.actions, self.demos.episode,
                                   self.space.num_intentions, seed=c.seed, switches=mode == "switches",
                                   switch_cost=c.switch_cost)
            self.segment_labels = seg.labels
            stats.update({"estep/log_likelihood": seg.log_likelihood, "estep/iterations": float(seg.iterations)})
        elif mode == "gmm":
            from hirl.options.warmstart import gmm_segments

            self.segment_labels = gmm_segments(self.demos.obs, self.demos.actions, self.space.num_intentions, c.seed)
        if self.segment_labels is not None and (self.demos.labels >= 0).all():
            from sklearn.metrics import normalized_mutual_info_score

            stats["segment_nmi"] = float(normalized_mutual_info_score(self.demos.labels, self.segment_labels))
        if c.state_prior and self.segment_labels is not None:
            from hirl.options.prior import IntentionPrior

            self.prior = IntentionPrior(self.obs_dim, self.space.num_intentions, c.posterior_hidden)
            stats.update(self.prior.fit(self.demos.obs, self.segment_labels, self.demos.episode, seed=c.seed))
            self._push_prior()
        self.segment_stats = stats
        self._structured = True
        return stats

    def _push_prior(self) -> None:
        fn = self.prior.numpy_fn() if self.prior is not None else None
        self.venv.env_method("set_prior", fn, self.config.termination, self.config.explore)

    def warm_start(self) -> list[float]:
        """The unsupervised BC warm start (``config.bc_steps``): each pair cloned into its label's intention
        where the demos are labelled (and the posterior pre-trained on the labels); else a mixture over the
        intentions when lambda_I > 0, plain BC of every intention when lambda_I = 0."""
        from hirl.options.warmstart import warm_start

        c = self.config
        if not self._structured:
            self.infer_structure()
        policy = self.learner.policy
        params = self.learner.actor.parameters() if isinstance(self.learner, SAC) else policy.parameters()
        opt = torch.optim.Adam(params, lr=1e-3)
        acts = self._policy_actions(self.expert_act).numpy()
        labels = self.segment_labels
        if labels is not None:
            self.segment_stats.update(self.pretrain_posterior(labels))
        self.bc_curve = warm_start(policy, opt, self.demos.obs, acts, self.space, labels=labels,
                                   mixture=c.lambda_i > 0, steps=c.bc_steps, batch=c.batch_size, rng=self.rng)
        return self.bc_curve

    def pretrain_posterior(self, labels: np.ndarray) -> dict[str, float]:
        """Fit p(i|s,a) to a labelling of the expert pairs (``bc_steps`` Adam steps)."""
        c = self.config
        code = torch.nn.functional.one_hot(torch.as_tensor(labels), self.space.num_intentions).float()
        stats: dict[str, float] = {}
        for _ in range(c.bc_steps):
            idx = torch.as_tensor(self.rng.integers(0, len(labels), size=min(c.batch_size, len(labels))))
            loss, stats = self.posterior.loss(self.expert_obs[idx], self.expert_act[idx], code[idx])
            self.post_opt.zero_grad()
            loss.backward()
            self.post_opt.step()
        self._posterior_version += 1
        return stats

    def bc_weight(self, step: int) -> float:
        c = self.config
        frac = min(1.0, step / max(1, c.steps))
        end = c.bc_coef if c.bc_coef_end is None else c.bc_coef_end
        return c.bc_coef + frac * (end - c.bc_coef)

    def bc_batch(self) -> tuple[torch.Tensor, torch.Tensor, int]:
        """An expert minibatch for the behaviour-cloning term: policy inputs (state + code), actions in the
        learner's units, and m, the codes per pair (rows come in groups of m per pair).

        lambda_I > 0: each expert pair trains the intention the posterior assigns it (argmax p(i|s,a), or the
        posterior mean for continuous codes; m = 1) -- the posterior is trained on the policy's own pairs,
        so this sharpens what each intention already does, with no labels. ``bc_codes="policy"``: every
        code of the grid is tried and the one whose policy explains the pair best trains (hard EM).
        lambda_I = 0 (GAIL): every code of the grid clones every pair, so the baseline gets the same term
        without the latent structure.
        """
        c = self.config
        ei = torch.as_tensor(self.rng.integers(0, len(self.expert_obs), size=c.bc_batch))
        s, a = self.expert_obs[ei], self._policy_actions(self.expert_act[ei])
        if c.lambda_i > 0 and self._bc_mode == "segment":
            return torch.cat([s, self._segment_codes()[ei]], 1), a, 1
        if c.lambda_i > 0 and self._bc_mode == "posterior":
            return torch.cat([s, self._posterior_codes()[ei]], 1), a, 1
        m = len(self._bc_grid)
        return (torch.cat([s.repeat_interleave(m, 0), self._bc_grid.repeat(len(s), 1)], 1),
                a.repeat_interleave(m, 0), m)

    def bc_reduce(self, nll_rows: torch.Tensor, m: int) -> torch.Tensor:
        """The BC loss from the per-row NLLs of :meth:`bc_batch` (hard EM: the best code per pair)."""
        if m == 1:
            return nll_rows.mean()
        nll = nll_rows.reshape(-1, m)
        if self.config.lambda_i > 0:  # bc_codes="policy"
            return nll.gather(1, nll.detach().argmin(1, keepdim=True)).mean()
        return nll.mean()

    def bc_nll(self) -> torch.Tensor:
        """Behaviour-cloning loss on an expert minibatch (with gradients; see :meth:`bc_batch`).
        PPO: a Gaussian NLL of the mean with the policy's std held fixed (BC must not shrink exploration);
        SAC: the squashed Gaussian's log-likelihood."""
        obs, act, m = self.bc_batch()
        return self.bc_reduce(self._nll(obs, act), m)

    def demo_assignments(self, codes: str | None = None) -> np.ndarray:
        """The intention each expert pair's BC term trains now (categorical spaces), under ``codes``
        (default: this run's ``bc_codes``): ``"posterior"`` argmax p(i|s,a); ``"policy"`` the intention whose
        policy gives the pair's action the lowest NLL (the hard-EM choice of :meth:`bc_reduce`). A diagnostic:
        compare it with the demos' hidden labels to see whether BC pulls the intentions apart."""
        if not self.space.categorical:
            raise HirlError("demo_assignments: only for categorical intentions")
        mode = codes or self._bc_mode
        if mode == "segment":
            return self._segment_codes().argmax(1).numpy()
        if mode == "posterior":  # the codes the BC term uses, cached per posterior update
            return self._posterior_codes().argmax(1).numpy()
        if mode != "policy":
            raise HirlError(f"demo_assignments: unknown codes {mode!r}; use 'posterior' or 'policy'")
        k = self.space.num_intentions
        act = self._policy_actions(self.expert_act)
        best = np.empty(len(act), dtype=np.int64)
        with torch.no_grad():
            for lo in range(0, len(act), 8192):
                s, a = self.expert_obs[lo:lo + 8192], act[lo:lo + 8192]
                nll = torch.stack([self._nll(torch.cat([s, self._bc_grid[c].expand(len(s), -1)], 1), a)
                                   for c in range(k)], 1)
                best[lo:lo + len(s)] = nll.argmin(1).numpy()
        return best

    def _segment_codes(self) -> torch.Tensor:
        """One-hot codes of the demo pairs' labels from ``--segment`` (computed once)."""
        if self._segment_onehot is None:
            if self.segment_labels is None:
                raise HirlError("bc_codes 'segment' needs labels of the demos (--segment episodes, switches or gmm)")
            self._segment_onehot = torch.nn.functional.one_hot(
                torch.as_tensor(self.segment_labels), self.space.num_intentions).float()
        return self._segment_onehot

    def _posterior_codes(self) -> torch.Tensor:
        """The posterior's code for every expert pair (one-hot argmax, or the mean for continuous codes),
        computed once per posterior update (D and p(i|s,a) change only between the learner's updates)."""
        key = self._posterior_version
        if self._codes_cache is None or self._codes_cache[0] != key:
            with torch.no_grad():
                guess = self.posterior.predict(self.expert_obs, self.expert_act)
            codes = (torch.nn.functional.one_hot(guess, self.space.num_intentions).float()
                     if self.space.categorical else guess.reshape(len(guess), -1).float())
            self._codes_cache = (key, codes)
        return self._codes_cache[1]

    def _nll(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        if isinstance(self.learner, SAC):
            from hirl.options.warmstart import policy_log_prob

            return -policy_log_prob(self.learner.policy)(obs, act)
        policy = self.learner.policy
        assert isinstance(policy, ActorCriticPolicy)
        dist = policy.get_distribution(obs).distribution
        assert isinstance(dist, torch.distributions.Normal)
        z = (act - dist.mean) / dist.stddev.detach()
        return 0.5 * z.pow(2).sum(-1)

    def _install_bc(self) -> None:
        """Add the BC term to every gradient step of the generator's actor (one loss: RL + bc_coef * BC).

        PPO: folded into PPO's own minibatch pass by the policy class (:class:`FoldedBCPolicy`, given a
        :class:`~hirl.options.policies.BCTerm` that draws the expert rows and the weight). SAC: a pre-step hook
        on the actor's optimizer adds bc_weight * grad(BC) after SB3's backward and clips the sum to SB3's norm.
        (Interleaving separate BC steps between updates was measured to fail: the rollouts then come from a
        policy the RL update keeps pulling away from, and the final policy -- the one without the last BC nudge
        -- was far worse than the training curves.)
        """
        learner = self.learner  # (DiscoverConfig refuses the BC term with trpo)
        every = self.config.bc_every
        calls = [0]

        def weight_now() -> float:
            calls[0] += 1
            return 0.0 if calls[0] % every else every * self.bc_weight(self.learner.num_timesteps)

        if isinstance(learner, SAC):
            opt, params = learner.actor.optimizer, list(learner.actor.parameters())
            max_norm = getattr(learner, "max_grad_norm", None)

            def hook(optimizer: torch.optim.Optimizer, args: Any, kwargs: Any) -> None:
                weight = weight_now()
                if weight <= 0:
                    return
                with torch.enable_grad():
                    nll = self.bc_nll()
                    (weight * nll).backward()
                self._bc_pending.append(nll.detach())
                if max_norm is not None:
                    torch.nn.utils.clip_grad_norm_(params, max_norm)

            opt.register_step_pre_hook(hook)
            return
        policy = learner.policy
        assert isinstance(policy, FoldedBCPolicy)
        gan = self

        class Term:  # the BCTerm the policy asks at each of PPO's minibatches
            def draw(self) -> tuple[torch.Tensor, torch.Tensor, int, float] | None:
                weight = weight_now()
                if weight <= 0:
                    return None
                e_obs, e_act, m = gan.bc_batch()
                return e_obs, e_act, m, weight

            def loss(self, per_row: torch.Tensor, rows_per_pair: int) -> torch.Tensor:
                nll = gan.bc_reduce(per_row, rows_per_pair)
                gan._bc_pending.append(nll.detach())
                return nll

        policy.bc_term = Term()

    def bc_stats(self) -> dict[str, float]:
        """Mean BC loss since the last call, and the current weight (empty when BC is off); the losses are
        checked for NaN/inf here, once per update, not at every gradient step."""
        if not self._bc_pending:
            return {}
        pending = torch.stack(self._bc_pending)
        self._bc_pending.clear()
        if not torch.isfinite(pending).all():
            raise NonFiniteError(f"behaviour-cloning loss is {float(pending[~torch.isfinite(pending)][0])} "
                                 f"in the update before env step {self.learner.num_timesteps}")
        return {"bc/nll": float(pending.mean()), "bc/weight": self.bc_weight(self.learner.num_timesteps)}

    # -- seeding ---------------------------------------------------------------------------------------------
    @staticmethod
    def _seed_everything(seed: int) -> None:
        random.seed(seed)
        np.random.seed(seed % 2**32)
        torch.manual_seed(seed)

    # -- the adversarial updates -------------------------------------------------------------------------------
    def noise_std(self, step: int) -> float:
        """Instance noise: linear from noise_start to noise_end over the first noise_anneal of training."""
        c = self.config
        frac = min(1.0, step / max(1.0, c.noise_anneal * c.steps))
        return c.noise_start + frac * (c.noise_end - c.noise_start)

    def update_networks(self, policy_obs: np.ndarray, actions: np.ndarray, step: int) -> dict[str, float]:
        """Train D (expert vs policy pairs) and p(i|s,a) (policy pairs) on a batch of the policy's data."""
        c = self.config
        obs_t = torch.as_tensor(policy_obs, dtype=torch.float32)
        s_all, code_all = self.reward_fn.split(obs_t)
        a_all = self.reward_fn.clip(torch.as_tensor(actions, dtype=torch.float32))
        n = len(obs_t)
        noise = self.noise_std(step)
        stats: dict[str, list[float]] = {}

        def add(d: dict[str, float]) -> None:
            for k, v in d.items():
                stats.setdefault(k, []).append(v)

        for _ in range(c.disc_updates):
            gi = self.rng.integers(0, n, size=min(c.disc_batch, n))
            ei = self.rng.integers(0, len(self.expert_obs), size=len(gi))
            loss, st = self.discriminator.loss(self.expert_obs[ei], self.expert_act[ei], s_all[gi], a_all[gi],
                                               noise_std=noise, grad_penalty=c.grad_penalty)
            if not torch.isfinite(loss):
                raise NonFiniteError(f"discriminator loss is {float(loss)} at env step {step}")
            self.disc_opt.zero_grad()
            loss.backward()
            self.disc_opt.step()
            add(st)
        anchor = self._segment_codes() if self.prior is not None else None
        for _ in range(c.posterior_updates):
            gi = self.rng.integers(0, n, size=min(c.disc_batch, n))
            loss, st = self.posterior.loss(s_all[gi], a_all[gi], code_all[gi])
            if anchor is not None:  # the demos' labels too: what each option's skill looks like where it is due
                ej = torch.as_tensor(self.rng.integers(0, len(self.expert_obs), size=len(gi)))
                e_loss, _ = self.posterior.loss(self.expert_obs[ej], self.expert_act[ej], anchor[ej])
                loss = loss + e_loss
            if not torch.isfinite(loss):
                raise NonFiniteError(f"posterior loss is {float(loss)} at env step {step}")
            self.post_opt.zero_grad()
            loss.backward()
            self.post_opt.step()
            add(st)
        self._posterior_version += 1
        out = {k: float(np.mean(v)) for k, v in stats.items()}
        out["disc/noise_std"] = noise
        self.updates += 1
        self.last_stats = out
        return out

    def record(self, step: int, stats: dict[str, float]) -> None:
        h = self.history
        h.steps.append(step)
        h.disc_accuracy.append(stats.get("disc/accuracy", float("nan")))
        h.posterior_loss.append(stats.get("posterior/loss", float("nan")))
        h.posterior_accuracy.append(stats.get("posterior/accuracy", float("nan")))
        h.noise_std.append(stats.get("disc/noise_std", float("nan")))
        h.reward_disc.append(stats.get("reward/disc", float("nan")))
        h.reward_intention.append(stats.get("reward/intention", float("nan")))

    # -- training loop -------------------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        return self.out / "checkpoint.pt"

    def learn(self, *, resume: bool = False, progress: bool | None = None, steps: int | None = None,
              callback: BaseCallback | None = None, checkpoint: bool = True) -> IntentionGAN:
        """Train up to ``config.steps`` env steps in all (continuing a checkpoint with ``resume``).

        ``steps``: at most this many more in this call, so training can go in chunks (a benchmark timing
        each chunk, a notebook looking in between); later calls continue the same episodes and counters.
        ``callback``: an extra SB3 callback, run after hirl's own (e.g. a probe in ``_on_rollout_end``).
        ``checkpoint``: write the checkpoint at the end of the call (periodic ones are written anyway).
        """
        c = self.config
        if resume:
            if not self.checkpoint_path.exists():
                raise CheckpointError(f"--resume: no checkpoint at {self.checkpoint_path}; run without --resume")
            self.load_checkpoint(self.checkpoint_path)
        done = self.learner.num_timesteps
        if resume and c.steps < done:
            raise ConfigError(f"steps: the checkpoint {self.checkpoint_path} is at {done} env steps, past --steps "
                              f"{c.steps}; pass --steps {done} to score it as it is, or more to train on")
        if not resume and done == 0:
            if not self._structured:
                self.infer_structure()
            if c.bc_steps > 0 and not self.bc_curve:  # not warm-started yet (its curve is empty until then)
                self.warm_start()
        remaining = c.steps - done if steps is None else min(int(steps), c.steps - done)
        if remaining > 0:
            if self._callback is None:  # one per trainer: chunks share its per-episode sums
                self._callback = _GANCallback(self, progress=False)
            cb = self._callback
            cb.progress = c.progress if progress is None else progress
            self.stop_requested = cb.halted = False  # a call after a stopped one trains on
            self._learn_t0 = time.time()
            try:
                with stop_on_signal(self):
                    self.learner.learn(total_timesteps=remaining,
                                       callback=cb if callback is None else [cb, callback],
                                       reset_num_timesteps=not resume and done == 0, tb_log_name="discover")
            finally:
                self.wall_time += time.time() - self._learn_t0
                self._learn_t0 = None
                cb.close_bar()
            if checkpoint and not self.stopped:  # a stopped run wrote its checkpoint at the rollout boundary
                self.save_checkpoint()
        return self

    @property
    def stopped(self) -> bool:
        """Whether :meth:`learn` ended early on a stop request: the checkpoint holds the state at the last
        rollout boundary (the steps of the rollout it broke off are not counted there), --resume continues."""
        return self._callback is not None and self._callback.halted

    # -- checkpoints ---------------------------------------------------------------------------------------
    def save_checkpoint(self, path: Path | None = None) -> Path:
        path = path or self.checkpoint_path
        params = self.learner.get_parameters()
        payload: dict[str, Any] = {
            "config": json.dumps(self.config.to_dict()),
            "demos_sha256": self._demos_sha256(),
            "env_id": self.env_id,
            "env_kwargs": json.dumps(self.env_kwargs),
            "num_timesteps": int(self.learner.num_timesteps),
            "n_updates": int(getattr(self.learner, "_n_updates", 0)),
            "episode_num": int(getattr(self.learner, "_episode_num", 0)),
            "learner": params,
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
        if self.segment_labels is not None:
            payload["segment_labels"] = torch.as_tensor(self.segment_labels)
            payload["segment_stats"] = json.dumps(self.segment_stats)
        if self.prior is not None:
            payload["prior"] = self.prior.state_dict()
        rb = getattr(self.learner, "replay_buffer", None)
        if isinstance(rb, RelabelingReplayBuffer):
            size = rb.buffer_size if rb.full else rb.pos
            payload["replay"] = {
                "observations": torch.from_numpy(rb.observations[:size].copy()),
                "next_observations": torch.from_numpy(rb.next_observations[:size].copy()),
                "actions": torch.from_numpy(rb.actions[:size].copy()),
                "rewards": torch.from_numpy(rb.rewards[:size].copy()),
                "dones": torch.from_numpy(rb.dones[:size].copy()),
                "timeouts": torch.from_numpy(rb.timeouts[:size].copy()),
                "pos": int(rb.pos), "full": bool(rb.full),
            }
        save_checkpoint(path, payload, kind=CHECKPOINT_KIND)
        return path

    def _demos_sha256(self) -> str:
        return self.demos.sha256()

    def load_checkpoint(self, path: Path) -> None:
        ck = load_checkpoint(path, kind=CHECKPOINT_KIND)
        if ck["env_id"] != self.env_id or json.loads(ck["env_kwargs"]) != self.env_kwargs:
            raise CheckpointError(
                f"{path}: made for env {ck['env_id']} {ck['env_kwargs']}, not {self.env_id} "
                f"{json.dumps(self.env_kwargs)}; use a fresh --out or the same --env/--env-kwargs")
        check_resume_config(self.config, json.loads(ck["config"]), path)
        if "demos_sha256" in ck and ck["demos_sha256"] != self._demos_sha256():
            raise CheckpointError(f"{path}: was trained on other demonstrations than {self.demos.path} (their "
                                  "pairs differ); resume with the demos it was trained on, or use a fresh --out")
        try:
            self.learner.set_parameters(ck["learner"], exact_match=True)
            self.discriminator.load_state_dict(ck["discriminator"])
            self.posterior.load_state_dict(ck["posterior"])
            self._posterior_version += 1
        except (RuntimeError, ValueError, KeyError) as exc:
            raise CheckpointError(f"{path}: weights do not fit this configuration: {exc}") from None
        self.disc_opt.load_state_dict(ck["disc_opt"])
        self.post_opt.load_state_dict(ck["post_opt"])
        self.learner.num_timesteps = int(ck["num_timesteps"])
        if hasattr(self.learner, "_n_updates"):
            self.learner._n_updates = int(ck["n_updates"])
        self.learner._episode_num = int(ck["episode_num"])
        self.history = TrainingHistory.from_dict(json.loads(ck["history"]))
        self.updates = int(ck["updates"])
        self.wall_time = float(ck["wall_time"])
        rng = ck["rng"]
        set_global_rng_state(rng)
        self.rng.bit_generator.state = json.loads(rng["gan"])
        # fresh episodes, deterministically seeded from the checkpoint's step
        self.venv.seed(self.config.seed + int(ck["num_timesteps"]))
        self.learner._last_obs = self.venv.reset()  # type: ignore[assignment]
        self._callback = None  # the episodes restart, so do the callback's per-episode sums
        for i, st in enumerate(json.loads(rng["intention_wrappers"])):
            self.venv.env_method("set_rng_state", st, indices=[i])
        self._structured = True
        if "segment_labels" in ck:
            labels = ck["segment_labels"].numpy()
            if len(labels) != len(self.demos):
                raise CheckpointError(f"{path}: its demo labels cover {len(labels)} pairs, the demos "
                                      f"{len(self.demos)}: resume with the same --demos")
            self.segment_labels = labels
            self.segment_stats = json.loads(ck["segment_stats"])
            self._segment_onehot = None
        if "prior" in ck:
            from hirl.options.prior import IntentionPrior

            self.prior = IntentionPrior(self.obs_dim, self.space.num_intentions, self.config.posterior_hidden)
            self.prior.load_state_dict(ck["prior"])
            self._push_prior()
        rb = getattr(self.learner, "replay_buffer", None)
        if isinstance(rb, RelabelingReplayBuffer) and "replay" in ck:
            r = ck["replay"]
            n = len(r["observations"])
            if n > rb.buffer_size:
                raise CheckpointError(f"{path}: replay buffer of {n} rows exceeds buffer_size {rb.buffer_size}")
            for key in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
                getattr(rb, key)[:n] = r[key].numpy()
            rb.pos, rb.full = int(r["pos"]), bool(r["full"])

    # -- results -------------------------------------------------------------------------------------------
    def to_library(self):
        """The trained policy, frozen, with D, the posterior and metadata: an option library."""
        from hirl.options.library import OptionLibrary

        return OptionLibrary.from_trainer(self)


class _GANCallback(BaseCallback):
    """Hooks D/posterior training, reward relabelling, monitoring, progress and checkpoints into SB3."""

    def __init__(self, gan: IntentionGAN, *, progress: bool):
        super().__init__()
        self.gan = gan
        self.progress = progress
        self.bar: tqdm | None = None
        self.last_ckpt = 0
        self.last_disc = 0
        self.ep_returns: np.ndarray | None = None
        self.off_prior: np.ndarray | None = None  # (n_steps, n_envs): rollout steps run outside g's choice
        self._on_policy = False
        self.halted = False
        """A stop was requested: the checkpoint was written at a rollout start and SB3's loop ends."""

    def _on_training_start(self) -> None:
        c = self.gan.config
        self.last_ckpt = self.model.num_timesteps
        self.last_disc = self.model.num_timesteps
        if self.progress:
            self.bar = tqdm(total=c.steps, initial=self.model.num_timesteps, unit="step", dynamic_ncols=True,
                            position=c.progress_position,
                            desc=f"discover {c.generator} λ_I={c.lambda_i:g}", smoothing=0.05)

    def close_bar(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def _init_callback(self) -> None:
        self._on_policy = isinstance(self.model, OnPolicyAlgorithm)

    def _on_step(self) -> bool:
        gan = self.gan
        infos = self.locals["infos"]
        dones = self.locals["dones"]
        ep = self.ep_returns
        if ep is None and "skill_rewards" in infos[0]:
            ep = self.ep_returns = np.zeros((len(infos), len(infos[0]["skill_rewards"])))
        if ep is not None:
            for e, info in enumerate(infos):
                ep[e] += info["skill_rewards"]
            if dones.any():
                obs_before = self.model._last_obs
                assert isinstance(obs_before, np.ndarray)
                h = gan.history
                for e in np.flatnonzero(dones):
                    h.episode_steps.append(int(self.model.num_timesteps))
                    h.episode_code.append(np.asarray(obs_before[e, gan.obs_dim:], float).round(4).tolist())
                    h.episode_returns.append(ep[e].round(4).tolist())
                    h.episode_success.append([bool(x) for x in infos[e]["skill_success"]])
                    ep[e] = 0
        if self._on_policy and gan.prior is not None and gan.config.explore > 0:
            buf = self.model.rollout_buffer  # type: ignore[attr-defined]
            if self.off_prior is None or self.off_prior.shape != buf.rewards.shape:
                self.off_prior = np.zeros(buf.rewards.shape, np.float32)
            if buf.pos < len(self.off_prior):
                self.off_prior[buf.pos] = [float(bool(info.get("off_prior"))) for info in infos]
        new_obs = self.locals.get("new_obs")
        if new_obs is not None and not np.isfinite(new_obs).all():
            raise NonFiniteError(f"non-finite observation from the env at env step {self.model.num_timesteps}")
        if not self._on_policy:
            obs_before = self.model._last_obs
            if obs_before is not None and not np.isfinite(obs_before).all():  # type: ignore[union-attr,arg-type]
                raise NonFiniteError(f"non-finite observation from the env at env step {self.model.num_timesteps}")
            step = self.model.num_timesteps
            rb = self.model.replay_buffer  # type: ignore[attr-defined]
            if step >= gan.config.learning_starts and step - self.last_disc >= gan.config.disc_every:
                self.last_disc = step
                obs, act = rb.recent(max(gan.config.disc_batch, gan.config.disc_every * gan.config.n_envs), gan.rng)
                low, high = gan.env_action_space.low, gan.env_action_space.high
                stats = gan.update_networks(obs, low + 0.5 * (act + 1.0) * (high - low), step)
                stats.update(gan.bc_stats())
                self._log(stats)
        if self.bar is not None:
            self.bar.update(min(self.model.num_timesteps, self.bar.total) - self.bar.n)
        return not self.halted

    def _on_rollout_start(self) -> None:
        gan = self.gan
        self._check_generator()
        if gan.stop_requested and self.model.num_timesteps < gan.config.steps:
            self.halted = True  # _on_step ends the loop before this rollout's first transition is kept
            gan.stopped_at = int(self.model.num_timesteps)
        if self.halted or self.model.num_timesteps - self.last_ckpt >= gan.config.checkpoint_every:
            self.last_ckpt = self.model.num_timesteps
            gan.save_checkpoint()

    def _on_rollout_end(self) -> None:
        if not self._on_policy:
            return
        gan = self.gan
        buf = self.model.rollout_buffer  # type: ignore[attr-defined]
        obs = buf.observations.reshape(-1, buf.observations.shape[-1])
        if not np.isfinite(obs).all():
            step = int(np.flatnonzero(~np.isfinite(obs).all(1))[0] // buf.n_envs)
            raise NonFiniteError(f"non-finite observation from the env, {step} steps into the rollout that ended "
                                 f"at env step {self.model.num_timesteps}")
        act = buf.actions.reshape(-1, buf.actions.shape[-1])
        stats = gan.update_networks(obs, act, self.model.num_timesteps)
        try:
            off = self.off_prior
            mask = off if gan.prior is not None and off is not None and off.any() else None
            relabel_rollout(buf, gan.reward_fn, self.locals["values"], self.locals["dones"], mask)
            if self.off_prior is not None:
                self.off_prior[:] = 0.0
        except NonFiniteError as exc:
            raise NonFiniteError(f"{exc} for the rollout that ended at env step {self.model.num_timesteps}") from None
        stats.update(gan.reward_fn.last_stats)
        stats.update(gan.bc_stats())
        self._log(stats)

    def _check_generator(self) -> None:
        for name, p in self.model.policy.named_parameters():
            if not torch.isfinite(p).all():
                raise NonFiniteError(
                    f"generator ({self.gan.config.generator}) parameter {name!r} is non-finite after its update "
                    f"before env step {self.model.num_timesteps}: the RL loss diverged (lower --learning-rate)")

    def _log(self, stats: dict[str, float]) -> None:
        gan = self.gan
        self._check_generator()
        stats = {**stats, **gan.reward_fn.last_stats}
        for k, v in stats.items():
            self.logger.record(k, v)
        h = gan.history
        if h.episode_returns:
            recent = h.episode_success[-20:]
            self.logger.record("score/any_skill_success", float(np.mean([any(s) for s in recent])))
        gan.record(self.model.num_timesteps, stats)
        if self.bar is not None:
            post = {"D_acc": f"{stats.get('disc/accuracy', float('nan')):.2f}",
                    "post_loss": f"{stats.get('posterior/loss', float('nan')):.2f}"}
            if "posterior/accuracy" in stats:
                post["post_acc"] = f"{stats['posterior/accuracy']:.2f}"
            self.bar.set_postfix(post, refresh=False)
