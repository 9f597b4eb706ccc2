"""`dreaming tasks list|show|random|score`: the task suite as a table or JSON, and its reference scores."""
from __future__ import annotations

import dataclasses
import json

import click
from rich import box
from rich.console import Console
from rich.measure import Measurement
from rich.table import Table
from rich.text import Text

from dreaming_cli.commands import SEED
from dreaming_cli.envs import registry



@click.group()
def tasks() -> None:
    """The task suite: the paper's 15 tasks, every DeepMind Control task, and your own (--tasks-from)."""


@tasks.command("list")
@click.option("--all", "show_all", is_flag=True, help="Every DMC task too, not only the paper's.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list (for scripts).")
def list_tasks(show_all: bool, as_json: bool) -> None:
    """List the paper's 15 tasks (or all) with their action size, cameras, limits, versions."""
    infos = registry.all_tasks() if show_all else registry.paper_tasks() + registry.user_task_infos()
    if as_json:
        click.echo(json.dumps([_record(info) for info in infos], indent=2))
    else:
        _print_unsqueezed(_table(infos, show_all))


@tasks.command("show")
@click.argument("name")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON object (for scripts).")
def show_task(name: str, as_json: bool) -> None:
    """Show one task. NAME in any spelling: cup-catch, ball_in_cup-catch, finger-turn_easy."""
    record = _record(registry.resolve(name))
    if as_json:
        click.echo(json.dumps(record, indent=2))
        return
    table = Table(show_header=False, box=None)
    for key, value in record.items():
        if value is not None:
            table.add_row(Text(key, style="bold"), Text(str(value)))
    Console().print(table)


def _print_unsqueezed(table: Table) -> None:
    """Only the description wraps. A console too narrow for the other columns plus a short
    description (e.g. a pipe's 80 columns) is widened: whole lines, never truncated names."""
    console = Console()
    measured = Measurement.get(console, console.options.update_width(10_000), table)
    width = max(console.width, min(measured.minimum + 24, measured.maximum))
    (Console(width=width) if width > console.width else console).print(table)


def _record(info: registry.TaskInfo) -> dict:
    record = dataclasses.asdict(info)
    record["cameras"] = list(info.cameras)
    record["image_size"] = registry.IMAGE_SIZE
    return record


def _table(infos: list[registry.TaskInfo], show_all: bool) -> Table:
    title = "All tasks" if show_all else "The paper's 15 tasks (--all for every DMC task)"
    if any(info.suite == "user" for info in infos):
        title += ", and yours"
    table = Table(title=title, box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True)
    for header, justify in [
        ("name", "left"), ("suite", "left"), ("action\ndim", "right"), ("image", "right"),
        ("camera(s)", "left"), ("time limit\n(env steps)", "right"), ("action\nrepeat", "right"),
        ("version", "left"), ("description", "left"),
    ]:
        table.add_column(header, justify=justify, no_wrap=header != "description")
    for info in infos:
        cells = [
            info.name, info.suite, str(info.action_dim), f"{registry.IMAGE_SIZE}×{registry.IMAGE_SIZE}",
            " + ".join(str(c) for c in info.cameras), str(info.time_limit),
            str(info.action_repeat), info.version, info.description,
        ]
        table.add_row(*(Text(cell) for cell in cells))  # Text: no markup in task descriptions
    return table


@tasks.command("random")
@click.argument("name")
@click.option("--episodes", type=int, default=10, show_default=True, help="Episodes to average.")
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the env and the actions.")
@click.option("--action-repeat", type=int, default=2, show_default=True,
              help="Env steps per random action: the repeat of the runs it is compared with.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON object (for scripts).")
