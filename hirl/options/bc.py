"""The behaviour-cloning term of the generator's loss (``--bc-coef``), an object the trainer holds.

Each expert pair trains the intention its label (``--segment``), the posterior or the policy assigns it
(see :meth:`BCTerm.batch`); the term joins every gradient step of the actor: folded into PPO's own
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

from hirl.config import DiscoverConfig
from hirl.errors import HirlError, NonFiniteError
from hirl.options.intention import IntentionSpace
from hirl.options.networks import IntentionPosterior, draw_rows, noisy, obs_noise_scale
from hirl.options.policies import FoldedBCPolicy
from hirl.options.structure import DemoStructure


class BCTerm:
    """The BC term of one run: the expert pairs (obs, and actions in the learner's units), the code each pair
    trains, the loss, and its hook into the learner (:meth:`install`). It reads the run's posterior (for the
    codes it assigns) and the demos' structure (their labels' codes), and draws its minibatches from the run's
    ``rng``."""

    def __init__(self, config: DiscoverConfig, learner: BaseAlgorithm, space: IntentionSpace,
                 posterior: IntentionPosterior, structure: DemoStructure, expert_obs: torch.Tensor,
                 expert_act: torch.Tensor, rng: np.random.Generator):
        self.config = config
        self.learner, self.space, self.posterior, self.structure, self.rng = learner, space, posterior, structure, rng
        self.expert_obs, self.expert_act = expert_obs, expert_act
        self.expert_act_learner = self.learner_actions(expert_act)
        """The expert actions in the units the learner's distribution is over (fixed: computed once)."""
        self.grid = torch.as_tensor(np.stack(space.evaluation_points(per_dim=5)), dtype=torch.float32)
        """lambda_I = 0: every intention code clones every pair (categories, or 5 values per continuous dim)."""
        self.mode = config.bc_codes or ("segment" if config.segment_mode in ("episodes", "switches") else
                                        "posterior" if space.categorical else "policy")
        """Which code each expert pair trains: ``segment`` (its label), ``posterior`` or ``policy``."""
        self._pending: list[torch.Tensor] = []  # BC losses since the last stats() (checked there)
        self._codes_cache: tuple[tuple[int, ...], torch.Tensor] | None = None
        self._calls = 0  # the actor's gradient steps so far (the term joins one in bc_every)
        self.obs_noise = obs_noise_scale(expert_obs, config.bc_obs_noise, config.obs_std_floor)
        """Per state dimension, the std of the noise on the BC pairs' states (--bc-obs-noise; None: off)."""

    def learner_actions(self, act: torch.Tensor) -> torch.Tensor:
        """Env actions -> the units the learner's distribution is over (SAC: scaled to [-1, 1] by SB3's own
        ``scale_action``)."""
        if not isinstance(self.learner, SAC):
            return act
        return torch.as_tensor(self.learner.policy.scale_action(act.numpy()), dtype=act.dtype)

    def weight(self, step: int) -> float:
        c = self.config
        frac = min(1.0, step / max(1, c.steps))
        end = c.bc_coef if c.bc_coef_end is None else c.bc_coef_end
        return c.bc_coef + frac * (end - c.bc_coef)

    def batch(self) -> tuple[torch.Tensor, torch.Tensor, int]:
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
        segment = c.lambda_i > 0 and self.mode == "segment"
        # --doubtful skip: the pairs of the episodes whose label is in doubt are left out of a segment code's draws
        ei = draw_rows(self.rng, len(self.expert_obs), c.bc_batch, self.structure.bc_rows if segment else None)
        s, a = noisy(self.expert_obs[ei], self.obs_noise, self.rng), self.expert_act_learner[ei]
        if segment:
            return torch.cat([s, self.structure.codes()[ei]], 1), a, 1
        if c.lambda_i > 0 and self.mode == "posterior":
            return torch.cat([s, self.posterior_codes()[ei]], 1), a, 1
        m = len(self.grid)
        return (torch.cat([s.repeat_interleave(m, 0), self.grid.repeat(len(s), 1)], 1),
                a.repeat_interleave(m, 0), m)

    def reduce(self, nll_rows: torch.Tensor, m: int) -> torch.Tensor:
        """The BC loss from the per-row NLLs of :meth:`batch` (hard EM: the best code per pair)."""
        if m == 1:
            return nll_rows.mean()
        nll = nll_rows.reshape(-1, m)
        if self.config.lambda_i > 0:  # bc_codes="policy"
            return nll.gather(1, nll.detach().argmin(1, keepdim=True)).mean()
        return nll.mean()

    def nll(self) -> torch.Tensor:
        """Behaviour-cloning loss on an expert minibatch (with gradients; see :meth:`batch`).
        PPO: a Gaussian NLL of the mean with the policy's std held fixed (BC must not shrink exploration);
        SAC: the squashed Gaussian's log-likelihood."""
        obs, act, m = self.batch()
        return self.reduce(self.pair_nll(obs, act), m)

    def demo_assignments(self, codes: str | None = None) -> np.ndarray:
        """The intention each expert pair's BC term trains now (categorical spaces), under ``codes``
        (default: :attr:`mode`): ``"posterior"`` argmax p(i|s,a); ``"policy"`` the intention whose
        policy gives the pair's action the lowest NLL (the hard-EM choice of :meth:`reduce`). A diagnostic:
        compare it with the demos' hidden labels to see whether BC pulls the intentions apart."""
        if not self.space.categorical:
            raise HirlError("demo_assignments: only for categorical intentions")
        mode = codes or self.mode
        if mode == "segment":
            return self.structure.codes().argmax(1).numpy()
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
                nll = torch.stack([self.pair_nll(torch.cat([s, self.grid[c].expand(len(s), -1)], 1), a)
                                   for c in range(k)], 1)
                best[lo:lo + len(s)] = nll.argmin(1).numpy()
        return best

    def posterior_codes(self) -> torch.Tensor:
        """The posterior's code for every expert pair (one-hot argmax, or the mean for continuous codes),
        computed again whenever its weights changed (an optimizer step, a load: each bumps the parameters' version
        counters), so no caller has to say so."""
        key = tuple(p._version for p in self.posterior.parameters())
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

    def install(self) -> None:
        """Add the BC term to every gradient step of the generator's actor (one loss: RL + bc_coef * BC).

        PPO: folded into PPO's own minibatch pass by the policy class (:class:`FoldedBCPolicy`), which holds this
        term as its :class:`~hirl.options.policies.BCBatches` (:meth:`draw`, :meth:`loss`). SAC: a pre-step hook
        on the actor's optimizer adds weight * grad(BC) after SB3's backward and clips the sum to SB3's norm.
        (Not separate BC steps between updates: the rollouts would then come from a policy the RL update keeps
        pulling away from, and the final policy, without the last BC nudge, would not be the one trained.)
        """
        learner = self.learner  # (DiscoverConfig refuses the BC term with trpo)
        if isinstance(learner, SAC):
            opt, params = learner.actor.optimizer, list(learner.actor.parameters())
            max_norm = getattr(learner, "max_grad_norm", None)

            def hook(optimizer: torch.optim.Optimizer, args: Any, kwargs: Any) -> None:
                weight = self._weight_now()
                if weight <= 0:
                    return
                with torch.enable_grad():
                    nll = self.nll()
                    (weight * nll).backward()
                self._pending.append(nll.detach())
                if max_norm is not None:
                    torch.nn.utils.clip_grad_norm_(params, max_norm)

            opt.register_step_pre_hook(hook)
            return
        policy = learner.policy
        assert isinstance(policy, FoldedBCPolicy)
        policy.bc_term = self

    def _weight_now(self) -> float:
        """The weight of the term at this gradient step: on one step in ``bc_every``, scaled by ``bc_every``."""
        self._calls += 1
        every = self.config.bc_every
        return 0.0 if self._calls % every else every * self.weight(self.learner.num_timesteps)

    def draw(self) -> tuple[torch.Tensor, torch.Tensor, int, float] | None:
        """PPO's minibatch asks: the expert rows, their actions, the codes per pair and the weight (None: not
        this step)."""
        weight = self._weight_now()
        if weight <= 0:
            return None
        e_obs, e_act, m = self.batch()
        return e_obs, e_act, m, weight

    def loss(self, per_row: torch.Tensor, rows_per_pair: int) -> torch.Tensor:
        """The BC loss of the rows :meth:`draw` gave, from their per-row NLLs under the policy."""
        nll = self.reduce(per_row, rows_per_pair)
        self._pending.append(nll.detach())
        return nll

    def stats(self) -> dict[str, float]:
        """Mean BC loss since the last call, and the current weight (empty when BC is off); the losses are
        checked for NaN/inf here, once per update, not at every gradient step."""
        if not self._pending:
            return {}
        pending = torch.stack(self._pending)
        self._pending.clear()
        if not torch.isfinite(pending).all():
            raise NonFiniteError(f"behaviour-cloning loss is {float(pending[~torch.isfinite(pending)][0])} "
                                 f"in the update before env step {self.learner.num_timesteps}")
        return {"bc/nll": float(pending.mean()), "bc/weight": self.weight(self.learner.num_timesteps)}
