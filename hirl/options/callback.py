"""The SB3 callback that runs the GAN inside the learner's loop: D and the posterior trained on each
rollout (on-policy) or every ``disc_every`` steps (off-policy), rewards relabelled, the paper's two
instability signs logged (discriminator accuracy, posterior loss), the per-intention ground-truth returns
read from the envs' score channel for the figures (scoring only, :mod:`hirl.options.imitation`), progress
shown and atomic checkpoints written."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

from hirl.config import DiscoverConfig
from hirl.errors import NonFiniteError
from hirl.options.imitation import PureImitationError
from hirl.options.reward import RelabelingReplayBuffer
from hirl.progress import StepBar


class GANSteps(Protocol):
    """What the callback asks of the run it hooks into SB3 (:class:`~hirl.options.trainer.IntentionGAN`): the
    adversarial update, the rewards, the logs, the checkpoint and the stop. It reads nothing else of it."""

    @property
    def config(self) -> DiscoverConfig:
        """The run's settings and options (frozen)."""

    @property
    def uses_prior(self) -> bool:
        """Whether the rollouts draw their intentions from g(i|s) (an explore share of them does not)."""

    def update_networks(self, policy_obs: np.ndarray, actions: np.ndarray, step: int) -> dict[str, float]:
        """Train D and p(i|s,a) on a batch of the policy's pairs; their stats."""

    def relabel(self, buffer: RolloutBuffer, last_values: torch.Tensor, dones: np.ndarray,
                off_prior: np.ndarray | None) -> None:
        """Write the learned reward into a full rollout buffer (returns and advantages recomputed)."""

    def reward_stats(self) -> dict[str, float]:
        """The learned reward's terms, at its last computation."""

    def recent_pairs(self, buffer: RelabelingReplayBuffer) -> tuple[np.ndarray, np.ndarray]:
        """Off-policy: the policy's recent pairs D and the posterior train on (actions as SB3 stores them)."""

    def bc_stats(self) -> dict[str, float]:
        """The BC term's loss since the last call, and its weight (empty when it is off)."""

    def policy_code(self, policy_obs: np.ndarray) -> np.ndarray:
        """The intention code part of a policy input."""

    def record(self, step: int, stats: dict[str, float]) -> None:
        """Keep an update's stats in the run's history."""

    def record_episode(self, step: int, code: np.ndarray, returns: np.ndarray, success: np.ndarray) -> None:
        """Scoring only: keep a finished episode's intention code and true returns and success (for figures)."""

    def recent_success(self) -> float | None:
        """Scoring only: the share of the last 20 finished episodes that passed any skill's test (None: none)."""

    def stop_due(self, step: int) -> bool:
        """Whether a stop was requested before the budget's end; the run notes ``step`` as where it stopped."""

    def save_checkpoint(self) -> Any:
        """Write the run's checkpoint (atomically)."""


class GANCallback(BaseCallback):
    """Hooks D/posterior training, reward relabelling, monitoring, progress and checkpoints into SB3."""

    def __init__(self, gan: GANSteps, *, progress: bool, state: dict[str, Any] | None = None):
        """``state``: a checkpoint's (:class:`~hirl.options.run_checkpoint.RunState`'s ``callback``), whose
        episodes under way the envs have replayed: when D last trained."""
        super().__init__()
        self.gan = gan
        c = gan.config
        self.bar = StepBar(enabled=progress, desc=f"discover {c.generator} λ_I={c.lambda_i:g}",
                           position=c.progress_position)
        self.last_ckpt = 0
        self.last_disc: int | None = None  # set at the first start (off-policy: D trains every disc_every steps)
        if state is not None:
            self.last_disc = int(state["last_disc"]) if int(state["last_disc"]) >= 0 else None
        self.off_prior: np.ndarray | None = None  # (n_steps, n_envs): rollout steps run outside g's choice
        self._on_policy = False
        self.halted = False
        """A stop was requested: the checkpoint was written at a rollout start and SB3's loop ends."""

    def _on_training_start(self) -> None:
        c = self.gan.config
        self.last_ckpt = self.model.num_timesteps
        if self.last_disc is None:
            self.last_disc = self.model.num_timesteps
        self.bar.open(c.steps, self.model.num_timesteps)

    def close_bar(self) -> None:
        self.bar.close()

    def _init_callback(self) -> None:
        self._on_policy = isinstance(self.model, OnPolicyAlgorithm)

    def _on_step(self) -> bool:
        gan = self.gan
        infos = self.locals["infos"]
        dones = self.locals["dones"]
        paid = self.locals.get("rewards")
        if paid is not None and np.any(np.asarray(paid) != 0):
            raise PureImitationError(
                f"the training envs paid the learner a reward ({np.asarray(paid).tolist()}) at env step "
                f"{self.model.num_timesteps}: discovery learns from the learned reward only; build its envs with "
                "hirl.options.imitation.imitation_env")
        if dones.any():
            self._score_episodes(np.flatnonzero(dones))
        if self._on_policy and gan.uses_prior and gan.config.explore > 0:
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
            assert self.last_disc is not None  # set at the training start
            if step >= gan.config.learning_starts and step - self.last_disc >= gan.config.disc_every:
                self.last_disc = step
                obs, act = gan.recent_pairs(rb)
                # the buffer holds SB3's scaled actions; D and the posterior see env actions
                stats = gan.update_networks(obs, self.model.policy.unscale_action(act), step)
                stats.update(gan.bc_stats())
                self._log(stats)
        self.bar.advance_to(self.model.num_timesteps)
        return not self.halted

    def _score_episodes(self, ended: np.ndarray) -> None:
        """Scoring only: the ground truth of the episodes that just ended, read from the envs' score channel
        (:meth:`~hirl.options.imitation.ImitationGate.finished_episode`) into the run's history, for the figures
        and the tensorboard's ``score/`` (nothing that trains reads the history)."""
        gan = self.gan
        scores = self.training_env.env_method("finished_episode", indices=[int(e) for e in ended])
        obs_before = self.model._last_obs
        assert isinstance(obs_before, np.ndarray)
        for e, score in zip(ended, scores, strict=True):
            if score is None or score.returns is None or score.success is None:
                continue  # an env without ground truth: nothing to score
            gan.record_episode(int(self.model.num_timesteps), gan.policy_code(obs_before[e]), score.returns,
                               score.success)

    def _on_rollout_start(self) -> None:
        gan = self.gan
        self._check_generator()
        if gan.stop_due(int(self.model.num_timesteps)):
            self.halted = True  # _on_step ends the loop before this rollout's first transition is kept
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
            mask = off if gan.uses_prior and off is not None and off.any() else None
            gan.relabel(buf, self.locals["values"], self.locals["dones"], mask)
            if self.off_prior is not None:
                self.off_prior[:] = 0.0
        except NonFiniteError as exc:
            raise NonFiniteError(f"{exc} for the rollout that ended at env step {self.model.num_timesteps}") from None
        stats.update(gan.reward_stats())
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
        stats = {**stats, **gan.reward_stats()}
        for k, v in stats.items():
            self.logger.record(k, v)
        recent = gan.recent_success()
        if recent is not None:
            self.logger.record("score/any_skill_success", recent)
        gan.record(self.model.num_timesteps, stats)
        post = {"D_acc": f"{stats.get('disc/accuracy', float('nan')):.2f}",
                "post_loss": f"{stats.get('posterior/loss', float('nan')):.2f}"}
        if "posterior/accuracy" in stats:
            post["post_acc"] = f"{stats['posterior/accuracy']:.2f}"
        self.bar.advance_to(self.model.num_timesteps, **post)
