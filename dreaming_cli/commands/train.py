"""`dreaming train TASK`: build the config, check the run directory, build the run's parts and
hand them to the training loop, which runs (or resumes) it."""
from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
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


@contextlib.contextmanager
def built_trainer(cfg: Config, run: RunDir) -> Iterator[Trainer]:
    """The run's parts, built from the config, handed to the loop: the device (and the process's
    settings for it), the agent, an env factory, the replay, the checkpoints and the logger,
    which is closed after. The caller holds the run's lock."""
    import torch

    from dreaming_cli.agent.build import build_agent
    from dreaming_cli.device import configure_process, resolve_device
    from dreaming_cli.envs import gl, registry
    from dreaming_cli.envs.from_config import env_factory
    from dreaming_cli.replay import Replay
    from dreaming_cli.training.checkpoint import CheckpointDir
    from dreaming_cli.training.metrics import MetricsLogger
    from dreaming_cli.training.schedule import Schedule
    from dreaming_cli.training.trainer import Trainer

    device = resolve_device(cfg.device)
    if device.type == "cuda":  # before any env renders, so the env workers inherit it too
        gl.follow_cuda_device(device.index if device.index is not None else torch.cuda.current_device())
    configure_process(device, threads=cfg.train.threads,
                      keep_freed_memory=cfg.train.retain_freed_memory, tf32=cfg.train.tf32)
    torch.manual_seed(cfg.seed)
    action_dim = registry.resolve(cfg.task).action_dim
    agent = build_agent(cfg, action_dim=action_dim, device=device)
    run.remove_stale_temp_files()
    with MetricsLogger(run.root) as logger:
        yield Trainer(
            agent=agent, make_env=env_factory(cfg), envs=cfg.train.envs,
            replay=Replay(run.episodes, action_dim=action_dim),
            checkpoints=CheckpointDir(run.checkpoints, keep=cfg.train.keep_checkpoints or None),
            logger=logger, schedule=Schedule.from_config(cfg), seed=cfg.seed, graph=cfg.train.graph,
            metadata={"config": to_dict(cfg), "action_dim": action_dim},
            measure=cost_measurer(cfg, device, action_dim))


MEASURE_SEED_OFFSET = 20_000
"""The env that times collection before a run has the run's seed + this: none of the run's own."""


def cost_measurer(cfg: Config, device, action_dim: int):
    """What `Trainer.measure` calls before the first episode: on the CPU, a run with
    `timing.MEASURE_MIN_UPDATES` or more to go times two updates and a few env steps on an agent
    and an env of its own, and prints what the whole of it will cost.

    Why a second agent and env, not the run's own first updates: the estimate is for deciding
    whether to start at all (a `paper` run on a CPU takes days), so it must come before the
    prefill, which alone takes minutes to hours; and timing an update on the run's own agent
    would step its weights and optimiser, and an env of its own would draw from its seeds, so the
    run would no longer be the one its seed names. The throwaway pair costs a few seconds."""
    import dataclasses

    from dreaming_cli.agent.build import build_agent
    from dreaming_cli.envs.from_config import env_from_config
    from dreaming_cli.training import cost, timing

    def measure(work: cost.Work, console) -> cost.Rates | None:
        if not timing.should_measure(device, work):
            return None
        t = cfg.train
        console.print(f"{cost.count(work.updates)} updates to go on the CPU: timing two, and "
                      f"{2 * timing.AGENT_STEPS} agent steps ...", highlight=False, soft_wrap=True)
        # A compiled update would time the compilation; the CPU runs faster without it anyway.
        plain = dataclasses.replace(cfg, train=dataclasses.replace(t, compile=False))
        rates = timing.measure(
            lambda: build_agent(plain, action_dim=action_dim, device=device),
            lambda: env_from_config(cfg, seed=cfg.seed + MEASURE_SEED_OFFSET),
            batch_size=t.batch_size, seq_len=t.seq_len, action_repeat=cfg.env.action_repeat)
        for line in cost.describe(work, rates, envs=t.envs):
            console.print(line, highlight=False, soft_wrap=True)  # one line in a log too
        return rates

    return measure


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
