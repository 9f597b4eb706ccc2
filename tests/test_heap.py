"""`train.retain_freed_memory`: freed large blocks are reused instead of faulted in again.

Each case runs in its own interpreter, since the setting is process-wide.
"""
from __future__ import annotations

import json
import platform
import subprocess
import sys

import pytest

PROBE = """
import json, resource, sys
import torch
from dreaming_cli.heap import retain_freed_memory
applied = retain_freed_memory() if sys.argv[1] == "on" else False
faults = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_minflt
torch.manual_seed(0)
conv = torch.nn.Conv2d(3, 32, 4, stride=2)
images = torch.rand(600, 3, 64, 64)
def step():  # an encoder layer's forward and backward: activations of 74 MB, above glibc's
    conv(images).relu().sum().backward()  # largest mmap threshold
for _ in range(5):  # warm-up: the heap grows to the pattern's peak
    step()
per_step = []
for _ in range(8):
    before = faults()
    step()
    per_step.append(faults() - before)
print(json.dumps({"applied": applied, "per_step": per_step}))
"""

glibc_only = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc's mallopt"
)


def faults_per_step(setting: str) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, setting], check=True, capture_output=True,
                         text=True, timeout=120).stdout
    return json.loads(out.strip().splitlines()[-1])


@glibc_only
def test_freed_blocks_are_reused_without_page_faults():
    off, on = faults_per_step("off"), faults_per_step("on")
    assert on["applied"] and not off["applied"]
    activation_pages = 600 * 32 * 31 * 31 * 4 // 4096  # one step's conv output
    # glibc's default: the large blocks are mapped afresh, and faulted in, on every step.
    assert min(off["per_step"]) > activation_pages
    # Retained: the same pages again, so most steps fault nothing. (The heap still grows by one
    # block now and then while its free blocks settle, in about one step of eight: glibc's
    # aligned allocations need a little more than the block freed.)
    quiet = [n for n in on["per_step"] if n < activation_pages // 10]
    assert len(quiet) >= 5, on["per_step"]
    assert sum(on["per_step"]) < sum(off["per_step"]) // 4


MAPPED = """
import json, sys
import numpy as np
from dreaming_cli.heap import retain_freed_memory
from dreaming_cli.replay import _FlatArray
if sys.argv[1] == "on":
    retain_freed_memory()
def region(array):
    address = array.ctypes.data
    for line in open("/proc/self/maps"):
        low, high = (int(v, 16) for v in line.split()[0].split("-"))
        if low <= address < high:
            return "heap" if line.rstrip().endswith("[heap]") else "mapped"
big = np.ones(2**25)  # 256 MB freed: malloc would serve the replay from this free space
del big
flat, others = _FlatArray((64, 64, 3), np.dtype(np.uint8)), []
for _ in range(40):  # episodes, with other large blocks allocated between the grows
    flat.append(np.ones((501, 64, 64, 3), np.uint8))
    others.append(np.ones(2**20))
print(json.dumps({"replay": region(flat.data), "other": region(others[-1])}))
"""


@glibc_only
def test_the_replay_lives_in_its_own_maps_so_it_grows_by_mremap():
    for setting, other in (("on", "heap"), ("off", "mapped")):
        out = subprocess.run([sys.executable, "-c", MAPPED, setting], check=True,
                             capture_output=True, text=True, timeout=120).stdout
        regions = json.loads(out.strip().splitlines()[-1])
        assert regions == {"replay": "mapped", "other": other}, setting


def test_training_applies_it_on_the_cpu_only_when_configured(monkeypatch, tmp_path):
    import torch

    from dreaming_cli import device as device_module
    from dreaming_cli.parts import built_trainer
    from dreaming_cli.config import build_config
    from dreaming_cli.training.run_dir import RunDir

    calls = []
    monkeypatch.setattr(device_module, "retain_freed_memory", lambda: calls.append(1) or True)
    for flag, expected in ((True, 1), (False, 0)):
        calls.clear()
        cfg = build_config("smoke", {"device": "cpu", "train.retain_freed_memory": flag})
        with built_trainer(cfg, RunDir(tmp_path / f"run-{flag}")):
            assert len(calls) == expected
    device_module.configure_process(torch.device("cuda"), threads=0, keep_freed_memory=True)
    assert not calls  # never for CUDA