def random_score(name: str, episodes: int, seed: int, action_repeat: int, as_json: bool) -> None:
    """Score a uniform random policy on NAME through the training pipeline.

    The baseline that learning curves are read against. Rendering is done without shadows
    (faster); that changes the pixels, never the rewards.
    """
    import numpy as np

    from dreaming_cli.envs import gl
    from dreaming_cli.envs.factory import make_env
    from dreaming_cli.errors import UserError
    from dreaming_cli.training.episode import run_episode

    if episodes <= 0:
        raise UserError(f"--episodes must be positive, got {episodes}")
    if action_repeat <= 0:
        raise UserError(f"--action-repeat must be positive, got {action_repeat}")
    info = registry.resolve(name)
    gl.select_gl_backend()
    env = make_env(info.name, seed=seed, fast_render=True, action_repeat=action_repeat)
    rng = np.random.default_rng(seed)
    shape = env.action_spec().shape
    returns = [
        run_episode(env, lambda ts, first: rng.uniform(-1, 1, shape).astype(np.float32)).score
        for _ in range(episodes)
    ]
    result = {"task": info.name, "policy": "uniform random", "episodes": episodes, "seed": seed,
              "action_repeat": action_repeat,
              "returns": returns, "mean": float(np.mean(returns)), "std": float(np.std(returns))}
    if as_json:
        click.echo(json.dumps(result, indent=2))
    else:
        click.echo(f"{info.name}: uniform random policy {result['mean']:.1f} ± {result['std']:.1f} "
                   f"over {episodes} episodes (seed {seed}, action repeat {action_repeat})")


@tasks.command("score")
@click.argument("name")
@click.option("--policy", type=click.Choice(["random", "oracle"]), default="random", show_default=True,
              help="oracle: the scripted expert of ur5-reach and connector-insert (true state).")
@click.option("--episodes", type=int, default=10, show_default=True, help="Episodes to average.")
@click.option("--seed", type=SEED, default=0, show_default=True,
              help="Env seed of the first episode; episode i has seed S+i.")
@click.option("--action-repeat", type=int, default=1, show_default=True,
              help="Env steps per decision, as a run's action repeat (the cpu preset's is 8).")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON object (for scripts).")
def score_task(name: str, policy: str, episodes: int, seed: int, action_repeat: int,
               as_json: bool) -> None:
    """Score a scripted policy on the bare task NAME: the reference scores of docs/tasks.md.

    Episodes of 1000 env steps without pixels; the policy decides every `--action-repeat` env
    steps (default: every step) and its action is held in between; the oracle is told the
    repeat. `tasks random` instead scores through the training pipeline.
    """
    import numpy as np

    from dreaming_cli.envs import gl
    from dreaming_cli.errors import UserError
    from dreaming_cli.tasks.scores import score

    if episodes <= 0:
        raise UserError(f"--episodes must be positive, got {episodes}")
    if not 0 <= seed <= 2**32 - episodes:
        raise UserError(f"--seed must be in [0, 2**32 - episodes], got {seed}")
    info = registry.resolve(name)
    gl.select_gl_backend()
    returns = score(info.name, policy, episodes=episodes, seed=seed, action_repeat=action_repeat)
    result = {"task": info.name, "version": info.version, "policy": policy, "episodes": episodes,
              "seeds": [seed, seed + episodes - 1], "action_repeat": action_repeat,
              "returns": returns, "mean": float(np.mean(returns)), "std": float(np.std(returns))}
    if as_json:
        click.echo(json.dumps(result, indent=2))
    else:
        seeds = f"seed {seed}" if episodes == 1 else f"seeds {seed}–{seed + episodes - 1}"
        click.echo(f"{info.name}: {policy} policy {result['mean']:.1f} ± {result['std']:.1f} over "
                   f"{episodes} episode{'s' * (episodes > 1)} ({seeds}, 1000 env steps each"
                   + (f", action repeat {action_repeat})" if action_repeat > 1 else ")"))


@tasks.command("check")
@click.argument("name")
def check_task(name: str) -> None:
    """Put NAME through the checks every built-in task passes: specs, an episode, seeding, bad
    actions (real physics and rendering, a few seconds). Exit code 1 when one fails."""
    from dreaming_cli.envs import contract, gl

    info = registry.resolve(name)
    gl.select_gl_backend()
    results = contract.check_task(info.name)
    for result in results:
        mark = "ok  " if result.passed else "FAIL"
        click.echo(f"{mark} {result.name}" + (f": {result.detail}" if result.detail else ""))
    failed = sum(not r.passed for r in results)
    click.echo(f"{info.name}: {len(results) - failed} of {len(results)} checks passed")
    if failed:
        raise SystemExit(1)
