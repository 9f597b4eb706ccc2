"""Behaviour learning of Dreamer v1 (SPEC §4), the same for every method.

Imagine H steps with the actor from every (detached) posterior state, score them with the
reward head and the value, and backpropagate the λ-return through the frozen world model.
"""
from __future__ import annotations

import contextlib
from typing import Iterator

import torch
from torch import nn

from dreaming_cli.agent.networks import Actor, ScalarHead, unit_gaussian_nll
from dreaming_cli.agent.rssm import RSSM, State


def lambda_return(
    reward: torch.Tensor, value: torch.Tensor, discount: torch.Tensor, bootstrap: torch.Tensor,
    lambda_: float,
) -> torch.Tensor:
    """Time-major (T, N): R_t = r_t + γ_t·((1−λ)·v_{t+1} + λ·R_{t+1}), with R_T = bootstrap."""
    next_value = torch.cat([value[1:], bootstrap[None]], 0)
    inputs = reward + discount * next_value * (1 - lambda_)
    returns, last = [], bootstrap
    for t in reversed(range(reward.shape[0])):
        last = inputs[t] + discount[t] * lambda_ * last
        returns.append(last)
    return torch.stack(returns[::-1], 0)


@contextlib.contextmanager
def frozen(*modules: nn.Module) -> Iterator[None]:
    """No gradient is computed for (or reaches) these modules' parameters inside the block."""
    params = [p for m in modules for p in m.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class Behavior(nn.Module):
    def __init__(
        self, *, feat_dim: int, action_dim: int, actor_units: int, actor_layers: int,
        value_units: int, value_layers: int, actor_init_std: float, actor_min_std: float,
        actor_mean_scale: float, horizon: int, discount: float, lambda_: float,
    ):
        super().__init__()
        self.actor = Actor(feat_dim, action_dim, units=actor_units, layers=actor_layers,
                           init_std=actor_init_std, min_std=actor_min_std,
                           mean_scale=actor_mean_scale)
        self.value = ScalarHead(feat_dim, units=value_units, layers=value_layers)
        self.horizon, self.discount, self.lambda_ = horizon, discount, lambda_

    def imagine(self, rssm: RSSM, start: State) -> State:
        """H prior steps from `start` (N, ...), actions sampled from the actor -> (H, N, ...)."""
        state, states = start, []
        for _ in range(self.horizon):
            action = self.actor(state.feat.detach()).rsample()
            state = rssm.img_step(state, action)
            states.append(state)
        return State.stack(states, dim=0)

    def actor_loss(
        self, rssm: RSSM, reward_head: nn.Module, start: State
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """−mean discounted λ-return; also the imagined features, returns and their weights."""
        feat = self.imagine(rssm, start).feat
        reward = reward_head(feat)
        value = self.value(feat)
        pcont = torch.full_like(reward, self.discount)
        returns = lambda_return(reward[:-1], value[:-1], pcont[:-1], value[-1], self.lambda_)
        weight = torch.cumprod(torch.cat([torch.ones_like(pcont[:1]), pcont[:-2]], 0), 0)
        return -(weight * returns).mean(), feat, returns, weight

    def value_loss(self, feat: torch.Tensor, returns: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """Regress the value on detached λ-returns over imagined states."""
        pred = self.value(feat[:-1].detach())
        return (weight * unit_gaussian_nll(pred, returns.detach())).mean()
