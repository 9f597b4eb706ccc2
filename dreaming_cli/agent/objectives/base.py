"""The contract every representation objective meets; the world model and agent need no more."""
from __future__ import annotations

import torch
from torch import nn

from dreaming_cli.agent.augment import center_crop
from dreaming_cli.agent.networks import preprocess
from dreaming_cli.agent.rssm import State
from dreaming_cli.agent.world_model import Batch, WorldModel, free_nats_kl, reward_loss


class Objective(nn.Module):
    """Trains the world model's representation. Subclasses own their extra parameters."""

    def __init__(self, *, image_size: int, free_nats: float, kl_scale: float, reward_scale: float):
        super().__init__()
        self.image_size = image_size
        self.free_nats = free_nats
        self.kl_scale = kl_scale
        self.reward_scale = reward_scale

    def filter_view(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 (B, L, H, W, 3) -> float (B, L, 3, S, S): what the RSSM filter sees in training."""
        return preprocess(center_crop(images, self.image_size))

    def act_view(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 (..., H, W, 3) -> float (..., 3, S, S): what the filter sees when acting."""
        return preprocess(center_crop(images, self.image_size))

    def representation_loss(
        self, *, world_model: WorldModel, batch: Batch, embed: torch.Tensor, post: State,
        filtered: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        raise NotImplementedError(
            "representation_loss(world_model, batch, embed, post, filtered) -> loss, metrics"
        )

    def loss(
        self, world_model: WorldModel, batch: Batch
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], State, torch.Tensor]:
        """Total world-model loss, its terms, the posteriors and the filter's images."""
        filtered = self.filter_view(batch.image)
        embed = world_model.encoder(filtered)
        post, prior = world_model.rssm.observe(embed, batch.action)
        kl_loss, kl_raw = free_nats_kl(post, prior, self.free_nats)
        rew = reward_loss(world_model, post, batch.reward)
        rep, metrics = self.representation_loss(
            world_model=world_model, batch=batch, embed=embed, post=post, filtered=filtered
        )
        total = self.reward_scale * rew + self.kl_scale * kl_loss + rep
        metrics = {"loss/reward": rew, "loss/kl_0": kl_raw, **metrics, "loss/model": total}
        return total, metrics, post, filtered
