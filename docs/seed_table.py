"""The run-level table of docs/results.md: each seed's score, the cells `dreaming report` pools.

    python docs/seed_table.py RUNS... [--episodes 10] [--below 100]

One row per task and column of `dreaming report RUNS`, one column per seed: the mean of that
run's last --episodes evaluation episodes (the episodes the report's cell takes from it), then
how many of the cell's episodes scored below --below (a miss, on the catch-or-miss tasks). tests/test_results_docs.py checks the tables in the docs
against this output.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from dreaming_cli.analysis.runs import load_runs
from dreaming_cli.analysis.table import build_table


def seed_table(paths: list[Path], episodes: int = 10, below: float = 100) -> str:
    records, _ = load_runs(paths)
    table = build_table(records, episodes=episodes)
    rows = [(task, column, table.cell(task, column)) for task in table.tasks for column in table.columns]
    rows = [(task, column, cell) for task, column, cell in rows if cell is not None]
    seeds = sorted({run.run.seed for _, _, cell in rows for run in cell.runs})
    lines = [f"Each seed: the mean of its last {episodes} evaluation episodes; then how many of "
             f"the column's episodes scored below {below:g}.", "",
             "| Task | Column | " + " | ".join(f"seed {s}" for s in seeds) + f" | below {below:g} |",
             "|:--|:--|" + "--:|" * len(seeds) + "--:|"]
    for task, column, cell in rows:
        by_seed = {run.run.seed: sum(run.returns) / len(run.returns) for run in cell.runs}
        scores = [f"{by_seed[s]:.1f}" if s in by_seed else "—" for s in seeds]
        misses = f"{sum(r < below for r in cell.returns)} of {cell.episodes}"
        lines.append(f"| {task} | {column.label} | " + " | ".join(scores) + f" | {misses} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--below", type=float, default=100)
    args = parser.parse_args()
    print(seed_table(args.runs, args.episodes, args.below), end="")


if __name__ == "__main__":
    main()
