"""The actor with one network per option: its batched path without autograd is the per-option modules' own."""

import pytest
import torch
from torch import nn

from hirl.options.policies import OptionMlpExtractor


def _features(batch: int, obs_dim: int, k: int, extra: int = 3) -> torch.Tensor:
    f = torch.randn(batch, obs_dim + k + extra)
    f[:, obs_dim : obs_dim + k] = nn.functional.one_hot(torch.randint(k, (batch,)), k).float()
    return f


@pytest.mark.parametrize(("obs_dim", "k", "hidden"), [(11, 2, [64, 64]), (30, 6, [64, 64]), (19, 4, [128])])
def test_stacked_actors_give_the_per_option_networks_numbers_exactly(obs_dim, k, hidden):
    torch.manual_seed(0)
    m = OptionMlpExtractor(obs_dim + k + 3, obs_dim=obs_dim, num_options=k, pi=hidden, vf=hidden,
                           activation_fn=nn.Tanh)
    opt = torch.optim.Adam(m.parameters(), lr=1e-2)
    for batch in (1, 2, 64, 1024):
        f = _features(batch, obs_dim, k)
        with torch.no_grad():
            fast = m.forward_actor(f)
        slow = m.forward_actor(f)  # with autograd: each option's own module
        assert slow.requires_grad and not fast.requires_grad
        assert torch.equal(fast, slow)
        # after an update the stacked weights follow
        opt.zero_grad()
        slow.pow(2).mean().backward()
        opt.step()
        with torch.no_grad():
            assert not torch.equal(m.forward_actor(f), fast)
            assert torch.equal(m.forward_actor(f), torch.cat(
                [f[:, obs_dim + j : obs_dim + j + 1] * net(f[:, :obs_dim]) for j, net in enumerate(m.actors)], -1))


def test_each_option_block_comes_from_its_own_network_only():
    torch.manual_seed(0)
    m = OptionMlpExtractor(16, obs_dim=11, num_options=2, pi=[8, 8], vf=[8], activation_fn=nn.Tanh)
    f = _features(32, 11, 2, extra=3)
    with torch.no_grad():
        before = m.forward_actor(f)
        m.actors[1][0].weight.add_(1.0)
        after = m.forward_actor(f)
    rows0 = f[:, 11] == 1
    assert torch.equal(after[:, :8], before[:, :8])  # option 0's block untouched
    assert torch.equal(after[rows0, 8:], before[rows0, 8:])  # zero where option 1 is not running
    assert not torch.equal(after[~rows0, 8:], before[~rows0, 8:])
