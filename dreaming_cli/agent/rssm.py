"""Recurrent state-space model (PlaNet/Dreamer v1): prior and posterior step, filter, open loop.

Convention of the whole project: `actions[:, t]` is the action that led *into* step t, so the
posterior at t is `obs_step(state_{t-1}, actions[:, t], embed[:, t])`.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from dreaming_cli.agent.networks import full_precision, init_like_keras


class State(NamedTuple):
    """A latent state z = (s, h) with the Gaussian that s was drawn from. Any leading shape."""

    mean: torch.Tensor
    std: torch.Tensor
    stoch: torch.Tensor
    deter: torch.Tensor

    @property
    def feat(self) -> torch.Tensor:
        """z_t = (s_t, h_t), the input of every head."""
        return torch.cat([self.stoch, self.deter], -1)

    def map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> "State":
        return State(*(fn(x) for x in self))

    def detach(self) -> "State":
        return self.map(torch.Tensor.detach)

    @staticmethod
    def stack(states: list["State"], dim: int = 1) -> "State":
        return State(*(torch.stack(xs, dim) for xs in zip(*states)))


def gaussian_kl(post: State, prior: State) -> torch.Tensor:
    """KL[N(post) ‖ N(prior)] of the diagonal Gaussians, summed over the state dims."""
    var_ratio = (post.std / prior.std) ** 2
    mean_term = ((post.mean - prior.mean) / prior.std) ** 2
    return 0.5 * (var_ratio + mean_term - 1.0 - torch.log(var_ratio)).sum(-1)


class RSSM(nn.Module):
    def __init__(
        self, *, action_dim: int, embed_dim: int, stoch: int = 30, deter: int = 200,
        hidden: int = 200, min_std: float = 0.1,
    ):
        super().__init__()
        self.stoch_size, self.deter_size, self.min_std = stoch, deter, min_std
        self.img_in = nn.Linear(stoch + action_dim, hidden)
        self.cell = nn.GRUCell(hidden, deter)
        self.img_out = nn.Linear(deter, hidden)
        self.img_dist = nn.Linear(hidden, 2 * stoch)
        self.obs_out = nn.Linear(deter + embed_dim, hidden)
        self.obs_dist = nn.Linear(hidden, 2 * stoch)
        init_like_keras(self)  # the Linear layers; the GRU cell keeps torch's init

    @property
    def feat_dim(self) -> int:
        return self.stoch_size + self.deter_size

    def initial(self, batch: int, device: torch.device | str) -> State:
        zeros = lambda n: torch.zeros(batch, n, device=device)  # noqa: E731
        return State(zeros(self.stoch_size), zeros(self.stoch_size), zeros(self.stoch_size),
                     zeros(self.deter_size))

    def _gaussian(self, params: torch.Tensor, deter: torch.Tensor) -> State:
        """The state's Gaussian and its draw, float32 also under autocast (the KLs)."""
        mean, std = params.float().chunk(2, -1)
        std = F.softplus(std) + self.min_std
        stoch = mean + std * torch.randn_like(std)
        return State(mean, std, stoch, deter)

    def img_step(self, prev: State, action: torch.Tensor) -> State:
        """Prior p(s_t | h_t) with h_t = GRU(h_{t-1}, s_{t-1}, a_t). The GRU runs in float32
        also under autocast, as CPU autocast leaves it (CUDA's would make it bf16): its state
        is carried over 50 filter and 15 imagination steps."""
        x = F.elu(self.img_in(torch.cat([prev.stoch, action], -1)))
        with full_precision(x.device):
            deter = self.cell(x.float(), prev.deter)
        return self._gaussian(self.img_dist(F.elu(self.img_out(deter))), deter)

    def obs_step(self, prev: State, action: torch.Tensor, embed: torch.Tensor) -> tuple[State, State]:
        """Posterior q(s_t | h_t, e_t) and the prior it refines."""
        prior = self.img_step(prev, action)
        x = F.elu(self.obs_out(torch.cat([prior.deter, embed], -1)))
        return self._gaussian(self.obs_dist(x), prior.deter), prior

    def observe(
        self, embed: torch.Tensor, actions: torch.Tensor, start: State | None = None
    ) -> tuple[State, State]:
        """Filters a (B, L) sequence; returns posteriors and one-step priors, each (B, L, ...)."""
        state = start if start is not None else self.initial(embed.shape[0], embed.device)
        posts, priors = [], []
        for t in range(embed.shape[1]):
            state, prior = self.obs_step(state, actions[:, t], embed[:, t])
            posts.append(state)
            priors.append(prior)
        return State.stack(posts), State.stack(priors)

    def open_loop(self, start: State, actions: torch.Tensor) -> State:
        """The prior rolled from `start` (B, ...) with given actions (B, H, A) -> (B, H, ...),
        batch-major. (Imagination, with the actor choosing the actions, is `Behavior.imagine`.)"""
        state, states = start, []
        for t in range(actions.shape[1]):
            state = self.img_step(state, actions[:, t])
            states.append(state)
        return State.stack(states)


def compile_steps(rssm: RSSM) -> None:
    """Replaces the RSSM's two step functions by their torch.compile'd versions, in place.

    Only the bound methods change, so parameters, state dicts and checkpoints stay as they are.
    The filter, imagination and overshooting all go through these two functions. The compiled
    steps draw their noise from torch's generator as eager does (inductor's `fallback_random`),
    so a seeded run makes the same draws with or without compile, and its losses can be checked
    against eager's exactly (tests/test_agent_update.py).
    """
    options = {"fallback_random": True}
    rssm.img_step = torch.compile(rssm.img_step, options=options)  # type: ignore[method-assign]
    rssm.obs_step = torch.compile(rssm.obs_step, options=options)  # type: ignore[method-assign]
