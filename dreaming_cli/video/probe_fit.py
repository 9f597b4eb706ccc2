"""A probe decoder fitted after training, for checkpoints trained without one (`objective.probe_decoder=false`).

The world model is frozen: features come from `rssm.observe` under no_grad on the centre-crop
(act_view) images of replay batches, and a fresh `Decoder` learns p(x | z) on them with Adam, as
the online probe of `Agent.update` does (on sampled posterior features; `openloop` decodes the
means). The result is saved beside the checkpoint as `<stem>.probe.pt` and reused while the
checkpoint's step matches.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from torch import nn

from dreaming_cli.agent.networks import Decoder
from dreaming_cli.agent.batch import Batch
from dreaming_cli.agent.objectives.base import Objective
from dreaming_cli.agent.objectives.terms import image_nll
from dreaming_cli.agent.world_model import WorldModel
from dreaming_cli.errors import CheckpointError
from dreaming_cli.replay import Replay
from dreaming_cli.training.checkpoint import load_checkpoint, save_checkpoint


def probe_path(checkpoint: Path) -> Path:
    """Where the fitted probe of `checkpoint` lives: `<dir>/<stem>.probe.pt`."""
    return checkpoint.with_name(f"{checkpoint.stem}.probe.pt")


@torch.no_grad()
def features(world_model: WorldModel, objective: Objective, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """(feat, target images) of a batch from the frozen model: posterior z and the act_view images."""
    images = objective.act_view(batch.image)
    post, _ = world_model.rssm.observe(world_model.encoder(images), batch.action)
    return post.feat, images


def fit_probe(
    world_model: WorldModel, objective: Objective, replay: Replay, *, depth: int, steps: int,
    batch_size: int, seq_len: int, lr: float, eps: float, grad_clip: float,
    rng: np.random.Generator, console: Console | None = None,
) -> tuple[Decoder, float]:
    """Train a fresh Decoder for `steps` Adam steps on replay batches; (decoder, final loss)."""
    device = next(world_model.parameters()).device
    decoder = Decoder(feat_dim=world_model.feat_dim, depth=depth).to(device)
    opt = torch.optim.Adam(decoder.parameters(), lr=lr, eps=eps)
    columns = (TextColumn("[bold]fitting probe decoder"), BarColumn(), MofNCompleteColumn(),
               TimeRemainingColumn(), TextColumn("loss {task.fields[loss]:.1f}"))
    loss_value = float("nan")
    with Progress(*columns, console=console or Console(stderr=True)) as progress:
        task = progress.add_task("probe", total=steps, loss=loss_value)
        for _ in range(steps):
            batch = Batch.from_numpy(replay.sample(batch_size, seq_len, rng), device)
            feat, images = features(world_model, objective, batch)
            loss = image_nll(decoder, feat, images)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(decoder.parameters(), grad_clip)
            opt.step()
            loss_value = float(loss.detach())
            progress.update(task, advance=1, loss=loss_value)
    decoder.eval()
    return decoder, loss_value


def save_probe(path: Path, decoder: Decoder, *, checkpoint: Path, checkpoint_step: int,
               steps: int, loss: float) -> None:
    save_checkpoint(path, {
        "probe": decoder.state_dict(), "fitted_on": str(checkpoint),
        "checkpoint_step": int(checkpoint_step), "steps": int(steps), "loss": float(loss),
    })


def load_probe(path: Path, *, feat_dim: int, depth: int, checkpoint_step: int,
               device: torch.device) -> tuple[Decoder, dict] | None:
    """The probe saved at `path` (weights only), or None when it was fitted at another step."""
    saved = load_checkpoint(path)
    if int(saved.get("checkpoint_step", -1)) != int(checkpoint_step):
        return None
    decoder = Decoder(feat_dim=feat_dim, depth=depth)
    try:
        decoder.load_state_dict(saved["probe"])
    except (KeyError, RuntimeError) as exc:
        raise CheckpointError(f"{path} does not hold a probe decoder of this model; delete it to refit") from exc
    decoder.eval()
    return decoder.to(device), saved
