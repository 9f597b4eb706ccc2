"""`dreaming train TASK`: build the config, check the run directory, build the run's parts and
hand them to the training loop, which runs (or resumes) it."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import click

from dreaming_cli import methods as objectives
from dreaming_cli.commands import SEED
from dreaming_cli.config import (
    ABSENT_MEANS, AUGMENTS, CONTRAST_DYNAMICS, Config, build_config, drop_retired, flatten, from_dict,
    parse_overrides, to_dict,
)
from dreaming_cli.errors import ConfigError, UserError
from dreaming_cli.presets import PRESETS
from dreaming_cli.training.run_dir import RunDir, default_run_dir

if TYPE_CHECKING:
    from dreaming_cli.training.trainer import Trainer


MAY_CHANGE_ON_RESUME = ("train.steps", "device", "train.threads")
"""A larger `train.steps` extends a run; a run may resume on another device, or machine."""


def _check_same_run(saved: dict, new: dict, run_root: Path) -> None:
    """A run directory resumes only the run it holds (up to MAY_CHANGE_ON_RESUME). A key its
    config.json lacks was added to the code after the run started, and reads as the behaviour
    the run had: its default (`train.envs`: 1) or its entry in ABSENT_MEANS."""
    a, b = {**flatten(to_dict(Config())), **ABSENT_MEANS, **drop_retired(flatten(saved))}, flatten(new)
    differ = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k) and k not in MAY_CHANGE_ON_RESUME)
    if differ:
        raise ConfigError(
            f"{run_root} holds a run with a different config ({', '.join(differ[:5])}); "
            "pass another --logdir or the same options to resume it")


def _saved_config(run: RunDir) -> dict:
    try:
        saved = json.loads(run.config.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{run.config} cannot be read ({exc}), so the run there cannot be "
                          "checked or resumed; pass another --logdir") from None
    if not isinstance(saved, dict):
        raise ConfigError(f"{run.config} is no run config (a JSON {type(saved).__name__}); pass another --logdir")
    return saved


def _logdir(ctx: click.Context, param: click.Parameter, value: str | None) -> Path | None:
    """--logdir as a Path; an empty one (which a Path reads as the current folder) is refused."""
    if value is None:
        return None
    if not value.strip():
        raise ConfigError("--logdir is empty; name the run directory (default runs/TASK/METHOD/seedS)")
    return Path(value)


def _is_run_config(saved: dict) -> bool:
    """What `dreaming train` writes first: a start that failed before its first episode leaves it
    alone, and the next start may take its place; any other config.json is someone else's."""
    objective = saved.get("objective")
    return "task" in saved and isinstance(objective, dict) and "method" in objective


@click.command()
@click.argument("task")
@click.option("--method", type=click.Choice(objectives.names()), default=None, help=f"Representation objective (default: {objectives.DEFAULT}).")
@click.option("--steps", type=int, default=None, help="Total env steps (action repeat included).")
@click.option("--seed", type=SEED, default=None, help="Seed of env, networks and replay sampling.")
@click.option("--preset", type=click.Choice(list(PRESETS)), default="paper", show_default=True, help="Named config preset.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a config value, e.g. train.batch_size=16 (every key: `dreaming config show`). Repeatable.")
@click.option("--contrast-dynamics", type=click.Choice(CONTRAST_DYNAMICS), default=None, help="Ablation: dynamics inside J_NCE_k.")
@click.option("--augment", type=click.Choice(AUGMENTS), default=None, help="Ablation: image augmentation.")
@click.option("--overshoot", type=int, default=None, help="Ablation: overshooting distance K.")
@click.option("--logdir", type=click.Path(), default=None, callback=_logdir,
              help="Run directory (default runs/TASK/METHOD/seedS).")
