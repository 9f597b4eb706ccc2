"""Wall time of one full update (world model + actor + value), split into its parts.

A synthetic batch of the configured size (uint8 images, random actions and rewards) is enough:
the update's cost does not depend on the pixel values.
"""
from __future__ import annotations

import resource
import statistics
import time

import torch

from dreaming_cli.agent.batch import Batch
from dreaming_cli.parts import build_agent
from dreaming_cli import methods as objectives
from dreaming_cli.config import build_config, parse_overrides
from dreaming_cli.device import configure_process
from dreaming_cli.heap import retain_freed_memory

ACTION_DIM = 6
"""The synthetic batch's action size (tests/test_agent_update.py's compile test uses it too)."""


def synthetic_batch(batch: int, length: int, size: int, action_dim: int, device: str) -> Batch:
    g = torch.Generator().manual_seed(0)
    return Batch(
        image=torch.randint(0, 256, (batch, length, size, size, 3), dtype=torch.uint8, generator=g).to(device),
        action=(torch.rand(batch, length, action_dim, generator=g) * 2 - 1).to(device),
        reward=torch.rand(batch, length, generator=g).to(device),
    )


def benchmark_agent(method: str, *, preset: str, batch: int, length: int, device: str,
                    probe: bool = False, action_dim: int = ACTION_DIM,
                    overrides: dict | None = None):
    """The config, a freshly built agent (seed 0) and a synthetic batch: what every benchmark of
    one update starts from."""
    cfg = build_config(preset, {"objective.method": method, "train.batch_size": batch,
                                "train.seq_len": length, "objective.probe_decoder": probe,
                                **(overrides or {})})
    torch.manual_seed(0)
    agent = build_agent(cfg, action_dim=action_dim, device=device)
    return cfg, agent, synthetic_batch(batch, length, cfg.render_size, action_dim, device)


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def time_update(
    method: str, *, preset: str = "paper", batch: int = 50, length: int = 50, repeats: int = 10,
    warmup: int = 2, device: str = "cpu", probe: bool = False, action_dim: int = ACTION_DIM,
    amp: bool = False, retain: bool = True, overrides: dict | None = None,
) -> dict:
    """Median seconds of `agent.update`, and of its world-model and behaviour parts.

    `retain` is `train.retain_freed_memory`, on by default in training on the CPU; it changes
    the whole process's allocator, so compare it on and off in separate processes. With
    `train.graph` (CUDA) the replays are timed, after each graph's warm-up and capture, and the
    parts are not split (a graph is one launch): world_model_s and behavior_s are None.
    """
    if retain and device == "cpu":
        retain_freed_memory()
    cfg, agent, data = benchmark_agent(method, preset=preset, batch=batch, length=length,
                                       device=device, probe=probe, action_dim=action_dim,
                                       overrides={"train.amp": amp, **(overrides or {})})
    if device.startswith("cuda"):  # TF32 and cuDNN's autotuner, as `dreaming train` sets them
        configure_process(agent.device, threads=0, keep_freed_memory=False, tf32=cfg.train.tf32)
    totals, model_parts, faults = [], [], []
    update = agent.update
    if cfg.train.graph:
        from dreaming_cli.agent.graph import WARMUP, GraphedUpdate

        update = GraphedUpdate(agent)
        # every (train_probe) the timed updates take is past its eager warm-up and capture
        warmup = max(warmup, (WARMUP + 1) * cfg.objective.probe_every)
    original_backward = agent._backward

    def timed_backward(name, loss):
        # the world-model part ends with its gradient: in the joint order (the paper preset's)
        # its optimiser steps at the update's end, with the actor's and the value's
        out = original_backward(name, loss)
        if name == "model":
            _sync(device)
            model_parts.append(time.perf_counter() - start)
        return out

    agent._backward = timed_backward
    for i in range(warmup + repeats):
        _sync(device)
        faults_before = minor_faults()
        start = time.perf_counter()
        update(data, train_probe=i % cfg.objective.probe_every == 0)  # as training does
        _sync(device)
        if i >= warmup:
            totals.append(time.perf_counter() - start)
            faults.append(minor_faults() - faults_before)
    model_parts = model_parts[warmup:]
    total = statistics.median(totals)
    model = statistics.median(model_parts) if model_parts else None
    return {
        "method": method, "preset": preset, "batch": batch, "length": length, "device": device,
        "probe": probe, "amp": amp, "tf32": cfg.train.tf32 and device.startswith("cuda"),
        "graph": cfg.train.graph, "retain_freed_memory": retain, "overrides": overrides or {},
        "repeats": repeats, "warmup": warmup, "update_s": total, "update_mean_s": statistics.mean(totals),
        "update_min_s": min(totals),
        "world_model_s": model,
        "behavior_s": None if model is None else total - model, "peak_rss_gb": peak_rss_gb(),
        "page_faults_per_update": statistics.median(faults),
        "threads": torch.get_num_threads(),
    }


def minor_faults() -> int:
    """Page faults of this process so far that needed no disk: fresh pages being mapped in."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def update_flops(method: str, *, preset: str, batch: int, length: int, action_dim: int = ACTION_DIM,
                 probe: bool = False, overrides: dict | None = None) -> float:
    """FLOPs of one update, counted by torch's FlopCounterMode (matmuls and convolutions).

    The second update is counted: the probe decoder trains on the first (and every tenth), so
    this is the update the median time measures.
    """
    from torch.utils.flop_counter import FlopCounterMode

    cfg, agent, data = benchmark_agent(method, preset=preset, batch=batch, length=length,
                                       device="cpu", probe=probe, action_dim=action_dim,
                                       overrides=overrides)
    agent.update(data)
    counter = FlopCounterMode(display=False)
    with counter:
        agent.update(data, train_probe=1 % cfg.objective.probe_every == 0)
    return float(counter.get_total_flops())


def main() -> None:
    import argparse
    import json

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--method", default=objectives.DEFAULT, choices=objectives.names())
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--batch", type=int, default=50)
    parser.add_argument("--length", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2,
                        help="untimed updates first (the retained heap grows over the first ~20 on CPU: "
                             "docs/performance.md)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--probe", action="store_true")
    parser.add_argument("--amp", action="store_true", help="bf16 autocast (train.amp)")
    parser.add_argument("--no-retain", action="store_true",
                        help="glibc's default allocator (train.retain_freed_memory=false)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override, as for `dreaming train` (repeatable)")
    parser.add_argument("--flops", action="store_true", help="also count FLOPs (one extra update)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    overrides = parse_overrides(args.set)
    result = time_update(args.method, preset=args.preset, batch=args.batch, length=args.length,
                         repeats=args.repeats, warmup=args.warmup, device=args.device, probe=args.probe,
                         amp=args.amp, retain=not args.no_retain, overrides=overrides)
    if args.flops:
        flops = update_flops(args.method, preset=args.preset, batch=args.batch,
                             length=args.length, probe=args.probe, overrides=overrides)
        result["gflop"] = flops / 1e9
        result["gflop_per_s"] = flops / 1e9 / result["update_s"]
    print(json.dumps(result))


if __name__ == "__main__":
    main()
