"""Open-loop prediction (docs/method.md §6, the paper's Fig. 4): filter a few frames, then dream the rest.

For one recorded episode (image[t], action[t] with action[t] the action that led INTO image[t]):

1. the first `context` frames are filtered with the posterior, `rssm.observe` on the encoder
   embeddings of their act_view images and the recorded actions;
2. from the last context posterior the prior is rolled open loop, `rssm.open_loop` with the
   recorded actions[context : context + horizon], so prior step j stands for image[context + j];
3. every step is decoded: posterior features for the context, prior features after it.

Decoded features use the Gaussian's mean for the stochastic part, z = (mean, h): the model's
expected frame, not one draw. The rollout itself propagates samples, as in training (the GRU only
ever saw sampled s), so h follows one sampled trajectory. `sample=True` decodes the sampled s
instead (Dreamer v1's own video summaries).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from dreaming_cli.agent.objectives.base import Objective
from dreaming_cli.agent.rssm import State
from dreaming_cli.agent.world_model import WorldModel
from dreaming_cli.video.frames import abs_error, to_uint8


@dataclass
class Prediction:
    """Arrays over T = context + horizon steps, uint8 (T, S, S, 3) each."""

    truth: np.ndarray
    """The act_view (centre crop) of the recorded images."""
    model: np.ndarray
    """Decoded posterior for t < context, decoded open-loop prior from then on."""
    error: np.ndarray
    """|truth − model| per pixel."""
    context: int

    @property
    def steps(self) -> int:
        return len(self.truth)


def decoder_features(state: State, *, sample: bool) -> torch.Tensor:
    """What is decoded: z = (s, h) with s the sample, or with s the Gaussian's mean."""
    return state.feat if sample else torch.cat([state.mean, state.deter], -1)


@torch.no_grad()
def predict(
    world_model: WorldModel, objective: Objective, decoder: nn.Module, image: np.ndarray,
    action: np.ndarray, *, context: int, horizon: int, sample: bool = False,
) -> Prediction:
    """image uint8 (≥T, H, W, 3), action (≥T, A) of one episode -> the Prediction of its first T steps."""
    steps = context + horizon
    if context < 1 or horizon < 1:
        raise ValueError(f"context and horizon must be at least 1, got {context} and {horizon}")
    if len(image) < steps or len(action) < steps:
        raise ValueError(f"the episode has {len(image)} frames, fewer than context + horizon = {steps}")
    device = next(world_model.parameters()).device
    images = torch.as_tensor(np.ascontiguousarray(image[:steps]), device=device)[None]
    actions = torch.as_tensor(np.asarray(action[:steps]), device=device, dtype=torch.float32)[None]
    view = objective.act_view(images)  # 1, T, 3, S, S
    embed = world_model.encoder(view[:, :context])
    post, _ = world_model.rssm.observe(embed, actions[:, :context])
    start = post.map(lambda x: x[:, -1])
    prior = world_model.rssm.open_loop(start, actions[:, context:])
    feat = torch.cat([decoder_features(post, sample=sample), decoder_features(prior, sample=sample)], 1)
    truth, model = to_uint8(view[0]), to_uint8(decoder(feat)[0])
    return Prediction(truth=truth, model=model, error=abs_error(truth, model), context=context)
