"""Dreamer's objective, eq. (2): J_likelihood (Gaussian image decoder, σ = 1) + J_KL."""
from __future__ import annotations

import torch

from dreaming_cli.agent.networks import Decoder, unit_gaussian_nll
from dreaming_cli.agent.objectives.base import Objective
from dreaming_cli.agent.rssm import State
from dreaming_cli.agent.world_model import Batch, WorldModel


def image_nll(decoder: Decoder, feat: torch.Tensor, images: torch.Tensor) -> torch.Tensor:
    """−log p(x | z) summed over pixels, mean over (B, L); also the probe decoder's loss."""
    return unit_gaussian_nll(decoder(feat), images).sum(dim=(-3, -2, -1)).mean()


class ReconstructionObjective(Objective):
    def __init__(
        self, *, feat_dim: int, cnn_depth: int, image_size: int, free_nats: float = 3.0,
        kl_scale: float = 1.0, image_scale: float = 1.0, reward_scale: float = 1.0,
    ):
        super().__init__(image_size=image_size, free_nats=free_nats, kl_scale=kl_scale,
                         reward_scale=reward_scale)
        self.decoder = Decoder(feat_dim=feat_dim, depth=cnn_depth)
        self.image_scale = image_scale

    def representation_loss(
        self, *, world_model: WorldModel, batch: Batch, embed: torch.Tensor, post: State,
        filtered: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        nll = image_nll(self.decoder, post.feat, filtered)
        return self.image_scale * nll, {"loss/image": nll}
