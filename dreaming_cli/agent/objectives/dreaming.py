"""The `dreaming` objective, docs/method.md §3 / paper eq. (8): Σ_{k=0..K} (J_NCE_k + J_KL_k).

Two independent preprocessors: A feeds the RSSM filter, B the contrastive targets e = CNN(x).
From every posterior z_t an independent linear model (or, as an ablation, the RSSM's own prior)
predicts z'_{t,k}; a bilinear critic z'ᵀ W e scores it against all B·(K+1) targets of its anchor.
"""
from __future__ import annotations

import functools
import operator
from typing import TYPE_CHECKING

import torch
from torch import nn
from torch.nn import functional as F

from dreaming_cli.agent.augment import center_crop, color_jitter, random_crop
from dreaming_cli.agent.batch import Batch
from dreaming_cli.agent.networks import full_precision, preprocess
from dreaming_cli.agent.objectives.base import Objective
from dreaming_cli.agent.objectives.terms import latent_overshooting, overshooting_kls
from dreaming_cli.agent.rssm import State
from dreaming_cli.agent.world_model import WorldModel

if TYPE_CHECKING:
    from dreaming_cli.config import Config


class LinearDynamics(nn.Module):
    """z'_k = W_z z'_{k-1} + W_a a (docs/method.md §3.4). W_z starts at the identity, a
    persistence prior: the paper is silent (§8.3)."""

    def __init__(self, feat_dim: int, action_dim: int):
        super().__init__()
        self.w_z = nn.Linear(feat_dim, feat_dim, bias=False)
        self.w_a = nn.Linear(action_dim, feat_dim, bias=False)
        nn.init.eye_(self.w_z.weight)
        nn.init.xavier_uniform_(self.w_a.weight)

    def rollout(self, feat: torch.Tensor, actions: torch.Tensor, steps: int) -> list[torch.Tensor]:
        """feat (B, L, D) -> [z'_0, ..., z'_K]; entry k is (B, L-k), element t predicts step t+k."""
        length = feat.shape[1]
        preds = [feat]
        for k in range(1, steps + 1):
            preds.append(self.w_z(preds[-1][:, : length - k]) + self.w_a(actions[:, k:]))
        return preds


def contrastive_logits(preds: torch.Tensor, targets: torch.Tensor, critic: torch.Tensor) -> torch.Tensor:
    """preds (T, N, Dz), targets (T, N, De), critic (Dz, De) -> logits (T, N, N) = z W eᵀ per anchor.

    float32 also under autocast (`train.amp`): bf16 logits of magnitude ~10 are spaced 1/16 apart,
    as coarse as the differences the softmax tells positives from negatives by."""
    dtype = torch.promote_types(torch.promote_types(preds.dtype, targets.dtype),
                                torch.promote_types(critic.dtype, torch.float32))
    with full_precision(preds.device):
        preds, targets, critic = preds.to(dtype), targets.to(dtype), critic.to(dtype)
        return torch.matmul(preds @ critic, targets.transpose(-1, -2))


