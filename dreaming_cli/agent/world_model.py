"""The world model shared by every method: encoder, RSSM and reward head.

What differs between methods lives in `objectives/`: how images are preprocessed for the filter
and for the targets, and the representation term that replaces (or is) the reconstruction.
"""
from __future__ import annotations

from torch import nn

from dreaming_cli.agent.networks import Encoder, ScalarHead
from dreaming_cli.agent.rssm import RSSM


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
