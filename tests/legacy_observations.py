"""What a checkpoint computes on a fixed, seeded batch: the numbers `test_legacy_checkpoints`
compares with those the code of commit e2d4194 computed from the same files.

Every random draw (crops, the RSSM's samples, exploration noise) comes from torch's global
generator, seeded before each measurement, so the same code on the same checkpoint gives the
same numbers; a refactor that keeps the behaviour keeps them (to float tolerance).
"""
from __future__ import annotations

import numpy as np
import torch

from dreaming_cli.agent.batch import Batch

BATCH_SEED, LOSS_SEED, ACT_SEED, UPDATE_SEED = 0, 1, 2, 3


def fixed_batch(*, batch: int, length: int, size: int, action_dim: int) -> Batch:
    g = torch.Generator().manual_seed(BATCH_SEED)
    return Batch(
        image=torch.randint(0, 256, (batch, length, size, size, 3), dtype=torch.uint8, generator=g),
        action=torch.rand(batch, length, action_dim, generator=g) * 2 - 1,
        reward=torch.rand(batch, length, generator=g),
    )


def fixed_images(*, steps: int, size: int) -> np.ndarray:
    """(steps, 1, size, size, 3) uint8 observations for `act`."""
    return np.random.default_rng(BATCH_SEED).integers(0, 256, (steps, 1, size, size, 3), np.uint8)


def _floats(metrics: dict) -> dict[str, float]:
    return {key: float(value) for key, value in sorted(metrics.items())}


def _actions(agent, images: np.ndarray, *, explore: bool) -> list[list[float]]:
    torch.manual_seed(ACT_SEED)
    state, out = None, []
    for image in images:
        action, state = agent.act(image, state, explore=explore)
        out.append(action[0].tolist())
    return out


def _checksums(agent) -> dict[str, list[float]]:
    """Sum and sum of squares of every parameter tensor, by state-dict name."""
    return {name: [float(p.double().sum()), float(p.double().pow(2).sum())]
            for name, p in agent.state_dict().items() if p.is_floating_point()}


def observe(agent, cfg, *, action_dim: int) -> dict:
    """Losses of the world model, actions of the three policies, and one full update's metrics
    and resulting parameters (so the optimiser states count too), on the fixed inputs."""
    agent.eval()
    t = cfg.train
    batch = fixed_batch(batch=t.batch_size, length=t.seq_len, size=cfg.render_size, action_dim=action_dim)
    images = fixed_images(steps=6, size=cfg.render_size)
    torch.manual_seed(LOSS_SEED)
    with torch.no_grad():
        _, model_metrics, _, _ = agent.objective.loss(agent.world_model, batch)
    actions = {"mean": _actions(agent, images, explore=False),
               "explore": _actions(agent, images, explore=True)}
    agent.eval_action = "sample-mode"
    actions["sample-mode"] = _actions(agent, images, explore=False)
    agent.eval_action = cfg.train.eval_action
    torch.manual_seed(UPDATE_SEED)
    update_metrics = agent.update(batch, train_probe=True)  # as the old code's first update
    return {"model": _floats(model_metrics), "actions": actions, "update": _floats(update_metrics),
            "parameters": _checksums(agent)}
