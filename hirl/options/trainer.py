"""IntentionGAN: the multi-modal imitation GAN of Hausman et al. (2017), composed around an SB3 learner.

Pieces (each small and replaceable):

- the generator: any stable-baselines3 learner -- PPO (default), sb3-contrib TRPO (the paper's), or
  SAC (off-policy, rewards relabelled at sample time) -- training pi(a | s, i) on ``[s, code(i)]``;
- :class:`~hirl.options.intention.IntentionWrapper` draws i ~ p(i) per episode;
- :class:`~hirl.options.networks.Discriminator` D(s,a) with annealed Gaussian instance noise;
- :class:`~hirl.options.networks.IntentionPosterior` p(i|s,a), trained on the policy's own pairs;
- :class:`~hirl.options.reward.LearnedReward` = D-reward + lambda_I log p(i|s,a).

:class:`~hirl.options.callback.GANCallback` hooks them into the learner's loop, asking the run only what
:class:`~hirl.options.callback.GANSteps` lists. The run holds its parts, each in its own module: the demos'
structure (``structure``, a :class:`~hirl.options.structure.DemoStructure`: the E-step's labels and g(i|s)),
the adversary (``adversary``, an :class:`~hirl.options.adversary.Adversary`: D, the posterior, their optimizers
and the learned reward), the BC term (``bc``, a :class:`~hirl.options.bc.BCTerm`, which PPO's policy holds too)
and the learner (:mod:`hirl.options.learners`); the checkpoint is a function of the state :meth:`run_state`
hands over (:mod:`hirl.options.run_checkpoint`). The warm start and the loop are here.
"""

from __future__ import annotations

import random
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from hirl.checkpoint import load_checkpoint, stop_on_signal
from hirl.config import DiscoverConfig
from hirl.demos import DemoSet
from hirl.envs import make_env
from hirl.errors import CheckpointError
from hirl.options.adversary import Adversary
from hirl.options.bc import BCTerm
from hirl.options.callback import GANCallback
from hirl.options.features import set_policy_normalizer
from hirl.options.learners import TrainingHistory, build_learner, intention_space_of, make_intention_env
from hirl.options.reward import RelabelingReplayBuffer, relabel_rollout
from hirl.options.run_checkpoint import (
    CHECKPOINT_KIND,
    RunState,
    check_checkpoint,
    restore_checkpoint,
    write_checkpoint,
)
from hirl.options.segments import Segmentation
from hirl.options.structure import DemoStructure

__all__ = ["CHECKPOINT_KIND", "IntentionGAN", "TrainingHistory", "build_learner", "intention_space_of",
           "make_intention_env"]


