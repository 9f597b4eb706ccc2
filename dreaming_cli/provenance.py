"""What a run ran on: the code, the libraries, the machine, the torch threads, the device, the
precision and the GL renderer. `dreaming train` appends one entry to the run directory's
`provenance.jsonl` at every start and every resume, so a run that moved machines says so.

Provenance is not part of a run's identity (config.json is): a resume on another machine or at
another commit is allowed, and recorded here. `dreaming report` reads it to say when one table
mixes code commits or precisions.
"""
from __future__ import annotations

import datetime
import json
import os
import platform
import re
import subprocess
from pathlib import Path
from typing import Any

from dreaming_cli import fileio

PROVENANCE_FILE = "provenance.jsonl"
UNRECORDED = "unrecorded"
"""What a run without provenance (written before it was recorded) reads as."""

_SIMD_FLAG = re.compile(r"^(sse4_[12]|avx.*|fma|f16c|amx.*)$")
"""The CPU flags that pick torch's and oneDNN's kernels; /proc/cpuinfo lists ~100 others."""
_SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "software")


def package_root() -> Path:
    """The folder holding `dreaming_cli/`: a git checkout for an editable install."""
    return Path(__file__).resolve().parent.parent


def _git(root: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def code_version() -> dict[str, Any]:
    """The git commit of the checkout the code runs from and whether its tracked files differ
    from it; for an install that is no checkout, the installed version (and the commit pip
    recorded, where it installed from a repository URL)."""
    from importlib import metadata

    root = package_root()
    out: dict[str, Any] = {"commit": None, "dirty": None, "version": None}
    try:
        dist = metadata.distribution("dreaming")
        out["version"] = dist.version
        direct = json.loads(dist.read_text("direct_url.json") or "{}")
        out["commit"] = direct.get("vcs_info", {}).get("commit_id")
    except (metadata.PackageNotFoundError, ValueError):
        pass
    top = _git(root, "rev-parse", "--show-toplevel")
    if top and Path(top).resolve() == root:
        out["commit"] = _git(root, "rev-parse", "HEAD")
        status = _git(root, "status", "--porcelain", "--untracked-files=no")
        out["dirty"] = None if status is None else bool(status)
    return out


def cpu() -> dict[str, Any]:
    model, flags = platform.processor() or None, []
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "model name" and model in (None, ""):
            model = value.strip()
        elif key.strip() == "flags" and not flags:
            flags = sorted(f for f in value.split() if _SIMD_FLAG.match(f))
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"model": model, "simd_flags": flags, "cores_usable": usable, "machine": platform.machine()}


def gl_renderer() -> dict[str, Any]:
    """The GL backend (MUJOCO_GL) and the vendor, renderer and version strings of a context made
    the way MuJoCo makes one: which GPU renders, or whether a software renderer (Mesa's llvmpipe)
    does. An error string where no context could be made."""
    backend = os.environ.get("MUJOCO_GL")
    out: dict[str, Any] = {"backend": backend}
    if backend == "egl":  # which EGL device dm_control renders on: None, the first that works
        out["egl_device_id"] = os.environ.get("MUJOCO_EGL_DEVICE_ID")
    try:
        import mujoco

        context = mujoco.GLContext(1, 1)
        try:
            context.make_current()
            from OpenGL import GL

            for key, name in (("vendor", GL.GL_VENDOR), ("renderer", GL.GL_RENDERER), ("version", GL.GL_VERSION)):
                value = GL.glGetString(name)
                out[key] = value.decode(errors="replace") if isinstance(value, bytes) else value
        finally:
            context.free()
    except Exception as exc:  # noqa: BLE001 - provenance must never stop a run; it says what failed
        out["error"] = f"{type(exc).__name__}: {exc}"[:200]
    return out


def is_software_renderer(gl: dict[str, Any]) -> bool:
    renderer = str(gl.get("renderer") or "").lower()
    return any(name in renderer for name in _SOFTWARE_RENDERERS)


def precision_name(amp: bool) -> str:
    return "bfloat16-autocast" if amp else "float32"


def collect(*, device: Any, amp: bool, event: str, checkpoint: str | None) -> dict[str, Any]:
    """One entry: call it after the process's device and thread settings are made."""
    import dm_control
    import mujoco
    import torch

    entry: dict[str, Any] = {
        "event": event,
        "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "resumed_from": checkpoint,
        "code": code_version(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "mujoco": mujoco.__version__,
        "dm_control": getattr(dm_control, "__version__", None) or _dist_version("dm-control"),
        "numpy": _dist_version("numpy"),
        "host": platform.node(),
        "os": platform.platform(),
        "cpu": {**cpu(), "torch_capability": torch.backends.cpu.get_cpu_capability()},
        "torch_threads": torch.get_num_threads(),
        "device": str(device),
        "precision": precision_name(amp),
        "float32_matmul_precision": torch.get_float32_matmul_precision(),
        "gl": gl_renderer(),
    }
    if getattr(device, "type", None) == "cuda":
        index = device.index if device.index is not None else torch.cuda.current_device()
        entry["gpu"] = {"name": torch.cuda.get_device_name(index), "cuda": torch.version.cuda,
                        "cudnn": torch.backends.cudnn.version()}
    return entry


def _dist_version(name: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def append(run_root: Path, entry: dict[str, Any]) -> None:
    """Whole-file atomic rewrite: a kill leaves the old file or the new one, never half a line."""
    path = Path(run_root) / PROVENANCE_FILE
    old = path.read_bytes() if path.exists() else b""
    if old and not old.endswith(b"\n"):
        old += b"\n"
    line = (json.dumps(entry, sort_keys=True) + "\n").encode()
    fileio.atomic_write(path, lambda f: f.write(old + line))


def read(run_root: Path) -> list[dict[str, Any]]:
    """Every readable entry, oldest first; [] for a run without the file."""
    path = Path(run_root) / PROVENANCE_FILE
    if not path.exists():
        return []
    entries = []
    for line in path.read_text(errors="replace").splitlines():
        try:
            entry = json.loads(line)
        except ValueError:
            continue
        if isinstance(entry, dict):
            entries.append(entry)
    return entries


def short_commit(entry: dict[str, Any]) -> str:
    """'abc1234', 'abc1234+dirty', 'version 0.1.0' or UNRECORDED."""
    code = entry.get("code") or {}
    commit = code.get("commit")
    if commit:
        return str(commit)[:7] + ("+dirty" if code.get("dirty") else "")
    return f"version {code['version']}" if code.get("version") else UNRECORDED
