"""The README's task table: the paper's 15 tasks, and how many committed runs each has.

    python docs/task_table.py [RESULTS]

One row per task of `dreaming tasks list`, in its order: the suite, the action size, what the
task is, and the run directories under RESULTS (default results/) that trained it.
tests/test_results_docs.py checks the README's table against this output.
"""
from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from dreaming_cli.analysis.runs import find_run_dirs, read_run
from dreaming_cli.envs import registry


def task_table(results: Path) -> str:
    runs = Counter(read_run(path).task for path in find_run_dirs(results))
    lines = ["| Task | Suite | Actions | What | Runs in results/ |", "|:--|:--|--:|:--|--:|"]
    for name in registry.paper_task_names():
        info = registry.resolve(name)
        lines.append(f"| `{name}` | {info.suite} | {info.action_dim} | {info.description} | "
                     f"{runs.get(name, 0) or '—'} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="?", type=Path, default=Path("results"))
    print(task_table(parser.parse_args().results), end="")


if __name__ == "__main__":
    main()
