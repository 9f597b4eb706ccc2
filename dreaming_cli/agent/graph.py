"""`train.graph`: the whole update (forward, backward, gradient clipping, Adam) replayed as one
CUDA graph, so that the host issues one launch an update instead of ~10k operators.

An update takes the same path every time for a given (train_actor, train_probe), so each such
pair is captured once, after `WARMUP` eager updates of its own on a side stream (cuDNN's
autotuner and the allocator settle there; they are real updates, counted and returned as any).
A graph reads its batch from static buffers (the batch is copied in) and writes its metrics into
static outputs (cloned out). What a graph needs of the update, and the update provides:
no host sync (docs/method.md §9), Adam with `capturable` state on the device (`Agent`'s
`capturable`), random numbers from the CUDA generator (torch registers it with the graph, so
every replay draws afresh) — which is why the crops draw their origins on the device under
`train.graph` (`DreamingObjective`'s `device_crops`): origins drawn on the host would be frozen
into the graph — and autocast without its weight cache (`Agent`'s `graph` flag).
CUDA only: `dreaming train` refuses `train.graph` on the CPU in one line.
"""
from __future__ import annotations

import torch

from dreaming_cli.agent.agent import Agent
from dreaming_cli.agent.batch import Batch

WARMUP = 3
"""Eager updates of each (train_actor, train_probe) before it is captured."""


class GraphedUpdate:
    """Callable as `Agent.update(batch, *, train_actor, train_probe)`, for an agent on CUDA."""

    def __init__(self, agent: Agent, *, warmup: int = WARMUP):
        if agent.device.type != "cuda":
            raise ValueError(f"train.graph needs the agent on a CUDA device, not {agent.device}")
        self.agent, self.warmup = agent, warmup
        self.static: Batch | None = None
        self.graphs: dict[tuple[bool, bool], tuple[torch.cuda.CUDAGraph, dict[str, torch.Tensor]]] = {}
        self.eager_calls: dict[tuple[bool, bool], int] = {}
        self.stream = torch.cuda.Stream(device=agent.device)

    def __call__(self, batch: Batch, *, train_actor: bool = True, train_probe: bool = True) -> dict[str, torch.Tensor]:
        key = (train_actor, train_probe)
        if self.static is None:
            self.static = Batch(*(torch.empty_like(x) for x in batch.tensors()))
        for buffer, x in zip(self.static.tensors(), batch.tensors()):
            buffer.copy_(x, non_blocking=True)
        if key in self.graphs:
            graph, outputs = self.graphs[key]
            graph.replay()
            return {k: v.clone() for k, v in outputs.items()}
        if self.eager_calls.get(key, 0) < self.warmup:
            self.eager_calls[key] = self.eager_calls.get(key, 0) + 1
            return self._on_side_stream(key)
        graph = torch.cuda.CUDAGraph()
        current = torch.cuda.current_stream(self.agent.device)
        self.stream.wait_stream(current)
        with torch.cuda.graph(graph, stream=self.stream):  # a memory pool of its own
            outputs = self.agent.update(self.static, train_actor=train_actor, train_probe=train_probe)
        current.wait_stream(self.stream)
        self.graphs[key] = (graph, outputs)
        graph.replay()  # capture ran nothing: this call's update is the first replay
        return {k: v.clone() for k, v in outputs.items()}

    def _on_side_stream(self, key: tuple[bool, bool]) -> dict[str, torch.Tensor]:
        current = torch.cuda.current_stream(self.agent.device)
        self.stream.wait_stream(current)
        with torch.cuda.stream(self.stream):
            metrics = self.agent.update(self.static, train_actor=key[0], train_probe=key[1])
        current.wait_stream(self.stream)
        return metrics
