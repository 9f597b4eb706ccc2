"""The world model shared by every method: encoder, RSSM, reward head, and their common loss.

What differs between methods lives in `objectives/`: how images are preprocessed for the filter
and for the targets, and the representation term that replaces (or is) the reconstruction.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from dreaming_cli.agent.networks import Encoder, ScalarHead, unit_gaussian_nll
from dreaming_cli.agent.rssm import RSSM, State, gaussian_kl


@dataclass
class Batch:
    """B sequences of L steps; `action[:, t]` led into `image[:, t]`, `reward[:, t]` came with it."""

    image: torch.Tensor  # uint8 (B, L, H, W, 3)
    action: torch.Tensor  # float (B, L, A)
    reward: torch.Tensor  # float (B, L)

    @classmethod
    def from_numpy(cls, data: dict, device: torch.device | str) -> "Batch":
        return cls(
            image=torch.as_tensor(data["image"], device=device),
            action=torch.as_tensor(data["action"], device=device, dtype=torch.float32),
            reward=torch.as_tensor(data["reward"], device=device, dtype=torch.float32),
        )


class WorldModel(nn.Module):
    def __init__(
        self, *, action_dim: int, cnn_depth: int, stoch: int, deter: int, hidden: int,
        min_std: float, reward_units: int, reward_layers: int,
    ):
        super().__init__()
        self.encoder = Encoder(depth=cnn_depth)
        self.rssm = RSSM(
            action_dim=action_dim, embed_dim=self.encoder.out_dim, stoch=stoch, deter=deter,
            hidden=hidden, min_std=min_std,
        )
        self.reward = ScalarHead(self.rssm.feat_dim, units=reward_units, layers=reward_layers)

    @property
    def feat_dim(self) -> int:
        return self.rssm.feat_dim


def free_nats_kl(post: State, prior: State, free_nats: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(loss, raw KL): the batch-mean KL, clamped below at `free_nats` as in Dreamer v1."""
    kl = gaussian_kl(post, prior).mean()
    return torch.clamp(kl, min=free_nats), kl


def latent_overshooting(
    rssm: RSSM, post: State, actions: torch.Tensor, overshoot: int
) -> list[State]:
    """Prior rolled open-loop k = 1..K steps from every posterior (PlaNet's overshooting).

    Entry k-1 has shape (B, L-k): element t is p_k(s_{t+k} | z_t, a_{t+1..t+k}). Gradients flow
    into the starting posteriors; the targets' stop-gradient is applied by the caller.
    """
    length = actions.shape[1]
    state, rollouts = post, []
    for k in range(1, overshoot + 1):
        prev = state.map(lambda x: x[:, : length - k])
        flat = prev.map(lambda x: x.reshape(-1, x.shape[-1]))
        step = rssm.img_step(flat, actions[:, k:].reshape(-1, actions.shape[-1]))
        state = step.map(lambda x: x.reshape(actions.shape[0], length - k, -1))
        rollouts.append(state)
    return rollouts


def overshooting_kls(
    post: State, rollouts: list[State], free_nats: float, *, first_distance: int = 1
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """J_KL_k for k ≥ 1: KL[sg(q(s_{t+d})) ‖ p_d(s_{t+d})], each with its own free nats.

    `rollouts[i]` is the d-step prediction with d = first_distance + i.
    """
    losses, raws = [], []
    for k, prior_k in enumerate(rollouts, start=first_distance):
        target = post.map(lambda x: x[:, k:]).detach()
        loss, raw = free_nats_kl(target, prior_k, free_nats)
        losses.append(loss)
        raws.append(raw)
    return losses, raws


def reward_loss(world_model: WorldModel, post: State, reward: torch.Tensor) -> torch.Tensor:
    """−log p(r_t | z_t), the reward likelihood every method keeps."""
    return unit_gaussian_nll(world_model.reward(post.feat), reward).mean()
