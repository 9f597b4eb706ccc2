"""The `dreamer` objective, paper eq. (2): J_likelihood (Gaussian image decoder, σ = 1) + J_KL
(docs/method.md §1)."""
from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from dreaming_cli.agent.batch import Batch
from dreaming_cli.agent.networks import Decoder
from dreaming_cli.agent.objectives.base import Objective
from dreaming_cli.agent.objectives.terms import image_nll
from dreaming_cli.agent.rssm import State
from dreaming_cli.agent.world_model import WorldModel

if TYPE_CHECKING:
    from dreaming_cli.config import Config


class ReconstructionObjective(Objective):
    has_decoder = True

    def __init__(
        self, *, feat_dim: int, cnn_depth: int, image_size: int, free_nats: float = 3.0,
        kl_scale: float = 1.0, image_scale: float = 1.0, reward_scale: float = 1.0,
        kl_balance: float = 0.0,
    ):
        super().__init__(image_size=image_size, free_nats=free_nats, kl_scale=kl_scale,
                         reward_scale=reward_scale, kl_balance=kl_balance)
        self.decoder = Decoder(feat_dim=feat_dim, depth=cnn_depth)
        self.image_scale = image_scale

    @classmethod
    def from_config(cls, cfg: Config, *, world_model: WorldModel, action_dim: int) -> "ReconstructionObjective":
        return cls(feat_dim=world_model.feat_dim, cnn_depth=cfg.model.cnn_depth,
                   image_scale=cfg.objective.image_scale, **cls.common_kwargs(cfg))

    def representation_loss(
        self, *, world_model: WorldModel, batch: Batch, embed: torch.Tensor, post: State,
        view: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        nll = image_nll(self.decoder, post.feat, view)
        return self.image_scale * nll, {"loss/image": nll}
