"""Where the updates run: the torch device, and the process-wide settings that go with it."""
from __future__ import annotations

import torch

from dreaming_cli.config import check_device_name
from dreaming_cli.errors import UserError
from dreaming_cli.heap import retain_freed_memory


def resolve_device(name: str) -> torch.device:
    """`auto` is CUDA when present, else the CPU; a CUDA device asked for must exist."""
    check_device_name(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"--device {name} was asked for but no CUDA device is available")
    device = torch.device(name)
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        count = torch.cuda.device_count()
        raise UserError(f"--device {name} was asked for but this machine has {count} CUDA device"
                        f"{'s' if count != 1 else ''} (cuda:0 to cuda:{count - 1})")
    return device


def configure_process(
    device: torch.device, *, threads: int, keep_freed_memory: bool, tf32: bool = True,
) -> None:
    """torch's intra-op threads (0: its default); on the CPU, the allocator setting of
    `heap.retain_freed_memory`; on CUDA, TF32 (`train.tf32`) and cuDNN's autotuner (the update's
    shapes are the same every time, so the fastest kernels are picked once). All of them the
    whole process's: set once, by a command."""
    if threads:
        torch.set_num_threads(threads)
    if keep_freed_memory and device.type == "cpu":
        retain_freed_memory()
    if device.type == "cuda":
        # CUDA's own switches: torch.set_float32_matmul_precision would set oneDNN's CPU
        # matmuls to TF32 as well.
        torch.backends.cuda.matmul.allow_tf32 = tf32
        torch.backends.cudnn.allow_tf32 = tf32
        torch.backends.cudnn.benchmark = True
