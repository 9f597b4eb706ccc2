"""`dreaming train TASK`: build the config, check the run directory, run (or resume) training."""
from __future__ import annotations

import json
from pathlib import Path

import click

from dreaming_cli.commands import SEED
from dreaming_cli.config import (
    METHODS, PRESETS, Config, build_config, flatten, from_dict, parse_overrides, to_dict,
)
from dreaming_cli.errors import ConfigError, UserError
from dreaming_cli.training.run_dir import RunDir, default_run_dir


MAY_CHANGE_ON_RESUME = ("train.steps", "device")
"""A larger `train.steps` extends a run; a run may resume on another device."""


def _check_same_run(saved: dict, new: dict, run_root: Path) -> None:
    """A run directory resumes only the run it holds (up to MAY_CHANGE_ON_RESUME)."""
    a, b = flatten(saved), flatten(new)
    differ = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k) and k not in MAY_CHANGE_ON_RESUME)
    if differ:
        raise ConfigError(
            f"{run_root} holds a run with a different config ({', '.join(differ[:5])}); "
            "pass another --logdir or the same options to resume it")


@click.command()
@click.argument("task")
@click.option("--method", type=click.Choice(METHODS), default=None, help="Representation objective (default: dreaming).")
@click.option("--steps", type=int, default=None, help="Total env steps (action repeat included).")
@click.option("--seed", type=SEED, default=None, help="Seed of env, networks and replay sampling.")
@click.option("--preset", type=click.Choice(list(PRESETS)), default="paper", show_default=True, help="Named config preset.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a config value, e.g. train.batch_size=16 (every key: `dreaming config show`). Repeatable.")
@click.option("--contrast-dynamics", type=click.Choice(["linear", "shared"]), default=None, help="Ablation: dynamics inside J_NCE_k.")
@click.option("--augment", type=click.Choice(["crop", "none", "jitter", "crop+jitter"]), default=None, help="Ablation: image augmentation.")
@click.option("--overshoot", type=int, default=None, help="Ablation: overshooting distance K.")
@click.option("--logdir", type=click.Path(path_type=Path), default=None, help="Run directory (default runs/TASK/METHOD/seedS).")
@click.option("--device", default=None, help="cuda, cuda:N, cpu or auto (default: CUDA when present).")
def train(task, method, steps, seed, preset, overrides, contrast_dynamics, augment, overshoot, logdir, device):
    """Train an agent on TASK (see `dreaming tasks list`).

    Every config key --set takes, with its value under a preset and what it means:
    `dreaming config show [--preset P] [--set KEY=VALUE]...`. On a CPU, a run of 1 000 updates
    or more first measures one update and the collection speed and prints its estimated wall
    clock; `--preset cpu` is the one that learns on a CPU within an hour.
    """
    from dreaming_cli import fileio
    from dreaming_cli.envs import gl, registry

    info = registry.resolve(task)
    if steps is not None and steps <= 0:
        raise ConfigError(f"--steps must be positive, got {steps}")
    top = {"task": info.name, "seed": seed, "device": device, "train.steps": steps,
           "objective.method": method, "objective.contrast_dynamics": contrast_dynamics,
           "objective.augment": augment, "objective.overshoot": overshoot}
    cfg = build_config(preset, parse_overrides(overrides), **top)
    root = logdir or default_run_dir(Path("runs"), cfg.task, cfg.objective.method, cfg.seed)
    run = RunDir(root)
    gl.select_gl_backend()  # the checks that write nothing come before the first write
    from dreaming_cli.training.trainer import resolve_device

    resolve_device(cfg.device)
    fileio.check_writable(run.root)
    with fileio.exclusive_lock(run.lock, f"Run directory {run.root}"):
        if run.config.exists():
            _check_same_run(json.loads(run.config.read_text()), to_dict(cfg), run.root)
            from_dict(to_dict(cfg))  # the merged config must round-trip before anything runs
        _train(cfg, run, preset)


def _train(cfg: Config, run: RunDir, preset: str) -> None:
    from rich.console import Console

    from dreaming_cli.training.trainer import Trainer, save_config

    console = Console(stderr=True)
    save_config(cfg, run)
    console.print(f"[bold]dreaming[/] {cfg.objective.method} on {cfg.task}, seed {cfg.seed}, "
                  f"preset {preset} -> {run.root}", highlight=False)
    trainer = Trainer(cfg, run)
    console.print(f"device {trainer.device}, replay in {run.episodes}", highlight=False)
    already = trainer.already_finished()
    try:
        counters = trainer.run_training(console)
    except OSError as exc:  # disk full, folder removed: the last checkpoint and episodes stand
        raise UserError(
            f"Writing to {run.root} failed ({exc.strerror or exc}); nothing already written was "
            "changed. Free space (or fix the folder) and rerun the same command to resume."
        ) from exc
    latest = trainer.checkpoints.latest()
    if already:
        console.print(f"{run.root} already finished at {counters.step} env steps (pass a larger "
                      f"--steps to extend it); checkpoint {latest}", highlight=False)
    else:
        console.print(f"done: {counters.step} env steps, {counters.episodes} episodes, final eval "
                      f"return {trainer.last['eval/return']:.1f}; checkpoint {latest}", highlight=False)
