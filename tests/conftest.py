"""Suite-wide settings: one torch thread per test process (2-core machines: threads fighting
over the cores made the math tests 8× slower), and headless GL chosen as the CLI would."""
import pytest
import torch

from dreaming_cli.envs import gl


def pytest_configure(config: pytest.Config) -> None:
    torch.set_num_threads(1)
    gl.select_gl_backend()
