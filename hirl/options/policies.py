"""An actor with one network per option: pi(a|s,i) = the i-th option's own MLP of s.

With SB3's ``MlpPolicy`` every intention shares the actor's hidden layers and the code only enters as an
input, so what an option does where its demos never go is an extrapolation of the *other* options' data:
on the gripper-pusher, the push option, run from the table (never in its demos or its rollouts), opened
the hand as the grasp option does there, and grasped the block. With a network
per option, each option's actor is fitted on its own pairs only (the BC codes and the rollouts of the
state-dependent prior) and carries nothing of the others'.

:class:`OptionActorCriticPolicy` is an :class:`~stable_baselines3.common.policies.ActorCriticPolicy` whose
``_build_mlp_extractor`` (SB3's extension point) builds :class:`OptionMlpExtractor`: K actor MLPs on the env
part of the features, combined by the one-hot code (the latent is the K blocks side by side, the running
option's filled, the others 0, so the action layer's weights are per option too); the critic is one MLP
on state and code, as before.

Both policy classes carry hirl's folded behaviour-cloning term (:class:`FoldedBCPolicy`): given a
:class:`BCBatches`, their ``evaluate_actions`` (which PPO calls in ``train()`` only) runs the actor once on the
rollout minibatch and a batch of expert rows together and joins the BC loss to PPO's, so SB3's single
backward, gradient clip and optimizer step cover both. Without one they are SB3's classes unchanged.

:func:`policy_kwargs_of` gives a run's policy kwargs as JSON (an option library records them) and
:func:`sb3_policy_kwargs` / :func:`policy_class_of` turn them back into what SB3 takes.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import torch
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from hirl.config import DiscoverSettings
from hirl.errors import HirlError
from hirl.options.features import DemoNormalizedExtractor
from hirl.options.intention import IntentionSpace

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))  # as torch.distributions.Normal.log_prob writes it


class BCBatches(Protocol):
    """What a :class:`FoldedBCPolicy` asks at each minibatch of PPO's update."""

    def draw(self) -> tuple[torch.Tensor, torch.Tensor, int, float] | None:
        """Expert rows for this minibatch: (policy observations, actions, rows per expert pair, weight); None:
        no BC term in this minibatch."""
        ...

    def loss(self, per_row: torch.Tensor, rows_per_pair: int) -> torch.Tensor:
        """The BC loss (a scalar) from the per-row negative log-likelihoods; it may record it."""
        ...


