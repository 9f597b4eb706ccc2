"""Rebuilding a task and an agent from a checkpoint file alone (eval, video)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from dreaming_cli.agent.agent import Agent, build_agent
from dreaming_cli.config import Config, from_dict
from dreaming_cli.errors import CheckpointError, UserError
from dreaming_cli.training.checkpoint import load_checkpoint


@dataclass
class Restored:
    cfg: Config
    agent: Agent
    checkpoint: dict
    path: Path


def restore_agent(path: Path, *, device: torch.device) -> Restored:
    ckpt = load_checkpoint(path)
    try:
        cfg = from_dict(ckpt["config"])
        agent = build_agent(cfg, action_dim=int(ckpt["action_dim"]), device=device)
        agent.load_state_dict(ckpt["agent"])
    except (KeyError, RuntimeError, UserError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path} does not match this version's agent: {first}") from exc
    agent.eval()
    return Restored(cfg, agent, ckpt, Path(path))