class IntentionGAN:
    """Discover K intentions (options) from unlabelled demonstrations.

    >>> gan = IntentionGAN(config=cfg, demos=load_demos(path))       # doctest: +SKIP
    >>> gan.learn()                                                  # doctest: +SKIP
    >>> library = gan.to_library()                                   # doctest: +SKIP
    """

    def __init__(self, *, config: DiscoverConfig, demos: DemoSet, env_id: str | None = None,
                 env_kwargs: dict[str, Any] | None = None, structure: DemoStructure | None = None):
        """``structure``: the demos' structure, made beforehand by :meth:`DemoStructure.for_run` (default: made
        here, after a resume's checks)."""
        self.config = config
        # the demos without their hidden labels, from here on (pure imitation: hirl.options.imitation)
        demos = self.demos = demos.unlabelled()
        self.env_id = env_id or config.env or demos.env_id
        kw = env_kwargs if env_kwargs is not None else config.env_kwargs_dict()
        self.env_kwargs = dict(demos.env_kwargs if kw is None else kw)
        self.out = Path(config.out)
        torch.set_num_threads(config.torch_threads)
        self._seed_everything(config.seed)
        self._read_checkpoint: dict[str, Any] | None = None  # read for --resume's checks, loaded by learn()
        if config.resume and self.checkpoint_path.exists():  # a refused resume costs no E-step and writes nothing
            self._read_checkpoint = load_checkpoint(self.checkpoint_path, kind=CHECKPOINT_KIND)
            self.check_checkpoint(self._read_checkpoint, self.checkpoint_path)
        self.structure = structure or DemoStructure.for_run(config, demos, self.out, self._read_checkpoint)
        """The demos' labels and g(i|s) (:meth:`infer_structure`, once per run; a checkpoint holds them)."""
        self.space = self.structure.space  # the E-step's labels set the number of intentions

        probe = make_env(self.env_id, **self.env_kwargs)
        demos.check_env(probe)
        obs_space, act_space = probe.observation_space, probe.action_space
        assert isinstance(obs_space, gym.spaces.Box) and isinstance(act_space, gym.spaces.Box)
        self.env_observation_space, self.env_action_space = obs_space, act_space
        probe.close()
        self.obs_dim = int(obs_space.shape[0])
        self.act_dim = int(act_space.shape[0])

        cache = (config.start_cache, config.seed)
        fns = [lambda: make_intention_env(self.env_id, self.env_kwargs, self.space, start_cache=cache)
               for _ in range(config.n_envs)]
        self.venv = SubprocVecEnv(fns) if config.vec_env == "subproc" else DummyVecEnv(fns)
        self.venv.seed(config.seed)
        tb = str(self.out / "tb")
        self.learner = build_learner(config, self.venv, tb, self.obs_dim, self.space)
        if config.normalize_obs:
            set_policy_normalizer(self.learner.policy, demos.obs, config.obs_std_floor)

        self.expert_obs = torch.as_tensor(demos.obs)
        self.expert_act = torch.as_tensor(demos.actions)
        adv = self.adversary = Adversary(config, self.space, self.expert_obs, self.expert_act, act_space.low,
                                         act_space.high)
        if isinstance(self.learner, SAC):
            assert isinstance(self.learner.replay_buffer, RelabelingReplayBuffer)
            sac_policy = self.learner.policy

            def sac_reward(obs: torch.Tensor, scaled: torch.Tensor) -> torch.Tensor:
                # SAC stores actions scaled to [-1, 1] (SB3's scale_action); D and the posterior see env actions
                act = torch.as_tensor(sac_policy.unscale_action(scaled.numpy()), dtype=scaled.dtype)
                return adv.reward_fn(obs, act)

            self.learner.replay_buffer.reward_fn = sac_reward
        self.rng = np.random.default_rng(np.random.SeedSequence([config.seed, 0xD15C]))
        self.bc = BCTerm(config, self.learner, self.space, adv.posterior, self.structure, self.expert_obs,
                         self.expert_act, self.rng)
        """The behaviour-cloning term of the generator's loss (installed in the learner where ``--bc-coef`` > 0)."""
        self.history = TrainingHistory()
        self.last_stats: dict[str, float] = {}
        self.updates = 0
        self.wall_time = 0.0
        self._learn_t0: float | None = None
        self._callback: GANCallback | None = None
        self._callback_state: dict[str, Any] | None = None  # a checkpoint's, for the next callback made
        self.stop_requested = False
        """Set by SIGINT / SIGTERM during :meth:`learn` (or by the caller): stop at the next rollout boundary
        with the checkpoint written there (see :attr:`stopped`)."""
        self.stopped_at: int | None = None
        """The env step of that checkpoint, once a stop happened."""
        self.bc_curve: list[float] = []
        """The BC warm start's losses (empty until :meth:`warm_start`)."""
        if config.bc_coef > 0 or (config.bc_coef_end or 0) > 0:
            self.bc.install()

    # -- seeding ---------------------------------------------------------------------------------------------
    @staticmethod
    def _seed_everything(seed: int) -> None:
        random.seed(seed)
        np.random.seed(seed % 2**32)
        torch.manual_seed(seed)

    # -- the adversarial updates -------------------------------------------------------------------------------
    def update_networks(self, policy_obs: np.ndarray, actions: np.ndarray, step: int) -> dict[str, float]:
        """Train D and p(i|s,a) on a batch of the policy's data (:meth:`Adversary.update`; with g(i|s), the
        posterior also on the demo pairs' labels)."""
        anchor = self.structure.codes() if self.prior is not None else None
        out = self.adversary.update(policy_obs, actions, step, self.rng, anchor,
                                    self.structure.bc_rows if anchor is not None else None)
        self.updates += 1
        self.last_stats = out
        return out

    # -- what the callback asks (hirl.options.callback.GANSteps) -------------------------------------------------
    @property
    def uses_prior(self) -> bool:
        return self.prior is not None

    def relabel(self, buffer: RolloutBuffer, last_values: torch.Tensor, dones: np.ndarray,
                off_prior: np.ndarray | None) -> None:
        relabel_rollout(buffer, self.adversary.reward_fn, last_values, dones, off_prior)

    def reward_stats(self) -> dict[str, float]:
        return self.adversary.reward_fn.last_stats

    def recent_pairs(self, buffer: RelabelingReplayBuffer) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        return buffer.recent(max(c.disc_batch, c.disc_every * c.n_envs), self.rng)

    def policy_code(self, policy_obs: np.ndarray) -> np.ndarray:
        return np.asarray(policy_obs[self.obs_dim:])

    def record_episode(self, step: int, code: np.ndarray, returns: np.ndarray, success: np.ndarray) -> None:
        h = self.history
        h.episode_steps.append(int(step))
        h.episode_code.append(np.asarray(code, float).round(4).tolist())
        h.episode_returns.append(np.asarray(returns).round(4).tolist())
        h.episode_success.append([bool(x) for x in success])

    def recent_success(self) -> float | None:
        recent = self.history.episode_success[-20:]
        return float(np.mean([any(s) for s in recent])) if recent else None

    def bc_stats(self) -> dict[str, float]:
        return self.bc.stats()

    # -- the demos' structure and the warm start -------------------------------------------------------------
    @property
    def segment_labels(self) -> np.ndarray | None:
        """The demo pairs' intentions from ``--segment`` (None: no labelling)."""
        return self.structure.labels

    @property
    def segment_stats(self) -> dict[str, float]:
        return self.structure.stats

    @property
    def prior(self) -> Any:
        """The state-dependent prior g(i|s) (an :class:`~hirl.options.prior.IntentionPrior`; None: uniform)."""
        return self.structure.prior

    @property
    def estep(self) -> Segmentation | None:
        """--segment episodes: the E-step's labelling (None: another ``--segment``)."""
        return self.structure.estep

    def infer_structure(self) -> dict[str, float]:
        """Label the demo pairs and fit g(i|s) (:meth:`DemoStructure.infer`), and hand both to the parts that use
        them: the rollout envs g. Called once, before the warm start."""
        stats = self.structure.infer()
        if self.prior is not None:
            self.push_prior()
        return stats

    def push_prior(self) -> None:
        """Hand g(i|s) to the rollout envs (each draws its episodes' intentions from it)."""
        self.venv.env_method("set_prior", self.prior.numpy_fn(), self.config.termination, self.config.explore)

    def warm_start(self) -> list[float]:
        """The unsupervised BC warm start (``config.bc_steps``): each pair cloned into its label's intention
        where the demos are labelled (and the posterior pre-trained on the labels); else a mixture over the
        intentions when lambda_I > 0, plain BC of every intention when lambda_I = 0."""
        from hirl.options.warmstart import warm_start

        c = self.config
        if not self.structure.done:
            self.infer_structure()
        policy = self.learner.policy
        params = self.learner.actor.parameters() if isinstance(self.learner, SAC) else policy.parameters()
        opt = torch.optim.Adam(params, lr=1e-3)
        labels = self.segment_labels
        if labels is not None:
            codes = torch.as_tensor(self.space.label_codes(labels))
            self.structure.stats.update(self.adversary.posterior.fit_labels(
                self.adversary.post_opt, self.expert_obs, self.expert_act, codes, steps=c.bc_steps,
                batch=c.batch_size, rng=self.rng, rows=self.structure.bc_rows))
        self.bc_curve = warm_start(policy, opt, self.demos.obs, self.bc.expert_act_learner.numpy(), self.space,
                                   labels=labels, mixture=c.lambda_i > 0, steps=c.bc_steps, batch=c.batch_size,
                                   rng=self.rng, rows=self.structure.bc_rows if labels is not None else None,
                                   obs_noise=self.bc.obs_noise)
        return self.bc_curve

    def stop_due(self, step: int) -> bool:
        if self.stop_requested and step < self.config.steps:
            self.stopped_at = int(step)
            return True
        return False

    def record(self, step: int, stats: dict[str, float]) -> None:
        h = self.history
        h.steps.append(step)
        h.disc_accuracy.append(stats.get("disc/accuracy", float("nan")))
        h.posterior_loss.append(stats.get("posterior/loss", float("nan")))
        h.posterior_accuracy.append(stats.get("posterior/accuracy", float("nan")))
        h.noise_std.append(stats.get("disc/noise_std", float("nan")))
        h.reward_disc.append(stats.get("reward/disc", float("nan")))
        h.reward_intention.append(stats.get("reward/intention", float("nan")))

    # -- the checkpoint -------------------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        return self.out / "checkpoint.pt"

    def run_state(self) -> RunState:
        """The state a checkpoint holds (:mod:`hirl.options.run_checkpoint`)."""
        cb = self._callback
        return RunState(
            config=self.config, demos=self.demos, env_id=self.env_id, env_kwargs=self.env_kwargs,
            learner=self.learner, venv=self.venv, adversary=self.adversary, structure=self.structure,
            rng=self.rng, history=self.history, updates=self.updates,
            wall_time=self.wall_time + (time.time() - self._learn_t0 if self._learn_t0 is not None else 0.0),
            callback=None if cb is None else {"last_disc": int(cb.last_disc if cb.last_disc is not None else -1)})

    def save_checkpoint(self, path: Path | None = None) -> Path:
        return write_checkpoint(path or self.checkpoint_path, self.run_state())

    def check_checkpoint(self, ck: dict[str, Any], path: Path) -> None:
        check_checkpoint(ck, path, self.config, self.demos, self.env_id, self.env_kwargs)

    def load_checkpoint(self, path: Path) -> None:
        ck, self._read_checkpoint = self._read_checkpoint, None  # the constructor's read of it, once
        if ck is None or path != self.checkpoint_path:
            ck = load_checkpoint(path, kind=CHECKPOINT_KIND)
        self.check_checkpoint(ck, path)
        got = restore_checkpoint(ck, path, self.run_state(), push_prior=self.push_prior)
        self.history, self.updates, self.wall_time = got.history, got.updates, got.wall_time
        self._callback, self._callback_state = None, got.callback

    # -- training loop -------------------------------------------------------------------------------------

    def learn(self, *, resume: bool = False, progress: bool | None = None, steps: int | None = None,
              callback: BaseCallback | None = None, checkpoint: bool = True) -> IntentionGAN:
        """Train up to ``config.steps`` env steps in all (continuing a checkpoint with ``resume``).

        ``steps``: at most this many more in this call, so training can go in chunks (a benchmark timing
        each chunk, a notebook looking in between); later calls continue the same episodes and counters.
        ``callback``: an extra SB3 callback, run after hirl's own (e.g. a probe in ``_on_rollout_end``).
        ``checkpoint``: write the checkpoint at the end of the call (periodic ones are written anyway).
        """
        c = self.config
        if not resume:  # the constructor's read of a checkpoint is for a resume only (and may go stale)
            self._read_checkpoint = None
        else:
            if not self.checkpoint_path.exists():
                raise CheckpointError(f"--resume: no checkpoint at {self.checkpoint_path}; run without --resume")
            self.load_checkpoint(self.checkpoint_path)
        done = self.learner.num_timesteps
        if not resume and done == 0:
            if not self.structure.done:
                self.infer_structure()
            if c.bc_steps > 0 and not self.bc_curve:  # not warm-started yet (its curve is empty until then)
                self.warm_start()
        remaining = c.steps - done if steps is None else min(int(steps), c.steps - done)
        if remaining > 0:
            if self._callback is None:  # one per trainer: chunks share its per-episode sums
                self._callback = GANCallback(self, progress=False, state=self._callback_state)
                self._callback_state = None
            cb = self._callback
            cb.bar.enabled = c.progress if progress is None else progress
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

    def start_cache_counts(self) -> tuple[int, int, int] | None:
        """The training envs' start caches since this process built them: ``(slots per start mode, starts set
        up, starts restored)``, or None where the env has no cache or it is off (hirl.envs.start_cache)."""
        if not self.venv.has_attr("start_cache_counts"):
            return None
        caches = {c[0]: c[1:] for c in self.venv.env_method("start_cache_counts") if c is not None}
        if not caches:
            return None
        slots = next(iter(caches.values()))[0]
        return slots, sum(c[1] for c in caches.values()), sum(c[2] for c in caches.values())

    # -- checkpoints ---------------------------------------------------------------------------------------
    def to_library(self):
        """The trained policy, frozen, with D, the posterior and metadata: an option library."""
        from hirl.options.library import OptionLibrary

        return OptionLibrary.from_trainer(self)


