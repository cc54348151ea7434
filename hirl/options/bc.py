"""The behaviour-cloning term of the generator's loss (``--bc-coef``), a part of :class:`IntentionGAN`.

Each expert pair trains the intention its label (``--segment``), the posterior or the policy assigns it
(see :meth:`BCTerm.bc_batch`); the term joins every gradient step of the actor: folded into PPO's own
minibatch pass by the policy class (:class:`~hirl.options.policies.FoldedBCPolicy`), or a pre-step hook on
SAC's actor optimizer.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy

from hirl.config import DiscoverConfig, DiscoverSettings
from hirl.errors import HirlError, NonFiniteError
from hirl.options.intention import IntentionSpace
from hirl.options.networks import IntentionPosterior
from hirl.options.policies import FoldedBCPolicy


class BCTerm:
    """The BC methods of :class:`~hirl.options.trainer.IntentionGAN` (a mixin: the attributes below are the
    run's, set by its constructor)."""

    config: DiscoverConfig
    settings: DiscoverSettings
    learner: BaseAlgorithm
    space: IntentionSpace
    posterior: IntentionPosterior
    expert_obs: torch.Tensor
    expert_act: torch.Tensor
    expert_act_learner: torch.Tensor
    """The expert actions in the units the learner's distribution is over (see :meth:`learner_actions`)."""
    rng: np.random.Generator
    segment_labels: np.ndarray | None
    bc_grid: torch.Tensor
    _bc_mode: str
    _bc_pending: list[torch.Tensor]
    _codes_cache: tuple[int, torch.Tensor] | None
    _segment_onehot: torch.Tensor | None
    _posterior_version: int

    def learner_actions(self, act: torch.Tensor) -> torch.Tensor:
        """Env actions -> the units the learner's distribution is over (SAC: scaled to [-1, 1] by SB3's own
        ``scale_action``)."""
        if not isinstance(self.learner, SAC):
            return act
        return torch.as_tensor(self.learner.policy.scale_action(act.numpy()), dtype=act.dtype)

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
        s, a = self.expert_obs[ei], self.expert_act_learner[ei]
        if c.lambda_i > 0 and self._bc_mode == "segment":
            return torch.cat([s, self._segment_codes()[ei]], 1), a, 1
        if c.lambda_i > 0 and self._bc_mode == "posterior":
            return torch.cat([s, self.posterior_codes()[ei]], 1), a, 1
        m = len(self.bc_grid)
        return (torch.cat([s.repeat_interleave(m, 0), self.bc_grid.repeat(len(s), 1)], 1),
                a.repeat_interleave(m, 0), m)

    def bc_reduce(self, nll_rows: torch.Tensor, m: int) -> torch.Tensor:
        """The BC loss from the per-row NLLs of :meth:`bc_batch` (hard EM: the best code per pair)."""
        if m == 1:
            return nll_rows.mean()
        nll = nll_rows.reshape(-1, m)
        if self.settings.lambda_i > 0:  # bc_codes="policy"
            return nll.gather(1, nll.detach().argmin(1, keepdim=True)).mean()
        return nll.mean()

    def bc_nll(self) -> torch.Tensor:
        """Behaviour-cloning loss on an expert minibatch (with gradients; see :meth:`bc_batch`).
        PPO: a Gaussian NLL of the mean with the policy's std held fixed (BC must not shrink exploration);
        SAC: the squashed Gaussian's log-likelihood."""
        obs, act, m = self.bc_batch()
        return self.bc_reduce(self.pair_nll(obs, act), m)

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
            return self.posterior_codes().argmax(1).numpy()
        if mode != "policy":
            raise HirlError(f"demo_assignments: unknown codes {mode!r}; use 'posterior' or 'policy'")
        k = self.space.num_intentions
        act = self.expert_act_learner
        best = np.empty(len(act), dtype=np.int64)
        with torch.no_grad():
            for lo in range(0, len(act), 8192):
                s, a = self.expert_obs[lo:lo + 8192], act[lo:lo + 8192]
                nll = torch.stack([self.pair_nll(torch.cat([s, self.bc_grid[c].expand(len(s), -1)], 1), a)
                                   for c in range(k)], 1)
                best[lo:lo + len(s)] = nll.argmin(1).numpy()
        return best

    def _segment_codes(self) -> torch.Tensor:
        """The codes of the demo pairs' labels from ``--segment`` (one-hot, or a continuous intention's anchor
        per group: :meth:`~hirl.options.intention.IntentionSpace.label_codes`; computed once)."""
        if self._segment_onehot is None:
            if self.segment_labels is None:
                raise HirlError("bc_codes 'segment' needs labels of the demos (--segment episodes, switches or gmm)")
            self._segment_onehot = torch.as_tensor(self.space.label_codes(self.segment_labels))
        return self._segment_onehot

    def posterior_codes(self) -> torch.Tensor:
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

    def pair_nll(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """-log pi(a | s) per pair, under the learner's current policy (``obs`` holds the code)."""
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
        :class:`~hirl.options.policies.BCBatches` that draws the expert rows and the weight). SAC: a pre-step hook
        on the actor's optimizer adds bc_weight * grad(BC) after SB3's backward and clips the sum to SB3's norm.
        (Not separate BC steps between updates: the rollouts would then come from a policy the RL update keeps
        pulling away from, and the final policy, without the last BC nudge, would not be the one trained.)
        """
        learner = self.learner  # (DiscoverConfig refuses the BC term with trpo)
        every = self.settings.bc_every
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

        class Term:  # the BCBatches the policy asks at each of PPO's minibatches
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
