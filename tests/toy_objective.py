"""A fourth representation objective, whole in this one file: importing it registers it, and
`dreaming train --method next-embedding` trains it (test_fourth_objective.py does, through the
CLI). No other file of the project names it.

Its representation term: the latent state z_t predicts the next frame's embedding e_{t+1}
linearly, J = ‖W z_t − sg(e_{t+1})‖², beside the reward likelihood and J_KL of every method.
"""
from __future__ import annotations

import torch
from torch import nn

from dreaming_cli.agent.objectives.base import Objective
from dreaming_cli.methods import Method, register


class NextEmbeddingObjective(Objective):
    def __init__(self, *, feat_dim: int, embed_dim: int, **common):
        super().__init__(**common)
        self.predict = nn.Linear(feat_dim, embed_dim)

    @classmethod
    def from_config(cls, cfg, *, world_model, action_dim):
        return cls(feat_dim=world_model.feat_dim, embed_dim=world_model.encoder.out_dim,
                   **cls.common_kwargs(cfg))

    def representation_loss(self, *, world_model, batch, embed, post, view):
        error = (self.predict(post.feat[:, :-1]) - embed[:, 1:].detach()).pow(2).sum(-1).mean()
        return error, {"loss/next_embedding": error}


register(Method(name="next-embedding", label="Next embedding (toy)",
                latex_label="Next embedding (toy)", objective=NextEmbeddingObjective))
