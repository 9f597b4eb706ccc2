"""Where one update spends its time, ours beside the peer's: torch.profiler's self CPU time and
FlopCounterMode's FLOPs, each grouped into convolutions, matmuls, copies and the rest.

    python -m benchmarks.profile_update --threads 1 [--batch 50 --length 50] [--method dreamer] [--skip-peer]

`benchmarks.run` says how far apart the two updates are; this says where. Each side runs in its
own subprocess at the same sizes and threads, ours first: two warm-up updates, one counted by
FlopCounterMode, one under the profiler (whose time is the one printed). The GFLOP/s of a group
against the machine's matmul rate (the header line) is how near its kernels run to the CPU's
peak, which is what decides whether a target ratio is reachable on that machine.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Callable

import torch

GROUPS = ("convolution", "matmul", "copy", "other")
_MATMULS = {"mm", "addmm", "bmm", "baddbmm"}
_PEER_LOOP = "for _ in range(2): update()"  # where the peer's update.py starts timing


def group_of(op: str) -> str:
    """The group of an op named as the profiler ("aten::mm") or FlopCounterMode ("aten.mm") does."""
    name = op.replace("::", ".").split(".")[-1] if op.startswith("aten") else op
    if "convolution" in name:
        return "convolution"
    if name in _MATMULS:
        return "matmul"
    if name == "copy_":
        return "copy"
    return "other"


def seconds_by_group(events) -> dict[str, float]:
    """Self CPU seconds per group; they add up to the profiled wall time on one thread."""
    out = Counter({g: 0.0 for g in GROUPS})
    for e in events:
        out[group_of(e.key)] += e.self_cpu_time_total / 1e6
    return dict(out)


def gflop_by_group(fn: Callable[[], None]) -> dict[str, float]:
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    out = Counter({g: 0.0 for g in GROUPS})
    for op, flops in counter.get_flop_counts()["Global"].items():
        out[group_of(str(op))] += flops / 1e9
    return dict(out)


def profile(fn: Callable[[], None], warmup: int = 2) -> dict:
    for _ in range(warmup):
        fn()
    gflop = gflop_by_group(fn)
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        start = time.perf_counter()
        fn()
        wall = time.perf_counter() - start
    events = prof.key_averages()
    top = sorted(events, key=lambda e: -e.self_cpu_time_total)[:12]
    return {"update_s": wall, "seconds": seconds_by_group(events), "gflop": gflop,
            "top": [(e.key, e.self_cpu_time_total / 1e6, e.count) for e in top]}


def ours(method: str, batch: int, length: int) -> Callable[[], None]:
    from benchmarks.update_speed import benchmark_agent
    from dreaming_cli.heap import retain_freed_memory

    retain_freed_memory()  # as training on the CPU runs
    _, agent, data = benchmark_agent(method, preset="paper", batch=batch, length=length,
                                     device="cpu")
    return lambda: agent.update(data, train_probe=False)


def peer(where: Path, batch: int, length: int, threads: int) -> Callable[[], None]:
    """The peer's own update function: its update.py run up to its timing loop."""
    script = where / "update.py"
    head, found, _ = script.read_text().partition(_PEER_LOOP)
    if not found:
        raise RuntimeError(f"{script} has no line {_PEER_LOOP!r}: its layout changed")
    sys.argv = [str(script), "--batch", str(batch), "--chunk", str(length), "--threads", str(threads)]
    scope = {"__file__": str(script), "__name__": "peer_update"}
    exec(compile(head, str(script), "exec"), scope)
    return scope["update"]


def run_side(side: str, args: argparse.Namespace) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.profile_update", "--side", side, "--method", args.method,
           "--batch", str(args.batch), "--length", str(args.length), "--threads", str(args.threads)]
    if args.peer:
        cmd += ["--peer", str(args.peer)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def table(results: dict[str, dict]) -> str:
    names = list(results)
    head = f"{'':14}" + "".join(f"{n:>26}" for n in names)
    lines = [head, f"{'':14}" + "".join(f"{'s':>9}{'GFLOP':>8}{'GFLOP/s':>9}" for _ in names)]
    for g in GROUPS:
        row = f"{g:14}"
        for n in names:
            s, f = results[n]["seconds"][g], results[n]["gflop"][g]
            rate = f"{f / s:.0f}" if f and s else "-"
            row += f"{s:9.2f}{f:8.0f}{rate:>9}"
        lines.append(row)
    lines.append(f"{'update':14}" + "".join(
        f"{results[n]['update_s']:9.2f}{sum(results[n]['gflop'].values()):8.0f}{'':9}" for n in names))
    if len(names) == 2:
        a, b = (results[n]["update_s"] for n in names)
        lines.append(f"{names[0]} / {names[1]}: {a / b:.2f}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", default="dreamer")
    parser.add_argument("--batch", type=int, default=50)
    parser.add_argument("--length", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--peer", type=Path, default=None, help="the peer's directory (benchmarks/peer.py's default)")
    parser.add_argument("--skip-peer", action="store_true")
    parser.add_argument("--json", type=Path, default=None, help="also write both sides' figures here")
    parser.add_argument("--side", choices=("ours", "peer"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.side:
        torch.set_num_threads(args.threads)
        if args.side == "ours":
            fn = ours(args.method, args.batch, args.length)
        else:
            from benchmarks.peer import find
            fn = peer(find(args.peer), args.batch, args.length, args.threads)
        print(json.dumps(profile(fn)))
        return

    from benchmarks import machine
    print(machine.header(machine.describe(threads=args.threads)))
    results = {f"ours ({args.method})": run_side("ours", args)}
    if not args.skip_peer:
        results["peer"] = run_side("peer", args)
    print(f"{args.batch} × {args.length}, {args.threads} thread(s), one update each (self CPU time):")
    print(table(results))
    for name, r in results.items():
        print(f"{name}, the slowest ops:")
        for key, s, count in r["top"]:
            print(f"  {key:44} {s:7.2f} s  {count} calls")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
