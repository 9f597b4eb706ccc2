"""Old runs stay usable: a smoke-preset checkpoint of every method, written by the code of commit
e2d4194 (`fixtures/legacy/write_fixtures.py`), loads into today's code and computes what that
code computed on a fixed batch: world-model losses, the three policies' actions, and one full
update's metrics and resulting parameters (to float tolerance)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from legacy_observations import observe

from dreaming_cli.training.restore import restore_agent

FIXTURES = Path(__file__).parent / "fixtures" / "legacy"
EXPECTED = json.loads((FIXTURES / "expected.json").read_text())


def assert_close(got, want, where: str) -> None:
    if isinstance(want, dict):
        assert sorted(got) == sorted(want), where
        for key in want:
            assert_close(got[key], want[key], f"{where}/{key}")
    elif isinstance(want, list):
        assert len(got) == len(want), where
        for i, (a, b) in enumerate(zip(got, want)):
            assert_close(a, b, f"{where}[{i}]")
    else:
        assert got == pytest.approx(want, rel=1e-4, abs=1e-5), where


@pytest.mark.parametrize("method", sorted(EXPECTED))
def test_a_checkpoint_of_the_old_code_computes_what_it_computed(method):
    restored = restore_agent(FIXTURES / f"{method}.pt", device=torch.device("cpu"))
    assert restored.cfg.objective.method == method
    got = observe(restored.agent, restored.cfg, action_dim=int(restored.checkpoint["action_dim"]))
    assert_close(got, EXPECTED[method], method)
