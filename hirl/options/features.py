"""The policy's input layer: the env part of ``[s, code(i)]`` normalised with fixed demo statistics.

SB3's VecNormalize would also rescale the intention code and hand D running statistics; a fixed affine
layer from the expert pairs keeps the code as it is, makes runs deterministic and travels inside the
policy's ``state_dict`` (so an option library needs nothing else to act).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor


class DemoNormalizedExtractor(BaseFeaturesExtractor):
    """``[(s - mean) / std, code]`` with ``mean``/``std`` buffers set by :func:`set_policy_normalizer`."""

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, observation_space: gym.spaces.Box, obs_dim: int):
        dim = int(np.prod(observation_space.shape))
        super().__init__(observation_space, dim)
        self.obs_dim = int(obs_dim)
        # full-width buffers (0 and 1 over the code) so the forward pass is one fused affine map
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return (observations - self.mean) / self.std

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # type: ignore[no-untyped-def]
        # libraries written before the buffers spanned the code hold obs_dim-long stats: pad them
        for name, fill in (("mean", 0.0), ("std", 1.0)):
            key = prefix + name
            if key in state_dict and state_dict[key].shape[0] == self.obs_dim < self.features_dim:
                pad = torch.full((self.features_dim - self.obs_dim,), fill, dtype=state_dict[key].dtype)
                state_dict[key] = torch.cat([state_dict[key], pad])
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


def median_std_floor(std: np.ndarray | torch.Tensor, factor: float) -> float:
    """``factor`` times the median of the stds ``std`` over 1e-3 (the dimensions the demos vary; of an even number,
    the lower of the middle two, as ``torch.median``); 0.0 where ``factor`` is 0 or no dimension varies.

    The floor ``--obs-std-floor`` puts under each dimension's std wherever hirl standardises the demo states: a
    dimension that varies little from episode to episode (a target's position) is then scaled no more than the
    typical one, instead of being blown up to unit variance, where it would tell the demo episodes apart by
    itself."""
    if factor <= 0:
        return 0.0
    s = np.asarray(std, dtype=np.float64)
    varying = s[s > 1e-3]
    return float(factor * np.sort(varying)[(len(varying) - 1) // 2]) if len(varying) else 0.0


def demo_std(x: torch.Tensor, floor: float = 0.0) -> torch.Tensor:
    """Each dimension's std over the demo rows ``x``, floored at 1e-3 (a dimension the demos hold constant) and at
    :func:`median_std_floor` with ``floor``."""
    std = x.std(0)
    return std.clamp_min(max(1e-3, median_std_floor(std, floor)))


@torch.no_grad()
def set_policy_normalizer(policy: BasePolicy, obs: np.ndarray, floor: float = 0.0) -> int:
    """Set every :class:`DemoNormalizedExtractor` in ``policy`` to ``obs``'s statistics (the stds floored as
    :func:`demo_std` floors them with ``floor``); returns how many."""
    x = torch.as_tensor(obs, dtype=torch.float32)
    n = 0
    for m in policy.modules():
        if isinstance(m, DemoNormalizedExtractor):
            m.mean[: m.obs_dim] = x.mean(0)
            m.std[: m.obs_dim] = demo_std(x, floor)
            n += 1
    return n
