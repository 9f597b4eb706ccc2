"""`dreaming eval CKPT`: score a checkpoint's policy (its evaluation action, or --action) over N episodes."""
from __future__ import annotations

import json
from pathlib import Path

import click

from dreaming_cli.commands import SEED
from dreaming_cli.config import EVAL_ACTIONS
from dreaming_cli.errors import UserError


@click.command("eval")
@click.argument("checkpoint", type=click.Path(path_type=Path))
@click.option("--episodes", type=int, default=10, show_default=True, help="Evaluation episodes.")
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the evaluation env.")
@click.option("--json", "json_path", type=click.Path(path_type=Path), default=None, help="Also write the scores to this JSON file.")
@click.option("--device", default="auto", show_default=True, help="cuda, cuda:N, cpu or auto.")
@click.option("--action", type=click.Choice(["run", *EVAL_ACTIONS, "explore"]), default="run",
              show_default=True,
              help="The policy scored: the run's own `train.eval_action` (run); tanh of the actor's mean "
                   "(mean); Dreamer v1's likeliest of 100 draws (sample-mode); or the training episodes' "
                   "policy, an actor sample plus `train.expl_noise` (explore).")
def eval_command(checkpoint, episodes, seed, json_path, device, action):
    """Score CHECKPOINT: undiscounted returns of its evaluation action (--action)."""
    if episodes <= 0:
        raise UserError(f"--episodes must be positive, got {episodes}")
    from dreaming_cli import fileio
    from dreaming_cli.config import check_device_name
    from dreaming_cli.training.checkpoint_path import check_checkpoint_path

    # Everything the arguments alone decide, before importing torch (seconds): a typo answers at once.
    check_device_name(device)
    if json_path is not None:
        fileio.check_output_file(json_path, "--json")
    check_checkpoint_path(checkpoint)
    from dreaming_cli.envs import gl

    gl.select_gl_backend()
    import numpy as np
    import torch
    from rich.console import Console
    from rich.table import Table

    from dreaming_cli.device import resolve_device
    from dreaming_cli.parts import env_from_config
    from dreaming_cli.training.episode import evaluate
    from dreaming_cli.training.restore import restore_agent

    torch.manual_seed(seed)
    restored = restore_agent(checkpoint, device=resolve_device(device))
    cfg = restored.cfg
    if action not in ("run", "explore"):
        restored.agent.eval_action = action
    action = cfg.train.eval_action if action == "run" else action
    env = env_from_config(cfg, seed=seed)
    returns = evaluate(restored.agent, env, episodes, explore=action == "explore")
    step = int(restored.checkpoint["counters"]["step"])
    table = Table(title=f"{cfg.task} · {cfg.objective.method} · step {step} · {action}", caption=str(checkpoint))
    table.add_column("episode", justify="right")
    table.add_column("return", justify="right")
    for i, value in enumerate(returns):
        table.add_row(str(i), f"{value:.1f}")
    mean, std = float(np.mean(returns)), float(np.std(returns))
    table.add_section()
    table.add_row("mean ± std", f"{mean:.1f} ± {std:.1f}")
    Console().print(table)
    if json_path is not None:
        result = {"returns": returns, "mean": mean, "std": std, "episodes": episodes, "seed": seed,
                  "task": cfg.task, "method": cfg.objective.method, "step": step, "action": action,
                  "checkpoint": str(checkpoint)}
        text = json.dumps(result, indent=2).encode()
        fileio.atomic_write(json_path, lambda f: f.write(text))
