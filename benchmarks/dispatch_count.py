"""Operators dispatched per update: the host's share of an update, counted, not timed.

    python -m benchmarks.dispatch_count [--preset paper] [--method dreaming] [--device cpu] [--set KEY=VALUE ...]

On a GPU an update whose kernels are short is bound by the host issuing them, one operator at a
time; the count says how much issuing there is, and it is the same on every machine (a
TorchDispatchMode sees every aten operator the update runs, backward and optimiser included,
below autograd). `views` are the operators that only make a view (no kernel). The second update
is counted, the first having made the optimiser state; `train_probe` as on the update the median
time measures (`update_speed.update_flops`). With `--set train.graph=true` (CUDA) the update is a
graph replay, and what is counted is what the host still dispatches around it.
"""
from __future__ import annotations

import argparse
import json
from collections import Counter

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from benchmarks.update_speed import benchmark_agent
from dreaming_cli import methods as objectives
from dreaming_cli.config import parse_overrides


class DispatchCounter(TorchDispatchMode):
    """Counts the aten operators dispatched inside the block, by name."""

    def __init__(self) -> None:
        super().__init__()
        self.ops: Counter[str] = Counter()
        self.views = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops[str(func.overloadpacket)] += 1
        self.views += bool(func.is_view)
        return func(*args, **(kwargs or {}))

    @property
    def total(self) -> int:
        return sum(self.ops.values())


def count_update(method: str, *, preset: str, batch: int, length: int, device: str,
                 overrides: dict | None = None) -> dict:
    cfg, agent, data = benchmark_agent(method, preset=preset, batch=batch, length=length, device=device,
                                       probe=False, overrides=overrides)
    update = agent.update
    calls = 1
    if getattr(cfg.train, "graph", False):  # getattr: the script also counts commits from before it
        from dreaming_cli.agent.graph import WARMUP, GraphedUpdate

        update, calls = GraphedUpdate(agent), WARMUP + 1  # warm-up and capture first
    for _ in range(calls):
        update(data)
    counter = DispatchCounter()
    with counter:
        update(data)
    return {"method": method, "preset": preset, "batch": batch, "length": length, "device": device,
            "overrides": overrides or {}, "operators": counter.total, "views": counter.views,
            "operators_without_views": counter.total - counter.views,
            "top": dict(counter.ops.most_common(8))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", default=objectives.DEFAULT, choices=objectives.names())
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--batch", type=int, default=None, help="B (default: the preset's)")
    parser.add_argument("--length", type=int, default=None, help="L (default: the preset's)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from dreaming_cli.config import build_config

    train = build_config(args.preset, {}).train
    result = count_update(args.method, preset=args.preset, batch=args.batch or train.batch_size,
                          length=args.length or train.seq_len, device=args.device,
                          overrides=parse_overrides(args.set))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