class _JoinLoss(torch.autograd.Function):
    """``y = x`` in the forward pass; in the backward pass ``x`` gets ``y``'s gradient and the scalar
    ``extra`` gets 1: as if ``extra`` were added to whatever loss ``y`` enters."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, extra: torch.Tensor) -> torch.Tensor:
        return x.view_as(x)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return grad, torch.ones((), dtype=grad.dtype)


class FoldedBCPolicy(ActorCriticPolicy):
    """SB3's actor-critic policy, plus an optional BC term folded into ``evaluate_actions`` (see the module
    docstring). The BC loss joins PPO's through the value output (an identity whose backward also sends
    gradient 1 into the BC loss): one forward and backward per minibatch, not a separate BC pass."""

    bc_term: BCBatches | None = None

    def forward(self, obs: torch.Tensor, deterministic: bool = False
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """SB3's forward pass (actions, values, log-probabilities). Without autograd and with a diagonal
        Gaussian (the rollouts' case) it runs as plain tensor operations, without the distribution objects
        (their argument checks and bookkeeping were half the call): the same operations in the same order as
        ``torch.distributions.Normal``'s ``rsample`` and ``log_prob``, so the same numbers and the same draws
        from torch's generator (tested against SB3's path)."""
        if (torch.is_grad_enabled() or self.use_sde or not self.share_features_extractor
                or not isinstance(self.action_dist, DiagGaussianDistribution) or not isinstance(obs, torch.Tensor)):
            return super().forward(obs, deterministic)
        features = self.extract_features(obs)
        assert isinstance(features, torch.Tensor)
        latent_pi, latent_vf = self.mlp_extractor(features)
        values = self.value_net(latent_vf)
        mean = self.action_net(latent_pi)
        scale = torch.ones_like(mean) * self.log_std.exp()  # DiagGaussianDistribution.proba_distribution
        if deterministic:
            actions = mean
        else:  # Normal.rsample: loc + eps * scale, eps from empty(...).normal_()
            actions = mean + torch.empty(mean.shape, dtype=mean.dtype).normal_() * scale
        # Normal.log_prob, then the sum over the action's dimensions (SB3's sum_independent_dims)
        log_prob = (-((actions - mean) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI).sum(dim=1)
        return actions.reshape((-1, *self.action_space.shape)), values, log_prob  # type: ignore[misc]

    def evaluate_actions(self, obs: torch.Tensor | dict[str, torch.Tensor], actions: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        drawn = self.bc_term.draw() if self.bc_term is not None else None
        if drawn is None:
            return super().evaluate_actions(obs, actions)
        assert isinstance(obs, torch.Tensor)  # (hirl's observations are flat)
        assert self.bc_term is not None and not self.use_sde and self.share_features_extractor
        e_obs, e_act, rows_per_pair, weight = drawn
        n = len(obs)
        # SB3's evaluate_actions on the rollout rows and the expert rows at once (one pass of each net)
        features = self.extract_features(torch.cat([obs, e_obs]))
        assert isinstance(features, torch.Tensor)  # (a shared features extractor)
        latent_pi = self.mlp_extractor.forward_actor(features)
        latent_vf = self.mlp_extractor.forward_critic(features[:n])  # the critic on the rollout rows only
        dist = self._get_action_dist_from_latent(latent_pi)
        normal = dist.distribution
        assert isinstance(normal, torch.distributions.Normal)
        log_prob = dist.log_prob(torch.cat([actions, e_act]))[:n]
        entropy = dist.entropy()
        z = (e_act - normal.mean[n:]) / normal.stddev[n:].detach()
        nll = self.bc_term.loss(0.5 * z.pow(2).sum(-1), rows_per_pair)
        values = _JoinLoss.apply(self.value_net(latent_vf), weight * nll)
        return values, log_prob, None if entropy is None else entropy[:n]


class OptionMlpExtractor(nn.Module):
    """K actor MLPs over ``features[:, :obs_dim]`` selected by ``features[:, obs_dim:obs_dim + K]``; one critic.

    Without autograd (collecting rollouts, evaluating) the K actors run as one batched matrix product per layer
    over weights stacked once per parameter update (cached by the parameters' version counters): the same
    products, the same numbers, in three tensor operations per layer instead of K module calls. With autograd
    (PPO's update) each actor runs as its own module, as it was built.
    """

    def __init__(self, feature_dim: int, *, obs_dim: int, num_options: int, pi: list[int], vf: list[int],
                 activation_fn: type[nn.Module]):
        super().__init__()
        if feature_dim < obs_dim + num_options:
            raise ValueError(f"features of {feature_dim} numbers cannot hold a state of {obs_dim} and {num_options} "
                             "option codes")
        self.obs_dim, self.num_options = int(obs_dim), int(num_options)

        def mlp(inp: int, sizes: list[int]) -> nn.Sequential:
            layers: list[nn.Module] = []
            for h in sizes:
                layers += [nn.Linear(inp, h), activation_fn()]
                inp = h
            return nn.Sequential(*layers)

        self.actors = nn.ModuleList([mlp(obs_dim, pi) for _ in range(num_options)])
        self.critic = mlp(feature_dim, vf)
        last_pi = pi[-1] if pi else obs_dim
        self.latent_dim_pi = last_pi * num_options
        self.latent_dim_vf = vf[-1] if vf else feature_dim
        self._actor_params = [p for net in self.actors for p in net.parameters()]
        nets: list[nn.Sequential] = list(self.actors)  # type: ignore[arg-type]
        # per hidden layer: the K options' linear maps and the activation after them
        self._layers: list[tuple[list[nn.Linear], nn.Module]] = [
            ([net[2 * j] for net in nets], nets[0][2 * j + 1]) for j in range(len(pi))]  # type: ignore[misc]
        self._stacked: tuple[list[int], list[tuple[torch.Tensor, torch.Tensor, nn.Module]]] | None = None

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def _stacks(self) -> list[tuple[torch.Tensor, torch.Tensor, nn.Module]]:
        """Per layer: the K weights stacked and transposed (a view), the K biases, the activation."""
        versions = [p._version for p in self._actor_params]
        if self._stacked is None or self._stacked[0] != versions:
            layers = []
            for lin, act in self._layers:
                w = torch.stack([m.weight.detach() for m in lin])  # (K, out, in)
                b = torch.stack([m.bias.detach() for m in lin]).unsqueeze(1)  # (K, 1, out)
                layers.append((w.transpose(1, 2), b, act))
            self._stacked = (versions, layers)
        return self._stacked[1]

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        s = features[..., : self.obs_dim]
        code = features[..., self.obs_dim : self.obs_dim + self.num_options]
        if torch.is_grad_enabled() or s.dim() != 2 or not self._layers:
            blocks = [code[..., k : k + 1] * net(s) for k, net in enumerate(self.actors)]
            return torch.cat(blocks, dim=-1)
        x = s.expand(self.num_options, *s.shape)
        for w_t, b, act in self._stacks():
            x = act(torch.baddbmm(b, x, w_t))
        return (code.T.unsqueeze(-1) * x).transpose(0, 1).reshape(len(s), -1)

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        return self.critic(features)


class OptionActorCriticPolicy(FoldedBCPolicy):
    """SB3's actor-critic policy with one actor network per option (see the module docstring)."""

    def __init__(self, *args: Any, option_obs_dim: int, num_options: int, **kwargs: Any):
        self.option_obs_dim, self.num_options = int(option_obs_dim), int(num_options)
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        arch = self.net_arch
        pi, vf = (list(arch.get("pi", [])), list(arch.get("vf", []))) if isinstance(arch, dict) else (
            list(arch), list(arch))
        self.mlp_extractor = OptionMlpExtractor(  # type: ignore[assignment]
            self.features_dim, obs_dim=self.option_obs_dim, num_options=self.num_options, pi=pi, vf=vf,
            activation_fn=self.activation_fn)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(option_obs_dim=self.option_obs_dim, num_options=self.num_options)
        return data


def policy_kwargs_of(config: DiscoverSettings, obs_dim: int | None = None,
                     space: IntentionSpace | None = None) -> dict[str, Any]:
    """JSON-able policy kwargs (the library rebuilds the policy from these; see :func:`sb3_policy_kwargs`);
    ``space``: the run's intentions (default: K of ``config``)."""
    arch = list(config.policy_hidden)
    kw: dict[str, Any] = {"net_arch": arch} if config.generator == "sac" else {
        "net_arch": {"pi": arch, "vf": arch}, "log_std_init": config.log_std_init}
    if config.normalize_obs and obs_dim is not None:
        kw["features_extractor"] = {"name": "DemoNormalizedExtractor", "obs_dim": int(obs_dim)}
    if config.separate_networks and obs_dim is not None:
        k = space.num_intentions if space is not None else config.intentions
        kw["option_networks"] = {"obs_dim": int(obs_dim), "num_options": int(k)}
    return kw


def policy_class_of(kw: dict[str, Any]) -> Any:
    """The SB3 actor-critic policy class for JSON-able policy kwargs (one actor per option, or SB3's MLP)."""
    return OptionActorCriticPolicy if "option_networks" in kw else FoldedBCPolicy


def sb3_policy_kwargs(kw: dict[str, Any]) -> dict[str, Any]:
    """JSON-able policy kwargs -> what SB3 takes (classes instead of names)."""
    out = dict(kw)
    fe = out.pop("features_extractor", None)
    if fe is not None:
        if fe.get("name") != "DemoNormalizedExtractor":
            raise HirlError(f"unknown features extractor {fe!r}")
        out["features_extractor_class"] = DemoNormalizedExtractor
        out["features_extractor_kwargs"] = {"obs_dim": int(fe["obs_dim"])}
    on = out.pop("option_networks", None)
    if on is not None:
        out["option_obs_dim"], out["num_options"] = int(on["obs_dim"]), int(on["num_options"])
    return out
