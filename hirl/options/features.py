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
        super().__init__(observation_space, int(np.prod(observation_space.shape)))
        self.obs_dim = int(obs_dim)
        self.register_buffer("mean", torch.zeros(self.obs_dim))
        self.register_buffer("std", torch.ones(self.obs_dim))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        x = observations.flatten(1).float()
        s = (x[:, : self.obs_dim] - self.mean) / self.std
        return torch.cat([s, x[:, self.obs_dim :]], dim=1)


@torch.no_grad()
def set_policy_normalizer(policy: BasePolicy, obs: np.ndarray) -> int:
    """Set every :class:`DemoNormalizedExtractor` in ``policy`` to ``obs``'s statistics; returns how many."""
    x = torch.as_tensor(obs, dtype=torch.float32)
    n = 0
    for m in policy.modules():
        if isinstance(m, DemoNormalizedExtractor):
            m.mean.copy_(x.mean(0))
            m.std.copy_(x.std(0).clamp_min(1e-3))
            n += 1
    return n
