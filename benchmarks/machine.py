"""What machine a benchmark ran on, and how busy it was: the figures of one run compare with
each other only, and this says which machine they belong to.

    python -m benchmarks.machine [--threads 2]

CPU model and the flags that decide the update's kernels (AVX-512, its bf16 and VNNI
extensions, AMX), the measured rate of a 2048² float32 matmul at the benchmark's threads (the
VMs this project has seen differ by 3× in it), torch's version, and the load average (other
processes on the machine slow every figure of a run alike, but not its ratios exactly).
"""
from __future__ import annotations

import os
import platform
import time
from pathlib import Path

FLAGS = ("avx2", "avx512f", "avx512_bf16", "avx512_vnni", "amx_tile", "amx_bf16", "amx_int8")


def cpu() -> dict:
    """Model name, core count and the flags of FLAGS this CPU has (from /proc/cpuinfo)."""
    model, flags = platform.processor() or platform.machine(), set()
    info = Path("/proc/cpuinfo")
    if info.exists():
        for line in info.read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
    return {"model": model, "cores": os.cpu_count(), "flags": [f for f in FLAGS if f in flags],
            "amx": "amx_bf16" in flags}


def matmul_gflops(*, threads: int, size: int = 2048, repeats: int = 10) -> float:
    """Best float32 GFLOP/s of a size² matmul over `repeats` (the best: other processes only ever
    slow it down)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        a, b = torch.randn(size, size), torch.randn(size, size)
        a @ b  # warm-up
        best = float("inf")
        for _ in range(repeats):
            start = time.perf_counter()
            a @ b
            best = min(best, time.perf_counter() - start)
    finally:
        torch.set_num_threads(before)
    return 2 * size**3 / best / 1e9


def load() -> list[float]:
    """1, 5 and 15 minute load averages."""
    return [round(x, 2) for x in os.getloadavg()]


def describe(*, threads: int) -> dict:
    import torch

    return {"cpu": cpu(), "matmul_gflops": round(matmul_gflops(threads=threads), 1), "threads": threads,
            "torch": torch.__version__, "platform": platform.platform(), "load_start": load()}


def header(machine: dict) -> str:
    c = machine["cpu"]
    amx = "AMX" if c["amx"] else "no AMX"
    flags = ", ".join(c["flags"]) or "none of " + ", ".join(FLAGS)
    return (f"{c['model']}, {c['cores']} cores ({amx}; flags: {flags}); 2048² float32 matmul "
            f"{machine['matmul_gflops']:.0f} GFLOP/s at {machine['threads']} threads; torch "
            f"{machine['torch']}; load average {' '.join(map(str, machine['load_start']))}")


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    print(header(describe(threads=args.threads)))


if __name__ == "__main__":
    main()
