"""`dreaming sweep GRID.toml`: every run of a tasks × methods × seeds grid, each `dreaming train`
in its own process; finished runs are skipped, unfinished ones resumed."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from dreaming_cli.errors import UserError


@click.command()
@click.argument("grid", type=click.Path(path_type=Path))
@click.option("--backend", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local: a pool of --workers runs on this machine; ray: each run a Ray task.")
@click.option("--workers", type=int, default=None,
              help="Runs at a time (local default 1; ray default: as many as the cluster admits).")
@click.option("--root", type=click.Path(path_type=Path), default=Path("runs"), show_default=True,
              help="Run directories go to ROOT/TASK/METHOD[-VARIANT]/seedS.")
@click.option("--address", default=None,
              help="ray: the cluster to connect to (e.g. auto, ray://host:10001); default: start a local instance.")
@click.option("--only", "only", multiple=True, metavar="PATTERN",
              help="Run only the runs whose name TASK/METHOD[-VARIANT]/seedS matches PATTERN (shell "
                   "wildcards, e.g. 'ur5-reach/*' or '*/seed0'); repeatable. The grid's other runs are "
                   "left as they are.")
@click.option("--dry-run", is_flag=True, help="List the runs and what would happen to each; run nothing.")
def sweep(grid, backend, workers, root, address, only, dry_run):
    """Run the grid of GRID (a TOML file: see sweeps/paper.toml) and print a summary table."""
    if workers is not None and workers < 1:
        raise UserError(f"--workers must be at least 1, got {workers}")
    if address and backend != "ray":
        raise UserError("--address is for --backend ray")
    from rich.console import Console

    from dreaming_cli.sweep.grid import load_sweep
    from dreaming_cli.sweep.launch import (
        RunResult,
        command,
        run_local,
        run_ray,
        run_state,
        thread_env,
        to_run,
        torch_threads,
    )

    plan = load_sweep(grid, root)
    if only:
        plan = plan.select(only)
    states = {spec: run_state(spec) for spec in plan.runs}
    todo = to_run(plan.runs, states)
    if backend == "local":
        workers = workers or 1
        threads = max(1, int(plan.cpus_per_run or (os.cpu_count() or 1) / workers))
        each = torch_threads(thread_env(os.environ, threads))
        where = f"local, {workers} at a time, {each} torch thread{'s' * (each != 1)} each, on {os.cpu_count()} CPUs"
    else:
        where = backend
    console = Console()
    if dry_run:
        _print_wide(console, _plan_table(plan.runs, states))
        if plan.runs:
            console.print("e.g. " + " ".join(command(plan.runs[0])), highlight=False, soft_wrap=True)
        console.print(f"{len(todo)} of {len(plan.runs)} runs to run on {where}; nothing started (--dry-run)",
                      highlight=False)
        return
    skipped = [spec for spec in plan.runs if spec not in todo]
    err = Console(stderr=True)
    err.print(f"sweep {grid}: {len(plan.runs)} runs, {len(skipped)} already finished, "
              f"{len(todo)} to run on {where}", highlight=False)
    done = [0]

    def report(result) -> None:
        done[0] += 1
        code = "" if result.exit_code is None else f" (exit {result.exit_code})"
        err.print(f"[{done[0]}/{len(todo)}] {result.spec.name}: {result.status}{code} "
                  f"in {result.seconds:.0f} s {result.error}".rstrip(), highlight=False)

    if backend == "local":
        results = run_local(todo, workers=workers, threads=threads, report=report) if todo else []
    else:
        cpus = plan.cpus_per_run if plan.cpus_per_run is not None else 1
        local_cpus = max(1, round(workers * cpus)) if workers and not address else None
        results = run_ray(todo, address=address, workers=workers, cpus=cpus,
                          gpus=plan.gpus_per_run, report=report, local_cpus=local_cpus) if todo else []
    by_spec = {r.spec: r for r in results}
    ordered = [by_spec.get(spec) or RunResult(spec, "skipped") for spec in plan.runs]
    _print_wide(console, _summary_table(ordered))
    failed = [r for r in ordered if r.status == "failed"]
    if failed:
        err.print(f"{len(failed)} of {len(ordered)} runs failed; see their {failed[0].spec.logdir / 'train.log'} "
                  "(and the others'). Rerun the sweep to resume them.", highlight=False)
        sys.exit(1)


def _print_wide(console, table) -> None:
    """Whole run names even where the console is narrow (a pipe's 80 columns): widen it."""
    from rich.console import Console
    from rich.measure import Measurement

    need = Measurement.get(console, console.options.update_width(10_000), table).maximum
    (Console(width=need) if need > console.width else console).print(table)


def _plan_table(runs, states):
    from rich.table import Table

    table = Table(title="sweep plan")
    for name in ("run", "steps", "on disk", "action"):
        table.add_column(name, justify="right" if name == "steps" else "left")
    action = {"new": "run", "partial": "resume", "finished": "skip"}
    for spec in runs:
        state = states[spec]
        table.add_row(spec.name, str(spec.steps), state.describe(), action[state.kind])
    return table


def _summary_table(results):
    from rich.table import Table

    from dreaming_cli.sweep.launch import final_eval

    table = Table(title="sweep summary")
    for name in ("run", "status", "exit", "time", "final eval"):
        table.add_column(name, justify="right" if name in ("exit", "time") else "left")
    style = {"finished": "green", "skipped": "dim", "failed": "bold red"}
    for r in results:
        code = "" if r.exit_code is None else str(r.exit_code)
        seconds = f"{r.seconds:.0f} s" if r.status != "skipped" else ""
        table.add_row(r.spec.name, f"[{style[r.status]}]{r.status}[/]", code, seconds, final_eval(r.spec.logdir))
    return table
