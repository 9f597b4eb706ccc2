"""The GPU kit's preflight: a few seconds that say whether the rest can run, and if not, why.

    python benchmarks/preflight.py [--device cuda] [--part torch|rest|all]

Checks in order, stopping at the first fault with one line on stderr and exit status 1:
`torch` imports; CUDA is there; a GPU matmul gives the CPU's result; cuDNN is there and a
convolution gives the CPU's result (the `torch` part, which needs nothing but torch, so that
`gpu_check.sh` runs it before installing anything); then mujoco, dm_control and this package
import; and EGL renders on the GPU, not on a software renderer (the `rest`). All passed: one
line saying what was found, exit status 0. With `--device cpu` (the kit's dry run) the CUDA
checks are left out and a software renderer is no fault.

A script as well as a module: it imports nothing of this repository before its `rest` part.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from typing import Callable

LIMIT_S = 30.0
"""The whole preflight's ceiling (gpu_check.sh runs it under `timeout`)."""


class Fault(Exception):
    """What stops the kit, in one line."""


def _import(name: str):
    try:
        return importlib.import_module(name)
    except Exception as exc:  # noqa: BLE001 - any failure to import is the fault to name
        raise Fault(f"missing import: {name} ({type(exc).__name__}: {' '.join(str(exc).split())[:160]})") from None


def check_torch(device: str) -> list[str]:
    torch = _import("torch")
    found = [f"torch {torch.__version__}"]
    if device == "cpu":
        return found
    if not torch.cuda.is_available():
        build = torch.version.cuda or "none (a CPU-only build)"
        raise Fault(f"no CUDA device: torch {torch.__version__} (CUDA build {build}) sees none")
    index = torch.device(device).index or 0
    if index >= torch.cuda.device_count():
        raise Fault(f"no CUDA device {device}: this machine has {torch.cuda.device_count()}")
    name = torch.cuda.get_device_name(index)
    found.append(f"{name} (CUDA {torch.version.cuda})")
    g = torch.Generator().manual_seed(0)
    a, b = (torch.randn(512, 512, generator=g, dtype=torch.float64) for _ in range(2))
    try:
        got = (a.to(device) @ b.to(device)).cpu()
        torch.cuda.synchronize(index)
    except Exception as exc:  # noqa: BLE001
        raise Fault(f"a GPU matmul failed on {name}: {type(exc).__name__}: {' '.join(str(exc).split())[:160]}") from None
    if not torch.allclose(got, a @ b, rtol=1e-9, atol=1e-9):
        raise Fault(f"a GPU matmul on {name} disagrees with the CPU's (max error {(got - a @ b).abs().max():.3g})")
    if not torch.backends.cudnn.is_available():
        raise Fault(f"no cuDNN: torch {torch.__version__} finds no cuDNN for {name}")
    x, w = torch.randn(2, 3, 16, 16, generator=g), torch.randn(8, 3, 4, 4, generator=g)
    try:
        with torch.backends.cudnn.flags(enabled=True, allow_tf32=False):
            conv = torch.nn.functional.conv2d(x.to(device), w.to(device), stride=2).cpu()
    except Exception as exc:  # noqa: BLE001
        raise Fault(f"a cuDNN convolution failed on {name}: {type(exc).__name__}: {' '.join(str(exc).split())[:160]}") from None
    if not torch.allclose(conv, torch.nn.functional.conv2d(x, w, stride=2), rtol=1e-4, atol=1e-4):
        raise Fault(f"a cuDNN convolution on {name} disagrees with the CPU's")
    found.append(f"cuDNN {torch.backends.cudnn.version()}")
    return found


def check_rest(device: str) -> list[str]:
    gl = _import("dreaming_cli.envs.gl")
    try:  # before mujoco is imported: it reads MUJOCO_GL once
        gl.select_gl_backend()
    except Exception as exc:  # noqa: BLE001 - GLUnavailableError, in one line
        raise Fault(f"no headless GL: {exc}") from None
    if device != "cpu":
        gl.follow_cuda_device(int(device.partition(":")[2] or 0))
    mujoco = _import("mujoco")
    _import("dm_control")
    _import("dreaming_cli.tasks")
    from dreaming_cli.provenance import gl_renderer, is_software_renderer

    renderer = gl_renderer()
    if "error" in renderer:
        raise Fault(f"no GL renderer with MUJOCO_GL={renderer.get('backend')}: {renderer['error']}")
    if device != "cpu" and is_software_renderer(renderer):
        raise Fault(f"a software renderer: {renderer.get('renderer')!r} would render on the CPU; give the "
                    "container the GPU's graphics capability (NVIDIA_DRIVER_CAPABILITIES must include graphics)")
    return [f"mujoco {mujoco.__version__}", f"GL {renderer.get('renderer')!r} ({renderer.get('backend')})"]


PARTS: dict[str, list[Callable[[str], list[str]]]] = {
    "torch": [check_torch], "rest": [check_rest], "all": [check_torch, check_rest]}


def run(device: str, part: str = "all") -> tuple[str | None, list[str], float]:
    """(the fault or None, what was found, seconds)."""
    started, found = time.perf_counter(), []
    try:
        for check in PARTS[part]:
            found += check(device)
    except Fault as fault:
        return str(fault), found, time.perf_counter() - started
    return None, found, time.perf_counter() - started


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--part", choices=sorted(PARTS), default="all")
    args = parser.parse_args(argv)
    fault, found, seconds = run(args.device, args.part)
    if fault is not None:
        print(f"gpu_check: preflight failed: {fault}", file=sys.stderr)
        return 1
    print(f"preflight ok ({seconds:.0f} s): {', '.join(found)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
