"""Behaviour learning of Dreamer v1 (docs/method.md §4), the same for every method.

Imagine H steps with the actor from every (detached) posterior state, score them with the
reward head and the value, and backpropagate the λ-return through the frozen world model.

Two deviations from Dreamer v1 (docs/method.md §8.11), each off unless asked for
(`behavior.actor_entropy`, `behavior.return_norm`): an entropy bonus on the squashed action
distribution (DreamerV2/V3, SAC's estimator, tanh Jacobian included, so saturated actions are
penalised), and DreamerV3's return scaling, which divides the returns by max(1, EMA of their
95th − 5th percentile) so that one entropy weight means the same on every task and action repeat.
"""
from __future__ import annotations

import contextlib
from typing import Iterator, NamedTuple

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


class Imagined(NamedTuple):
    """What `Behavior.actor_loss` computed: the loss, what the value regresses on, diagnostics."""

    loss: torch.Tensor
    feat: torch.Tensor
    returns: torch.Tensor
    weight: torch.Tensor
    metrics: dict[str, torch.Tensor]


class ReturnScale(nn.Module):
    """DreamerV3's return normalisation: S = EMA of (P95 − P5) of the λ-returns, and the actor
    maximises R / max(1, S). Only the scale is tracked (no offset): the actor's gradient through
    the model is what matters, and a constant shift does not change it."""

    def __init__(self, decay: float, low: float = 0.05, high: float = 0.95):
        super().__init__()
        self.decay, self.low, self.high = decay, low, high
        self.register_buffer("range", torch.zeros(()))
        self.register_buffer("initialised", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def update(self, returns: torch.Tensor) -> torch.Tensor:
        flat = returns.detach().float().flatten()
        spread = torch.quantile(flat, self.high) - torch.quantile(flat, self.low)
        new = torch.where(self.initialised, self.decay * self.range + (1 - self.decay) * spread, spread)
        self.range.copy_(new)
        self.initialised.fill_(True)
        return torch.clamp(self.range, min=1.0)


class Behavior(nn.Module):
    def __init__(
        self, *, feat_dim: int, action_dim: int, actor_units: int, actor_layers: int,
        value_units: int, value_layers: int, actor_init_std: float, actor_min_std: float,
        actor_mean_scale: float, horizon: int, discount: float, lambda_: float,
        actor_entropy: float = 0.0, return_norm: bool = False, return_norm_decay: float = 0.99,
    ):
        super().__init__()
        self.actor = Actor(feat_dim, action_dim, units=actor_units, layers=actor_layers,
                           init_std=actor_init_std, min_std=actor_min_std,
                           mean_scale=actor_mean_scale)
        self.value = ScalarHead(feat_dim, units=value_units, layers=value_layers)
        self.horizon, self.discount, self.lambda_ = horizon, discount, lambda_
        self.actor_entropy = actor_entropy
        # Registered only when on, so that a run without it keeps Dreamer v1's state_dict.
        self.return_scale = ReturnScale(return_norm_decay) if return_norm else None

    def imagine(self, rssm: RSSM, start: State) -> tuple[State, torch.Tensor, torch.Tensor]:
        """Imagination: H prior steps from `start` (N, ...), actions sampled from the actor ->
        states (H, N, ...), time-major, the actions (H, N, A) and −log π of each action (H, N),
        the one-sample entropy estimate of the squashed distribution (its tanh Jacobian
        included). (The prior rolled with given actions is `RSSM.open_loop`.)"""
        state, states, actions, neg_logp = start, [], [], []
        for _ in range(self.horizon):
            dist = self.actor(state.feat.detach())
            action = dist.rsample()
            if self.actor_entropy:
                neg_logp.append(-dist.log_prob(action))
            state = rssm.img_step(state, action)
            states.append(state)
            actions.append(action)
        entropy = torch.stack(neg_logp, 0) if neg_logp else torch.zeros(())
        return State.stack(states, dim=0), torch.stack(actions, 0), entropy

    def actor_loss(self, rssm: RSSM, reward_head: nn.Module, start: State) -> Imagined:
        """−mean discounted λ-return (scaled, and minus η·entropy, where those are on)."""
        states, actions, entropy = self.imagine(rssm, start)
        feat = states.feat
        # float32 also under autocast (the heads return float32): γ itself, and the λ-return's
        # sums, which bf16 would space 0.5 apart between 64 and 128 (docs/method.md §9).
        reward = reward_head(feat)
        value = self.value(feat)
        discount = torch.full_like(reward, self.discount, dtype=torch.float32)
        returns = lambda_return(reward[:-1], value[:-1], discount[:-1], value[-1], self.lambda_)
        weight = torch.cumprod(torch.cat([torch.ones_like(discount[:1]), discount[:-2]], 0), 0)
        metrics = {"imagine/action_abs": actions.detach().abs().mean(),
                   "imagine/action_saturated": (actions.detach().abs() > 0.99).float().mean()}
        objective = returns
        if self.return_scale is not None:
            scale = self.return_scale.update(returns)
            objective = returns / scale
            metrics["imagine/return_scale"] = scale
        if self.actor_entropy:
            # a_t (t = 0..H-2) is taken in the state whose return returns[t] holds.
            objective = objective + self.actor_entropy * entropy[:-1]
            metrics["imagine/entropy"] = entropy.detach().mean()
        return Imagined(-(weight * objective).mean(), feat, returns, weight, metrics)

    def value_loss(self, feat: torch.Tensor, returns: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """Regress the value on detached λ-returns over imagined states."""
        pred = self.value(feat[:-1].detach())
        return (weight * unit_gaussian_nll(pred, returns.detach())).mean()