def nce_per_k(logits: torch.Tensor, horizon: int) -> torch.Tensor:
    """Row-wise softmax cross-entropy with positives on the diagonal -> (K+1,) mean CE per k.

    Row n = k·B + b of each anchor. −J_NCE_k is entry k. With all logits equal it is log N.
    Every other entry of a row is a negative (docs/method.md §3.6, §8.4).
    """
    anchors, n, _ = logits.shape
    labels = torch.arange(n, device=logits.device).repeat(anchors)
    ce = F.cross_entropy(logits.reshape(anchors * n, n), labels, reduction="none")
    return ce.reshape(anchors, horizon + 1, n // (horizon + 1)).mean(dim=(0, 2))


def stack_anchors(per_k: list[torch.Tensor], anchors: int) -> torch.Tensor:
    """[(B, ≥T, D)] * (K+1) -> (T, (K+1)·B, D), rows ordered k-major to match `nce_per_k`."""
    x = torch.stack([p[:, :anchors] for p in per_k], 0)  # K+1, B, T, D
    return x.permute(2, 0, 1, 3).reshape(anchors, -1, x.shape[-1])


class DreamingObjective(Objective):
    def __init__(
        self, *, feat_dim: int, embed_dim: int, action_dim: int, image_size: int,
        overshoot: int = 3, contrast_dynamics: str = "linear", augment: str = "crop",
        per_frame_crop: bool = False, device_crops: bool = False, jitter_strength: float = 0.2,
        kl_shift: int = 0,
        free_nats: float = 3.0,
        kl_scale: float = 1.0, nce_scale: float = 1.0, reward_scale: float = 1.0,
        kl_balance: float = 0.0,
    ):
        super().__init__(image_size=image_size, free_nats=free_nats, kl_scale=kl_scale,
                         reward_scale=reward_scale, kl_balance=kl_balance)
        self.overshoot = overshoot
        self.kl_shift = kl_shift
        self.crop = "crop" in augment
        self.jitter = jitter_strength if "jitter" in augment else 0.0
        self.per_frame_crop = per_frame_crop
        self.device_crops = device_crops  # origins drawn on the device: `train.graph` (agent/graph.py)
        self.nce_scale = nce_scale
        self.critic = nn.Parameter(torch.empty(feat_dim, embed_dim))
        nn.init.xavier_uniform_(self.critic)
        self.dynamics = LinearDynamics(feat_dim, action_dim) if contrast_dynamics == "linear" else None

    @classmethod
    def from_config(cls, cfg: Config, *, world_model: WorldModel, action_dim: int) -> "DreamingObjective":
        o = cfg.objective
        return cls(
            feat_dim=world_model.feat_dim, embed_dim=world_model.encoder.out_dim,
            action_dim=action_dim, overshoot=o.overshoot, contrast_dynamics=o.contrast_dynamics,
            augment=o.augment, per_frame_crop=o.per_frame_crop, device_crops=cfg.train.graph,
            kl_shift=o.kl_shift,
            jitter_strength=o.jitter_strength, nce_scale=o.nce_scale, **cls.common_kwargs(cfg))

    def _view(self, images: torch.Tensor) -> torch.Tensor:
        """One preprocessor: its own random crop (and jitter); independent on every call."""
        if self.crop:
            images = random_crop(images, self.image_size, per_frame=self.per_frame_crop,
                                 on_device=self.device_crops)
        x = preprocess(center_crop(images, self.image_size))
        return color_jitter(x, self.jitter) if self.jitter else x

    def filter_view(self, images: torch.Tensor) -> torch.Tensor:
        return self._view(images)

    def _targets(self, world_model: WorldModel, images: torch.Tensor, embed: torch.Tensor) -> torch.Tensor:
        """e_t of preprocessor B. Without augmentation both preprocessors are the centre crop, so
        the filter's embeddings are the targets: the same values and gradients as a second pass
        (docs/method.md §8.8)."""
        if not (self.crop or self.jitter):
            return embed
        return world_model.encoder(self._view(images))

    def predictions(self, post: State, rollouts: list[State], actions: torch.Tensor) -> list[torch.Tensor]:
        if self.dynamics is not None:
            return self.dynamics.rollout(post.feat, actions, self.overshoot)
        return [post.feat] + [state.feat for state in rollouts]

    def representation_loss(
        self, *, world_model: WorldModel, batch: Batch, embed: torch.Tensor, post: State,
        view: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        K, length = self.overshoot, batch.image.shape[1]
        shift = self.kl_shift
        rollouts = latent_overshooting(world_model.rssm, post, batch.action, K + shift)
        kl_losses, kl_raws = overshooting_kls(
            post, rollouts[shift:], self.free_nats, first_distance=1 + shift)
        rollouts = rollouts[:K]
        targets = self._targets(world_model, batch.image, embed)
        anchors = length - K
        preds = stack_anchors(self.predictions(post, rollouts, batch.action), anchors)
        target = stack_anchors([targets[:, k:] for k in range(K + 1)], anchors)
        ce = nce_per_k(contrastive_logits(preds, target, self.critic), K)
        kl = functools.reduce(operator.add, kl_losses) if kl_losses else ce.new_zeros(())
        loss = self.nce_scale * ce.sum() + self.kl_scale * kl
        metrics = {f"loss/nce_{k}": ce[k] for k in range(K + 1)}
        metrics.update({f"loss/kl_{k}": raw for k, raw in enumerate(kl_raws, start=1)})
        return loss, metrics
