"""Unsupervised behaviour-cloning warm start of the intention-conditioned policy.

Before the adversarial game, fit pi(a | s, i) to the *unlabelled* expert pairs as a mixture over the
intentions: maximise  log (1/K) sum_i pi(a | s, i)  (EM in gradient form: each pair pulls hardest on the
intention that already explains it best). Nothing tells it the skills; it groups pairs by how their
actions depend on the state.

The intention-aware part is gated by lambda_I, like the GAN's intention cost: with lambda_I = 0 the
objective is  (1/K) sum_i log pi(a | s, i)  -- plain behaviour cloning of the whole mixture for every
intention -- so the GAIL baseline gets the same warm start minus the latent structure.

``gmm_segments`` is the alternative front end (``--segment gmm``): a Gaussian mixture over the
standardised (s, a) pairs assigns each pair a component first, and the warm start clones every pair
into its component's intention (``labels=``) instead of letting the mixture likelihood decide. An MLP
per intention can fit *all* the pairs when the skills live in different parts of the state space (the
gripper-pusher's grasp and push), so the mixture likelihood has no reason to split them by skill; a
Gaussian component per intention has.

Where the demo pairs are labelled (``--segment``: the E-step of :mod:`hirl.options.segmentation`, or the
Gaussian mixture below), the warm start clones each pair into its label's intention.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.sac.policies import SACPolicy

from hirl.options.intention import IntentionSpace
from hirl.options.networks import draw_rows, noisy

LogProbFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def policy_log_prob(policy: BasePolicy) -> LogProbFn:
    """log pi(a | obs) for an SB3 Gaussian (PPO/TRPO) or squashed-Gaussian (SAC) policy, with gradients."""
    if isinstance(policy, ActorCriticPolicy):
        def lp(obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
            dist = policy.get_distribution(obs)
            return dist.log_prob(act)
        return lp
    if isinstance(policy, SACPolicy):
        actor = policy.actor

        def lp_sac(obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
            mean, log_std, kwargs = actor.get_action_dist_params(obs)
            dist = actor.action_dist.proba_distribution(mean, log_std, **kwargs)
            a = act.clamp(-0.999, 0.999)
            return dist.log_prob(a, torch.atanh(a))  # type: ignore[call-arg]
        return lp_sac
    raise TypeError(f"no BC warm start for policy {type(policy).__name__}")


def _codes(space: IntentionSpace, n_samples: int) -> torch.Tensor:
    pts = space.evaluation_points(per_dim=n_samples)
    return torch.as_tensor(np.stack(pts), dtype=torch.float32)


def mixture_log_probs(log_prob: LogProbFn, obs: torch.Tensor, act: torch.Tensor, codes: torch.Tensor) -> torch.Tensor:
    """(N, M) log pi(a_n | s_n, code_m) for every code."""
    n, m = len(obs), len(codes)
    big_obs = torch.cat([obs.repeat_interleave(m, 0), codes.repeat(n, 1)], dim=1)
    return log_prob(big_obs, act.repeat_interleave(m, 0)).reshape(n, m)


def bc_loss(log_prob: LogProbFn, obs: torch.Tensor, act: torch.Tensor, codes: torch.Tensor,
            mixture: bool) -> torch.Tensor:
    """Negative mixture log-likelihood (mixture=True) or mean per-intention BC loss (mixture=False)."""
    lp = mixture_log_probs(log_prob, obs, act, codes)
    if mixture:
        return -(torch.logsumexp(lp, dim=1) - math.log(len(codes))).mean()
    return -lp.mean()


def gmm_segments(obs: np.ndarray, act: np.ndarray, k: int, seed: int, n_init: int = 3) -> np.ndarray:
    """(N,) component index in 0..k-1 of each pair under a full-covariance Gaussian mixture fitted to the
    standardised (s, a) pairs (sklearn, ``n_init`` restarts, best likelihood kept)."""
    from sklearn.mixture import GaussianMixture

    z = np.concatenate([obs, act], axis=1).astype(np.float64)
    z = (z - z.mean(0)) / (z.std(0) + 1e-6)
    gmm = GaussianMixture(k, covariance_type="full", reg_covar=1e-3, n_init=n_init, random_state=seed)
    return gmm.fit_predict(z).astype(np.int64)


def warm_start(policy: BasePolicy, optimizer: torch.optim.Optimizer, obs: np.ndarray, act: np.ndarray,
               space: IntentionSpace, *, mixture: bool, steps: int, batch: int, rng: np.random.Generator,
               n_codes: int = 8, labels: np.ndarray | None = None, rows: torch.Tensor | None = None,
               obs_noise: torch.Tensor | None = None) -> list[float]:
    """Fit the policy's actor to the expert pairs; returns the loss curve (one value per 50 steps).

    ``labels``: clone each pair into the code of its label (``space.label_codes``: a category, or a continuous
    intention's anchor for its group) instead of the mixture / plain BC objective. ``rows``: the pairs to draw
    from (default: all). ``obs_noise``: the std of Gaussian noise on the drawn states, per dimension
    (:func:`~hirl.options.networks.obs_noise_scale`; None: none).
    """
    log_prob = policy_log_prob(policy)
    codes = _codes(space, n_codes)
    obs_t, act_t = torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(act, dtype=torch.float32)
    onehot = None
    if labels is not None:
        onehot = torch.as_tensor(space.label_codes(labels))
    curve: list[float] = []
    policy.set_training_mode(True)
    n = len(obs_t) if rows is None else len(rows)
    for step in range(steps):
        idx = draw_rows(rng, len(obs_t), min(batch, n), rows)
        s = noisy(obs_t[idx], obs_noise, rng)
        if onehot is not None:
            loss = -log_prob(torch.cat([s, onehot[idx]], 1), act_t[idx]).mean()
        else:
            loss = bc_loss(log_prob, s, act_t[idx], codes, mixture)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % 50 == 0:
            curve.append(float(loss.detach()))
    policy.set_training_mode(False)
    return curve
