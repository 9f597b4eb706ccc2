"""Which decoder draws the model's frames in an open-loop video (docs/method.md §6).

An objective with an image decoder of its own (`dreamer`): that decoder. The others: the probe
decoder trained beside the model on detached features; a checkpoint without one gets a probe
fitted on the run's replay (`probe_fit`), saved beside it and reused next time.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.console import Console
from torch import nn

from dreaming_cli.errors import UserError
from dreaming_cli.replay import Replay
from dreaming_cli.training.restore import Restored
from dreaming_cli.video import probe_fit


@dataclass
class ChosenDecoder:
    decoder: nn.Module
    description: str


def probe_file(checkpoint: Path) -> Path:
    """`<stem>.probe.pt` of the step file: `latest.pt` and `final_*.pt` are hard links to one,
    so they share its probe."""
    checkpoint = Path(checkpoint)
    if not checkpoint.name.startswith("step_"):
        for sibling in sorted(checkpoint.parent.glob("step_*.pt")):
            if os.path.samefile(sibling, checkpoint):
                checkpoint = sibling
                break
    return probe_fit.probe_path(checkpoint)


def choose_decoder(
    restored: Restored, *, replay: Callable[[], Replay], probe_steps: int, seed: int, console: Console,
) -> ChosenDecoder:
    agent, cfg = restored.agent, restored.cfg
    if agent.objective.has_decoder:
        return ChosenDecoder(agent.objective.decoder, f"the model's own decoder ({cfg.objective.method})")
    if agent.probe is not None:
        return ChosenDecoder(agent.probe, "the probe decoder trained beside the model")
    step = int(restored.checkpoint["counters"]["step"])
    path = probe_file(restored.path)
    feat_dim, depth = agent.world_model.feat_dim, cfg.model.cnn_depth
    if path.exists():
        loaded = probe_fit.load_probe(path, feat_dim=feat_dim, depth=depth, checkpoint_step=step,
                                      device=agent.device)
        if loaded is not None:
            decoder, saved = loaded
            return ChosenDecoder(decoder, f"the probe decoder fitted earlier ({path}, "
                                          f"{saved['steps']} steps, loss {saved['loss']:.1f})")
        console.print(f"{path} was fitted on another step of this run; fitting a new one", highlight=False)
    console.print(f"{restored.path} has no probe decoder (objective.probe_decoder=false): fitting one "
                  f"on the run's replay, {probe_steps} steps", highlight=False)
    t, o = cfg.train, cfg.optim
    rng = np.random.default_rng(seed)
    try:
        data = replay()
        data.sample(1, t.seq_len, rng)
    except (UserError, ValueError) as exc:
        raise UserError(f"Cannot fit a probe decoder for {restored.path}: {exc}") from exc
    decoder, loss = probe_fit.fit_probe(
        agent.world_model, agent.objective, data, depth=depth, steps=probe_steps,
        batch_size=t.batch_size, seq_len=t.seq_len, lr=o.probe_lr, eps=o.eps, grad_clip=o.grad_clip,
        rng=rng, console=console)
    try:
        probe_fit.save_probe(path, decoder, checkpoint=restored.path, checkpoint_step=step,
                             steps=probe_steps, loss=loss)
        where = f"saved to {path}"
    except OSError as exc:
        where = f"not saved ({path}: {exc.strerror or exc})"
    return ChosenDecoder(decoder, f"a probe decoder fitted now ({probe_steps} steps, final loss "
                                  f"{loss:.1f}), {where}")
