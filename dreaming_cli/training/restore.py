"""Rebuilding a task and an agent from a checkpoint file alone (eval, video)."""
from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import torch

from dreaming_cli.agent.agent import Agent
from dreaming_cli.parts import build_agent
from dreaming_cli.config import Config, from_dict
from dreaming_cli.errors import CheckpointError, UserError
from dreaming_cli.training.checkpoint import load_checkpoint, package_version


@dataclass
class Restored:
    cfg: Config
    agent: Agent
    checkpoint: dict
    path: Path


def restore_agent(path: Path, *, device: torch.device) -> Restored:
    ckpt = load_checkpoint(path)
    with checkpoint_matches(path, ckpt):
        step = ckpt["counters"]["step"]  # eval and video report it: checked before any episode
        if not isinstance(step, int) or isinstance(step, bool) or step < 0:
            raise ValueError(f"its counters' step is {step!r}, not a count of env steps")
        cfg = from_dict(ckpt["config"])
        agent = build_agent(cfg, action_dim=int(ckpt["action_dim"]), device=device)
        agent.load_state_dict(ckpt["agent"])
    agent.eval()
    return Restored(cfg, agent, ckpt, Path(path))


@contextlib.contextmanager
def checkpoint_matches(path: Path, ckpt: dict) -> Iterator[None]:
    """Turn a checkpoint whose contents this version's agent can't take into a one-line
    CheckpointError saying which version wrote it."""
    try:
        yield
    except (KeyError, TypeError, ValueError, RuntimeError, UserError) as exc:
        detail = " ".join(str(exc).split()) or type(exc).__name__
        detail = detail if len(detail) <= 200 else detail[:197] + "..."
        raise CheckpointError(
            f"{path} (written by dreaming {ckpt.get('package_version', '?')}) does not match this "
            f"version's agent (dreaming {package_version()}): {detail}") from exc
