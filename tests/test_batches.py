"""Batches sampled into preallocated buffers (`training.batches.BatchLoader`): the replay's own
draws and values, in buffers made once (on CUDA, pinned: tests/test_cuda.py)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dreaming_cli.replay import Replay
from dreaming_cli.training.batches import BatchLoader
from test_replay import make_episode


@pytest.fixture
def replay(tmp_path) -> Replay:
    replay = Replay(tmp_path / "episodes")
    for i, steps in enumerate((12, 30, 9, 21)):
        replay.add_episode(make_episode(i, steps))
    return replay


@pytest.mark.parametrize("cover_edges", [False, True])
def test_the_loader_gives_what_sample_gives_with_the_same_draws(replay, cover_edges):
    loader = BatchLoader(replay, batch_size=5, seq_len=8, cover_edges=cover_edges, device=torch.device("cpu"))
    ours, theirs = np.random.default_rng(3), np.random.default_rng(3)
    buffers = None
    for _ in range(4):
        batch = loader.sample(ours)
        want = replay.sample(5, 8, theirs, cover_edges=cover_edges)
        assert batch.image.dtype == torch.uint8 and batch.action.dtype == batch.reward.dtype == torch.float32
        for key in ("image", "action", "reward"):
            np.testing.assert_array_equal(getattr(batch, key).numpy(), want[key], err_msg=key)
        pointers = [t.data_ptr() for t in (batch.image, batch.action, batch.reward)]
        assert buffers in (None, pointers)  # one set of buffers on the CPU, written in place
        buffers = pointers
    assert ours.integers(1 << 30) == theirs.integers(1 << 30)
