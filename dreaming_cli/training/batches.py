"""Training batches from the replay to the update's device, without allocating or waiting.

Each batch is sampled into buffers made once (`Replay.sample_into`). On the CPU the update reads
those buffers in place. On CUDA they are two sets of pinned host buffers, used in turn: a batch is
copied into one set of device buffers with `non_blocking`, so the copy is queued behind the update
before it and the host goes on to sample the next batch into the other set while the GPU trains.
An event per host set says when its copy is done, before that set is written again.
"""
from __future__ import annotations

import numpy as np
import torch

from dreaming_cli.agent.batch import Batch
from dreaming_cli.replay import Replay

KEYS = ("image", "action", "reward")


class BatchLoader:
    """`sample(rng)` -> a Batch on `device`, valid until the next call (its buffers are reused)."""

    def __init__(self, replay: Replay, *, batch_size: int, seq_len: int, cover_edges: bool,
                 device: torch.device):
        self.replay, self.shape, self.cover_edges = replay, (batch_size, seq_len), cover_edges
        self.device = device
        self.host: list[Batch] = []
        """The host buffers: one set on the CPU (the batch itself), two pinned sets on CUDA."""
        self._copied: list[torch.cuda.Event | None] = []
        self._device: Batch | None = None
        self._turn = 0

    def _allocate(self) -> None:
        pinned = self.device.type == "cuda"
        shapes = self.replay.item_shapes
        for _ in range(2 if pinned else 1):
            self.host.append(Batch(*(
                torch.empty((*self.shape, *shapes[key][0]), dtype=_torch_dtype(shapes[key][1]), pin_memory=pinned)
                for key in KEYS)))
            self._copied.append(None)
        if pinned:
            self._device = Batch(*(torch.empty_like(x, device=self.device) for x in self.host[0].tensors()))

    def sample(self, rng: np.random.Generator) -> Batch:
        if not self.host:
            self._allocate()
        host, copied = self.host[self._turn], self._copied[self._turn]
        if copied is not None:
            copied.synchronize()  # that copy left long ago: the wait is for the copy alone
        self.replay.sample_into(dict(zip(KEYS, (x.numpy() for x in host.tensors()))), rng,
                                cover_edges=self.cover_edges)
        if self._device is None:
            return host
        for buffer, x in zip(self._device.tensors(), host.tensors()):
            buffer.copy_(x, non_blocking=True)
        event = torch.cuda.Event()
        event.record()
        self._copied[self._turn] = event
        self._turn = (self._turn + 1) % len(self.host)
        return self._device


def _torch_dtype(dtype: np.dtype) -> torch.dtype:
    return torch.from_numpy(np.empty(0, dtype)).dtype
