"""Runs every benchmark, prints tables and our/peer ratios, writes JSON.

    python -m benchmarks.run [--quick] [--device cpu|cuda] [--threads 2] [--out benchmarks.json]
    python -m benchmarks.run --methods dreamer --shapes 50x50 --pairs 3 --skip malloc collection parallel replay

Figures of one run compare with each other only: the header names the machine (CPU model, its
AVX-512 and AMX flags, a 2048² float32 matmul's rate) and its load average, and the peer's update
(`benchmarks/peer.py`) runs in its own subprocess in the same run, at the same batch sizes and
threads, interleaved with ours (`--pairs`), so the our/peer ratios are side by side. Each update
measurement runs in its own subprocess, so its peak RSS is its own.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

from benchmarks import machine
from benchmarks.peer import PeerMissing, find, run_peer
from dreaming_cli import methods as objectives


def run_update(method: str, *, batch: int, length: int, repeats: int, device: str, threads: int,
               probe: bool = False, amp: bool = False, retain: bool = True, flops: bool = True,
               overrides: tuple[str, ...] = (), warmup: int = 2) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.update_speed", "--method", method, "--batch", str(batch),
           "--length", str(length), "--repeats", str(repeats), "--warmup", str(warmup),
           "--device", device, "--threads", str(threads)]
    cmd += [flag for flag, on in (("--probe", probe), ("--amp", amp), ("--no-retain", not retain),
                                  ("--flops", flops)) if on]
    cmd += [arg for item in overrides for arg in ("--set", item)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def label(r: dict) -> str:
    tags = ((" +probe", r["probe"]), (" bf16", r["amp"]), (" default malloc", not r["retain_freed_memory"]),
            (" " + " ".join(f"{k}={v}" for k, v in r.get("overrides", {}).items()), bool(r.get("overrides"))))
    return r["method"] + "".join(tag for tag, on in tags if on)


def shape(text: str) -> tuple[int, int]:
    batch, _, length = text.partition("x")
    return int(batch), int(length)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2,
                        help="our untimed updates before the timed ones (the peer's update.py always "
                             "runs 2): more where the retained heap is still growing, docs/performance.md")
    parser.add_argument("--quick", action="store_true", help="3 repeats, batch 16 only, 100 env steps")
    parser.add_argument("--methods", nargs="*", default=None, choices=objectives.names(),
                        help="our methods to time (default: all)")
    parser.add_argument("--shapes", nargs="*", type=shape, default=None, metavar="BxL",
                        help="batch × sequence length (default: 50x50 16x50)")
    parser.add_argument("--pairs", type=int, default=1,
                        help="measure the peer and ours this many times, alternating; medians over them")
    parser.add_argument("--amp", action="store_true",
                        help="also time every method with bf16 autocast (CUDA, or a CPU with AMX or AVX512-BF16)")
    parser.add_argument("--compile", action="store_true", help="also time every method with train.compile")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override of every update timed (repeatable)")
    parser.add_argument("--also", action="append", default=[], metavar="KEY=VALUE[,KEY=VALUE...]",
                        help="also time each method with these overrides, in every turn beside the plain "
                             "ones (repeatable: one variant each)")
    parser.add_argument("--peer", type=Path, default=None, help="the peer's folder (default: ../shared/peers/...)")
    parser.add_argument("--onednn-isa", default=None, metavar="ISA",
                        help="ONEDNN_MAX_CPU_ISA for every subprocess, ours and the peer's: e.g. AVX512_CORE "
                             "gives oneDNN's kernel choice of an AVX-512 CPU without AMX or AVX512-BF16")
    parser.add_argument("--skip", nargs="*", default=[],
                        choices=["update", "peer", "malloc", "collection", "parallel", "replay"])
    parser.add_argument("--tasks", nargs="*", default=["cartpole-swingup", "ur5-reach"],
                        help="tasks of the parallel-collection section")
    parser.add_argument("--out", type=Path, default=Path("benchmarks.json"))
    return parser.parse_args(argv)


def update_variants(args: argparse.Namespace) -> list[dict]:
    methods = [m for m in objectives.methods() if args.methods is None or m.name in args.methods]
    variants = [dict(method=m.name, probe=p) for m in methods
                for p in ((False, True) if m.needs_probe and not args.quick else (False,))]
    variants += [dict(method=m.name, amp=True) for m in methods] if args.amp else []
    variants += [dict(method=m.name, overrides=("train.compile=true",)) for m in methods] if args.compile else []
    if args.device == "cpu" and "malloc" not in args.skip:  # glibc's default allocator, for comparison
        variants += [dict(method=m.name, retain=False) for m in methods]
    extra = tuple(args.set)
    out = [{**v, "overrides": v.get("overrides", ()) + extra, "plain": _plain(v)} for v in variants]
    for also in args.also:  # timed in every turn, as the plain ones are
        out += [dict(method=m.name, overrides=tuple(also.split(",")) + extra, plain=True) for m in methods]
    return out


def updates(args, console: Console, results: dict, repeats: int) -> None:
    shapes = args.shapes or ([(16, 50)] if args.quick else [(50, 50), (16, 50)])
    peer_dir = None
    if "peer" not in args.skip and args.device == "cpu":
        try:
            peer_dir = find(args.peer)
        except PeerMissing as exc:
            console.print(f"peer skipped: {exc}", highlight=False)
    variants = update_variants(args)
    for batch, length in shapes:
        for turn in range(args.pairs):  # peer, ours, peer, ours, ...: a load falls on both alike
            if peer_dir is not None:
                r = run_peer(peer_dir, batch=batch, length=length, threads=args.threads, repeats=repeats)
                results["peer"].append({**r, "turn": turn})
                console.print(f"  measured peer {batch}×{length}: {r['update_s']:.2f} s", highlight=False)
            for variant in variants if turn == 0 else [v for v in variants if v["plain"]]:
                variant = {k: v for k, v in variant.items() if k != "plain"}
                r = run_update(**variant, batch=batch, length=length, repeats=repeats, device=args.device,
                               threads=args.threads, flops=turn == 0, warmup=args.warmup)
                results["update"].append({**r, "turn": turn})
                console.print(f"  measured {label(r)} {batch}×{length}: {r['update_s']:.2f} s", highlight=False)
    console.print(update_table(results["update"], args, repeats))
    if results["peer"]:
        results["ratios"] = ratios(results["update"], results["peer"])
        console.print(ratio_table(results["ratios"], results["peer"]))


def _plain(variant: dict) -> bool:
    """Float32, retained heap, no probe, no overrides of its own: what every turn measures again."""
    return not (variant.get("probe") or variant.get("amp") or variant.get("overrides")
                or variant.get("retain") is False)


def update_table(rows: list[dict], args, repeats: int) -> Table:
    table = Table(title=f"update ({args.threads} threads, {args.device}): update s is the median of "
                        f"{repeats} (with the probe decoder, trained on every tenth, in mean s)")
    for col in ("method", "batch", "turn", "update s", "mean s", "world model s", "behaviour s", "GFLOP",
                "GFLOP/s", "peak RSS GB", "faults/update"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(label(r), f"{r['batch']}×{r['length']}", str(r["turn"]), f"{r['update_s']:.2f}",
                      f"{r['update_mean_s']:.2f}", f"{r['world_model_s']:.2f}", f"{r['behavior_s']:.2f}",
                      f"{r.get('gflop', 0):.0f}", f"{r.get('gflop_per_s', 0):.0f}", f"{r['peak_rss_gb']:.2f}",
                      f"{r['page_faults_per_update']:.0f}")
    return table


def ratios(ours: list[dict], peers: list[dict]) -> list[dict]:
    """Each of our variants' median update over the turns against the peer's at that shape."""
    out = []
    shapes = sorted({(p["batch"], p["length"]) for p in peers}, reverse=True)
    for batch, length in shapes:
        peer_s = statistics.median(p["update_s"] for p in peers if (p["batch"], p["length"]) == (batch, length))
        peer_min = min(p["min_s"] for p in peers if (p["batch"], p["length"]) == (batch, length))
        groups: dict[str, list[dict]] = {}
        for r in ours:
            if (r["batch"], r["length"]) == (batch, length):
                groups.setdefault(label(r), []).append(r)
        for name, runs in groups.items():
            ours_s = statistics.median(r["update_s"] for r in runs)
            ours_min = min(r.get("update_min_s", r["update_s"]) for r in runs)
            out.append({"ours": name, "batch": batch, "length": length, "ours_s": ours_s,
                        "peer_s": peer_s, "ratio": ours_s / peer_s, "ours_min_s": ours_min,
                        "peer_min_s": peer_min, "min_ratio": ours_min / peer_min, "turns": len(runs)})
    return out


def ratio_table(rows: list[dict], peers: list[dict]) -> Table:
    table = Table(title=f"ours / peer ({peers[0]['peer']}, float32; its glibc allocator, ours as trained), same run, "
                        "same threads: medians of each side's updates over the turns, and the fastest of each (a "
                        "load only ever slows an update down)")
    for col in ("ours", "batch", "ours s", "peer s", "ours / peer", "ours min s", "peer min s",
                "min / min", "turns"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(r["ours"], f"{r['batch']}×{r['length']}", f"{r['ours_s']:.2f}", f"{r['peer_s']:.2f}",
                      f"{r['ratio']:.2f}", f"{r['ours_min_s']:.2f}", f"{r['peer_min_s']:.2f}",
                      f"{r['min_ratio']:.2f}", str(r["turns"]))
    return table


def collection(args, console: Console, results: dict) -> None:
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


def parallel(args, console: Console, results: dict) -> None:
    from benchmarks.collection import prefill_side_by_side

    table = Table(title="prefill with train.envs = N (random actions, the loop's episode code, default "
                        "rendering, 64 px), env steps/s: medians of interleaved repeats; cores used: CPU time "
                        "of this process and the workers over the wall clock")
    for col in ("task", "N", "env steps/s", "speed-up", "CPU ms / env step", "cores used", "worker start s"):
        table.add_column(col, justify="right")
    for task in args.tasks:
        quick = args.quick or task == "ur5-reach"  # 20 env steps/s with shadows: shorter episodes
        r = prefill_side_by_side(task, envs=(1, 2), repeats=2 if args.quick else 3, rounds=1 if quick else 2,
                                 time_limit=100 if quick else 200)
        results["parallel"].append(r)
        for n in (1, 2):
            table.add_row(task, str(n), f"{r['rates'][n]:.1f}", f"{r['speedup'][n]:.2f}",
                          f"{r['cpu_ms_per_env_step'][n]:.2f}", f"{r['cores_used'][n]:.2f}",
                          f"{r['start_s'][n]:.1f}")
    console.print(table)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.onednn_isa:
        os.environ["ONEDNN_MAX_CPU_ISA"] = args.onednn_isa  # inherited by every subprocess
    from dreaming_cli.envs import gl

    gl.select_gl_backend()
    repeats = 3 if args.quick else args.repeats
    console = Console(width=160)  # the table's labels must not be cut, on a terminal or not
    results: dict = {"machine": machine.describe(threads=args.threads), "device": args.device,
                     "onednn_max_cpu_isa": os.environ.get("ONEDNN_MAX_CPU_ISA"),
                     "update": [], "peer": [], "ratios": [], "collection": [], "parallel": [], "replay": None}
    console.print(machine.header(results["machine"]), highlight=False)
    if results["onednn_max_cpu_isa"]:
        console.print(f"ONEDNN_MAX_CPU_ISA={results['onednn_max_cpu_isa']}", highlight=False)

    def save() -> None:  # kept if a later section fails
        results["machine"]["load_end"] = machine.load()
        args.out.write_text(json.dumps(results, indent=2))

    if "update" not in args.skip:
        updates(args, console, results, repeats)
        save()
    if "collection" not in args.skip:
        collection(args, console, results)
        save()
    if "parallel" not in args.skip:
        parallel(args, console, results)
        save()
    if "replay" not in args.skip:
        from benchmarks.replay_memory import replay_memory

        r = results["replay"] = replay_memory(episodes=5 if args.quick else 20)
        console.print(f"replay: {r['held_bytes'] / 1e6:.1f} MB held for {r['image_bytes'] / 1e6:.1f} MB "
                      f"of images: {r['ratio']:.3f}×, {r['bytes_per_env_step']:.0f} B per env step",
                      highlight=False)
    save()
    console.print(f"load average at the end {' '.join(map(str, results['machine']['load_end']))}; "
                  f"wrote {args.out}", highlight=False)


if __name__ == "__main__":
    main()
