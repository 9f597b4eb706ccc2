"""Suite-wide settings:
- one torch thread per test process, and per process a test starts (OMP_NUM_THREADS and
  MKL_NUM_THREADS, which the CLI's runs and the benchmarks inherit): on 2-core machines threads
  fighting over the cores made the math tests 8× slower, and a smoke run in a subprocess beside
  the other worker took 37 s at torch's default of two threads, 19 s at one;
- headless GL chosen as the CLI would;
- the `cuda` mark (pyproject.toml) skipped where torch sees no CUDA device;
- benchmarks/ importable (it is not installed: the repo root is appended, so the installed
  dreaming_cli still comes first; here once, not in each test file, so no test depends on which
  file its worker collected first)."""
import os
import sys
from pathlib import Path

import pytest
import torch

from dreaming_cli.envs import gl

sys.path.append(str(Path(__file__).resolve().parents[1]))


def pytest_configure(config: pytest.Config) -> None:
    torch.set_num_threads(1)
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # what subprocesses inherit
        os.environ[name] = "1"
    gl.select_gl_backend()


# The files that take longest (`pytest -v -n 2 --dist loadfile --durations=0` says which),
# longest first, the rest after them in their usual order. Under
# `--no-loadscope-reorder` (the README's test command) xdist hands files to its workers in this
# order, so both workers end together instead of one running a long file alone at the end.
LONGEST_FILES_FIRST = (
    "test_train_cli.py", "test_sweep.py", "test_agent_update.py", "test_crash_resume.py",
    "test_bad_input.py", "test_envs.py", "test_parallel.py", "test_gpu_check.py",
    "test_analysis.py", "test_video.py", "test_fourth_objective.py", "test_tasks_cli.py",
    "test_env_contract.py",
)


def longest_files_first(items: list[pytest.Item]) -> None:
    def rank(item: pytest.Item) -> int:
        name = item.path.name
        return LONGEST_FILES_FIRST.index(name) if name in LONGEST_FILES_FIRST else len(LONGEST_FILES_FIRST)

    items.sort(key=rank)  # stable: each file's tests keep their order, and stay together


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    longest_files_first(items)
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA device (torch.cuda.is_available() is False)")
    for item in items:
        if "cuda" in item.keywords:
            item.add_marker(skip)
