"""Runs every benchmark, prints a table, writes JSON.

    python -m benchmarks.run [--quick] [--device cpu|cuda] [--threads 2] [--out benchmarks.json]

Each update measurement runs in its own subprocess, so its peak RSS is its own.
"""
from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
from pathlib import Path

import torch
from rich.console import Console
from rich.table import Table

from dreaming_cli.agent.objectives import registry as objectives


def run_update(method: str, *, batch: int, length: int, repeats: int, device: str, threads: int,
               probe: bool = False, amp: bool = False, retain: bool = True,
               flops: bool = True) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.update_speed", "--method", method, "--batch", str(batch),
           "--length", str(length), "--repeats", str(repeats), "--device", device,
           "--threads", str(threads)]
    cmd += [flag for flag, on in (("--probe", probe), ("--amp", amp), ("--no-retain", not retain),
                                         ("--flops", flops)) if on]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--quick", action="store_true", help="3 repeats, batch 16 only, 100 env steps")
    parser.add_argument("--amp", action="store_true",
                        help="also time every method with bf16 autocast (CUDA, or a CPU with AMX)")
    parser.add_argument("--skip", nargs="*", default=[], choices=["update", "collection", "replay"])
    parser.add_argument("--out", type=Path, default=Path("benchmarks.json"))
    args = parser.parse_args()
    from dreaming_cli.envs import gl

    gl.select_gl_backend()
    repeats = 3 if args.quick else args.repeats
    console = Console(width=160)  # the table's labels must not be cut, on a terminal or not
    results: dict = {"machine": platform.platform(), "processor": platform.processor(),
                     "torch": torch.__version__, "threads": args.threads, "device": args.device,
                     "update": [], "collection": [], "replay": None}
    if "update" not in args.skip:
        shapes = [(16, 50)] if args.quick else [(50, 50), (16, 50)]
        table = Table(title=f"update ({args.threads} threads, {args.device}): update s is the median of "
                            f"{repeats}, mean s their mean (with the probe decoder, trained on every tenth)")
        for col in ("method", "batch", "update s", "mean s", "world model s", "behaviour s", "GFLOP", "GFLOP/s",
                    "peak RSS GB", "faults/update"):
            table.add_column(col, justify="right")
        methods = objectives.methods()
        variants = [dict(method=m.name, probe=p) for m in methods
                    for p in ((False, True) if m.needs_probe else (False,))]
        variants += [dict(method=m.name, amp=True) for m in methods] if args.amp else []
        if args.device == "cpu":  # glibc's default allocator, for comparison
            variants += [dict(method=m.name, retain=False) for m in methods]
        for batch, length in shapes:
            for variant in variants:
                r = run_update(**variant, batch=batch, length=length, repeats=repeats,
                               device=args.device, threads=args.threads)
                results["update"].append(r)
                label = variant["method"] + "".join(
                    tag for tag, on in ((" +probe", r["probe"]), (" bf16", r["amp"]),
                                        (" default malloc", not r["retain_freed_memory"])) if on)
                table.add_row(label, f"{batch}×{length}", f"{r['update_s']:.2f}", f"{r['update_mean_s']:.2f}",
                              f"{r['world_model_s']:.2f}", f"{r['behavior_s']:.2f}",
                              f"{r.get('gflop', 0):.0f}", f"{r.get('gflop_per_s', 0):.0f}",
                              f"{r['peak_rss_gb']:.2f}", f"{r['page_faults_per_update']:.0f}")
                console.print(f"  measured {label} {batch}×{length}: {r['update_s']:.2f} s", highlight=False)
        console.print(table)
        args.out.write_text(json.dumps(results, indent=2))  # kept if a later section fails
    if "collection" not in args.skip:
        from benchmarks.collection import pipeline, raw_floor

        steps = 100 if args.quick else 500
        table = Table(title="collection, env steps/s (action repeat 2)")
        for col in ("task", "size", "raw dm_control floor", "pipeline, random", "ratio floor/pipeline"):
            table.add_column(col, justify="right")
        for task, size in (("cartpole-swingup", 64), ("cup-catch", 72), ("ur5-reach", 64), ("connector-insert", 64)):
            floor = raw_floor(task, size=size, agent_steps=steps)
            piped = pipeline(task, size=size, agent_steps=steps)
            results["collection"].append({"task": task, "size": size, "floor": floor, "pipeline": piped})
            table.add_row(task, str(size), f"{floor:.1f}", f"{piped:.1f}", f"{floor / piped:.2f}")
        console.print(table)
    if "replay" not in args.skip:
        from benchmarks.replay_memory import replay_memory

        r = results["replay"] = replay_memory(episodes=5 if args.quick else 20)
        console.print(f"replay: {r['held_bytes'] / 1e6:.1f} MB held for {r['image_bytes'] / 1e6:.1f} MB "
                      f"of images: {r['ratio']:.3f}×, {r['bytes_per_env_step']:.0f} B per env step",
                      highlight=False)
    args.out.write_text(json.dumps(results, indent=2))
    console.print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
