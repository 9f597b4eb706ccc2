"""The contract every representation objective meets; the world model and agent need no more."""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import torch
from torch import nn

from dreaming_cli.agent.augment import center_crop
from dreaming_cli.agent.batch import Batch
from dreaming_cli.agent.networks import preprocess
from dreaming_cli.agent.objectives.terms import free_nats_kl, reward_nll
from dreaming_cli.agent.rssm import State
from dreaming_cli.agent.world_model import WorldModel

if TYPE_CHECKING:
    from dreaming_cli.config import Config


class WorldModelLoss(NamedTuple):
    """What `Objective.loss` computed: the total, its terms, the posteriors and the filter's view
    of the batch (the preprocessed images the RSSM filter saw, float (B, L, 3, S, S))."""

    total: torch.Tensor
    metrics: dict[str, torch.Tensor]
    post: State
    view: torch.Tensor


class Objective(nn.Module):
    """Trains the world model's representation. Subclasses own their extra parameters."""

    has_decoder: ClassVar[bool] = False
    """True where the objective trains an image decoder p(x | z) of its own, as `self.decoder`;
    the others get the probe decoder for videos (docs/method.md §6)."""

    def __init__(self, *, image_size: int, free_nats: float, kl_scale: float, reward_scale: float,
                 kl_balance: float = 0.0):
        super().__init__()
        self.image_size = image_size
        self.free_nats = free_nats
        self.kl_balance = kl_balance
        self.kl_scale = kl_scale
        self.reward_scale = reward_scale

    @classmethod
    def from_config(cls, cfg: Config, *, world_model: WorldModel, action_dim: int) -> "Objective":
        raise NotImplementedError("from_config(cfg, *, world_model, action_dim) -> Objective")

    @staticmethod
    def common_kwargs(cfg: Config) -> dict[str, Any]:
        """The keyword arguments of this base class, from the config."""
        o = cfg.objective
        return dict(image_size=cfg.model.image_size, free_nats=o.free_nats, kl_scale=o.kl_scale,
                    reward_scale=o.reward_scale, kl_balance=o.kl_balance)

    def filter_view(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 (B, L, H, W, 3) -> float (B, L, 3, S, S): what the RSSM filter sees in training."""
        return preprocess(center_crop(images, self.image_size))

    def act_view(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 (..., H, W, 3) -> float (..., 3, S, S): what the filter sees when acting."""
        return preprocess(center_crop(images, self.image_size))

    def representation_loss(
        self, *, world_model: WorldModel, batch: Batch, embed: torch.Tensor, post: State,
        view: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        raise NotImplementedError(
            "representation_loss(world_model, batch, embed, post, view) -> loss, metrics"
        )

    def loss(self, world_model: WorldModel, batch: Batch) -> WorldModelLoss:
        """Total world-model loss, its terms, the posteriors and the filter's view of the batch."""
        view = self.filter_view(batch.image)
        embed = world_model.encoder(view)
        post, prior = world_model.rssm.observe(embed, batch.action)
        kl_loss, kl_raw = free_nats_kl(post, prior, self.free_nats, self.kl_balance)
        rew = reward_nll(world_model.reward, post, batch.reward)
        rep, metrics = self.representation_loss(
            world_model=world_model, batch=batch, embed=embed, post=post, view=view
        )
        total = self.reward_scale * rew + self.kl_scale * kl_loss + rep
        metrics = {"loss/reward": rew, "loss/kl_0": kl_raw, **metrics, "loss/model": total}
        return WorldModelLoss(total, metrics, post, view)
