"""Suite-wide settings: one torch thread per test process (2-core machines: threads fighting
over the cores made the math tests 8× slower), headless GL chosen as the CLI would, and the
`cuda` mark (pyproject.toml) skipped where torch sees no CUDA device, and benchmarks/ importable
(it is not installed: the repo root is appended, so the installed dreaming_cli still comes first;
here once, not in each test file, so no test depends on which file its worker collected first)."""
import sys
from pathlib import Path

import pytest
import torch

from dreaming_cli.envs import gl

sys.path.append(str(Path(__file__).resolve().parents[1]))


def pytest_configure(config: pytest.Config) -> None:
    torch.set_num_threads(1)
    gl.select_gl_backend()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA device (torch.cuda.is_available() is False)")
    for item in items:
        if "cuda" in item.keywords:
            item.add_marker(skip)