@click.option("--device", default=None, help="cuda, cuda:N, cpu or auto (default: CUDA when present).")
def train(task, method, steps, seed, preset, overrides, contrast_dynamics, augment, overshoot, logdir, device):
    """Train an agent on TASK (see `dreaming tasks list`)."""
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
    from dreaming_cli.device import resolve_device

    device = resolve_device(cfg.device)
    if cfg.train.graph and device.type != "cuda":
        raise ConfigError("train.graph replays each update as a CUDA graph and needs a CUDA device; "
                          f"this run's is {device}")
    if run.config.exists() and not run.has_progress() and not _is_run_config(_saved_config(run)):
        raise ConfigError(f"{run.config} is not a dreaming run's config, and a run would write over it; "
                          "pass another --logdir")
    fileio.check_writable(run.root)
    with fileio.exclusive_lock(run.lock, f"Run directory {run.root}"):
        if run.config.exists() and run.has_progress():
            _check_same_run(_saved_config(run), to_dict(cfg), run.root)
        from_dict(to_dict(cfg))  # the merged config must round-trip before anything runs
        _train(cfg, run, preset)


def niceness_note(niceness: int) -> str | None:
    """A line for a run started at a lowered CPU priority (`nice`, or a Ray worker's 15):
    its updates then wait for every other busy process on the machine."""
    if niceness <= 0:
        return None
    return (f"this run has CPU priority nice {niceness}: any other busy process on the machine "
            "runs first (start it without `nice` to give it its share)")


def record_provenance(cfg: Config, run: RunDir, trainer: Trainer, *, resuming: bool, console) -> None:
    """Append what this start runs on to the run's provenance.jsonl; on a CUDA device with a
    software GL renderer, say that rendering runs on the CPU."""
    from dreaming_cli import provenance

    latest = trainer.checkpoints.latest()
    entry = provenance.collect(device=trainer.agent.device, amp=cfg.train.amp,
                               event="resume" if resuming else "start",
                               checkpoint=latest.name if latest is not None else None)
    provenance.append(run.root, entry)
    gl = entry["gl"]
    if trainer.agent.device.type == "cuda" and provenance.is_software_renderer(gl):
        console.print(f"rendering runs on the CPU: the GL renderer is {gl.get('renderer')!r} "
                      "(a software renderer); give the container the GPU's graphics capability "
                      "(NVIDIA_DRIVER_CAPABILITIES must include graphics) to render on the GPU", highlight=False, soft_wrap=True)


def save_config(cfg: Config, run: RunDir) -> None:
    from dreaming_cli import fileio

    text = json.dumps(to_dict(cfg), indent=2).encode()
    fileio.atomic_write(run.config, lambda f: f.write(text))


def _train(cfg: Config, run: RunDir, preset: str) -> None:
    from rich.console import Console

    console = Console(stderr=True)
    resuming = run.has_progress()
    save_config(cfg, run)
    console.print(f"[bold]dreaming[/] {cfg.objective.method} on {cfg.task}, seed {cfg.seed}, "
                  f"preset {preset} -> {run.root}", highlight=False)
    from dreaming_cli.parts import built_trainer

    with built_trainer(cfg, run) as trainer:
        console.print(f"device {trainer.agent.device}, replay in {run.episodes}", highlight=False)
        note = niceness_note(os.nice(0))
        if note:
            console.print(note, highlight=False, soft_wrap=True)
        record_provenance(cfg, run, trainer, resuming=resuming, console=console)
        already = trainer.already_finished()
        try:
            counters = trainer.run_training(console)
        except OSError as exc:  # disk full, folder removed: the last checkpoint and episodes stand
            raise UserError(
                f"Writing to {run.root} failed ({exc.strerror or exc}); nothing already written "
                "was changed. Free space (or fix the folder) and rerun the same command to resume."
            ) from exc
    latest = trainer.checkpoints.latest()
    if already:
        console.print(f"{run.root} already finished at {counters.step} env steps (pass a larger "
                      f"--steps to extend it); checkpoint {latest}", highlight=False)
    else:
        console.print(f"done: {counters.step} env steps, {counters.episodes} episodes, final eval "
                      f"return {trainer.last['eval/return']:.1f}; checkpoint {latest}", highlight=False)
