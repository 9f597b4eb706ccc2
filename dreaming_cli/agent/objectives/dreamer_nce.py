"""The `dreamer-nce` objective, Dreamer's contrastive one, paper eq. (5): J_NCE with a state model q(z | e), plus J_KL.

logit[i, j] = log q(z_i | e_j) over all B·L embeddings of the batch; positives on the diagonal.
No augmentation, no overshooting: the paper's `Dreamer w/ J_NCE` column (docs/method.md §3.9;
the state model's architecture is this project's, §8.12).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch.nn import functional as F

from dreaming_cli.agent.batch import Batch
from dreaming_cli.agent.networks import mlp
from dreaming_cli.agent.objectives.base import Objective
from dreaming_cli.agent.rssm import State
from dreaming_cli.agent.world_model import WorldModel

if TYPE_CHECKING:
    from dreaming_cli.config import Config


def gaussian_log_prob_matrix(z: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """(N, D) samples, (M, D) diagonal Gaussians -> (N, M) log densities, via three matmuls.

    Always in float32 or wider, also under bf16 autocast (`train.amp`): the three terms of
    (z - m)² / σ² nearly cancel at the positives, each ~D/σ² (2 300 at D 230, σ 0.1), and bf16's
    8-bit mantissa left errors of up to 89 nats in the logits there."""
    with torch.autocast(z.device.type, enabled=False):
        wide = torch.promote_types(z.dtype, torch.float32)
        z, mean, std = z.to(wide), mean.to(wide), std.to(wide)
        inv_var = std.pow(-2)
        quad = z.pow(2) @ inv_var.T - 2 * z @ (mean * inv_var).T + (mean.pow(2) * inv_var).sum(-1)
        log_norm = std.log().sum(-1) + 0.5 * z.shape[-1] * math.log(2 * math.pi)
        return -0.5 * quad - log_norm


class StateNCEObjective(Objective):
    def __init__(
        self, *, feat_dim: int, embed_dim: int, hidden: int, image_size: int, min_std: float = 0.1,
        free_nats: float = 3.0, kl_scale: float = 1.0, nce_scale: float = 1.0,
        reward_scale: float = 1.0,
        kl_balance: float = 0.0,
    ):
        super().__init__(image_size=image_size, free_nats=free_nats, kl_scale=kl_scale,
                         reward_scale=reward_scale, kl_balance=kl_balance)
        self.state_model = mlp(embed_dim, 2 * feat_dim, units=hidden, layers=1)
        self.min_std = min_std
        self.nce_scale = nce_scale

    @classmethod
    def from_config(cls, cfg: Config, *, world_model: WorldModel, action_dim: int) -> "StateNCEObjective":
        m = cfg.model
        return cls(feat_dim=world_model.feat_dim, embed_dim=world_model.encoder.out_dim,
                   hidden=m.hidden, min_std=m.min_std, nce_scale=cfg.objective.nce_scale,
                   **cls.common_kwargs(cfg))

    def representation_loss(
        self, *, world_model: WorldModel, batch: Batch, embed: torch.Tensor, post: State,
        view: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        z = post.feat.reshape(-1, post.feat.shape[-1])
        mean, std = self.state_model(embed.reshape(-1, embed.shape[-1])).chunk(2, -1)
        std = F.softplus(std) + self.min_std
        logits = gaussian_log_prob_matrix(z, mean, std)
        ce = F.cross_entropy(logits, torch.arange(z.shape[0], device=z.device))
        return self.nce_scale * ce, {"loss/nce": ce}
