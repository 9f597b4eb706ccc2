"""Checkpoints: state dicts plus plain metadata, written atomically, read without running any pickle code.

A checkpoint is one `torch.save`d dict: the caller's payload (module and optimiser state dicts,
step counters, RNG states, the config as a plain dict) plus `format`, `format_version` and
`package_version`. Everything in it must load under `torch.load(weights_only=True)`, which refuses
arbitrary objects, so opening a checkpoint someone sent you cannot run their code. `save_checkpoint`
checks this before writing, so a payload that could not be read back fails at the first save, not
at a resume days later.
"""

from __future__ import annotations

import collections
import importlib.metadata
import io
import os
import pickle
import random
import re
import shutil
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

import dreaming_cli
from dreaming_cli import fileio
from dreaming_cli.errors import CheckpointError
from dreaming_cli.training.checkpoint_path import check_checkpoint_path

FORMAT = "dreaming-checkpoint"
FORMAT_VERSION = 1
METADATA_KEYS = ("format", "format_version", "package_version")
_LEAF_TYPES = (int, float, bool, str, bytes, complex, type(None), torch.dtype, torch.device, torch.Size)
_CONTAINER_TYPES = (dict, collections.OrderedDict, list, tuple, set)


def package_version() -> str:
    version = getattr(dreaming_cli, "__version__", None)
    if version:
        return str(version)
    try:
        return importlib.metadata.version("dreaming")
    except importlib.metadata.PackageNotFoundError:
        return "0.1.0"


# --------------------------------------------------------------------------------- saving
def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write `payload` plus format metadata to `path` atomically (old file intact on failure)."""
    clash = [key for key in METADATA_KEYS if key in payload]
    if clash:
        raise ValueError(f"Checkpoint payload may not set the reserved keys {clash}")
    _check_plain(payload, "payload")
    document = {"format": FORMAT, "format_version": FORMAT_VERSION, "package_version": package_version(), **payload}
    # Serialised in memory first: torch.save turns a failed file write (a full disk) into a
    # RuntimeError that hides the errno, while the file write below raises the OSError itself.
    buffer = io.BytesIO()
    torch.save(document, buffer)
    fileio.atomic_write(path, lambda f: f.write(buffer.getbuffer()))


def _check_plain(obj: Any, where: str) -> None:
    """Raise TypeError naming the first value that torch.load(weights_only=True) would refuse."""
    kind = type(obj)
    if isinstance(obj, torch.Tensor) and kind in (torch.Tensor, torch.nn.Parameter):
        return
    if kind in _LEAF_TYPES:  # exact types: np.float64 subclasses float but is refused on load
        return
    if kind in _CONTAINER_TYPES:
        if isinstance(obj, dict):
            for key, value in obj.items():
                _check_plain(key, f"{where} key {key!r}")
                _check_plain(value, f"{where}[{key!r}]")
        else:
            for i, value in enumerate(obj):
                _check_plain(value, f"{where}[{i}]")
        return
    raise TypeError(
        f"{where} is a {kind.__module__}.{kind.__qualname__}, which a weights-only checkpoint cannot hold; "
        "convert it to tensors, numbers, strings, lists or dicts (see checkpoint.plain)"
    )


def plain(obj: Any) -> Any:
    """Turn numpy values and paths into types a weights-only checkpoint holds (tuples stay tuples)."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, dict):
        return {plain(key): plain(value) for key, value in obj.items()}
    if isinstance(obj, tuple):  # namedtuples become plain tuples
        return tuple(plain(value) for value in obj)
    if isinstance(obj, list):
        return [plain(value) for value in obj]
    return obj


def rng_states(np_rng: np.random.Generator) -> dict[str, Any]:
    """Every RNG a run draws from, as plain values: torch's, the numpy Generator's, python's, and
    each CUDA device's where the run has used CUDA (its posterior noise, crops and exploration
    draw from there)."""
    states = {
        "torch": torch.get_rng_state(),
        "numpy": plain(np_rng.bit_generator.state),
        "python": random.getstate(),
    }
    if torch.cuda.is_initialized():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def restore_rng_states(states: dict[str, Any], np_rng: np.random.Generator, *, cuda: bool = False) -> None:
    """Inverse of `rng_states`: the next draws repeat those the saved run would have made. With
    `cuda` (the run resumes on a CUDA device), the CUDA generators too, when the checkpoint has
    them for as many devices as this machine has; a run that moves between the CPU and CUDA, or
    to a machine with another number of GPUs, draws anew there."""
    torch.set_rng_state(states["torch"])
    np_rng.bit_generator.state = states["numpy"]
    random.setstate(states["python"])
    saved = states.get("cuda")
    if cuda and saved is not None and len(saved) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(saved)


# --------------------------------------------------------------------------------- loading
def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a checkpoint on the CPU; every way it can be wrong becomes a one-line CheckpointError."""
    path = check_checkpoint_path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as exc:
        raise CheckpointError(f"{path} could not be read: {exc.strerror or exc}") from exc
    if not head:
        raise CheckpointError(f"{path} is not a readable checkpoint (truncated or corrupt): the file is empty")
    if not (head.startswith(b"PK\x03\x04") or head.startswith(b"\x80")):  # torch zip, or legacy pickle
        raise CheckpointError(f"{path} is not a dreaming checkpoint")
    try:
        with warnings.catch_warnings():  # torch warns about other programs' pickle protocols
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            document = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        text = str(exc).lower()
        if "unsupported operand" in text:  # a pickle in a protocol torch.save never writes
            raise CheckpointError(f"{path} is not a dreaming checkpoint") from exc
        if "weights only" in text or "weights_only" in text:
            raise CheckpointError(
                f"{path} contains objects that are not plain tensors/metadata; refusing to load untrusted pickle"
            ) from exc
        raise CheckpointError(f"{path} is not a readable checkpoint (truncated or corrupt): {_one_line(exc)}") from exc
    except (RuntimeError, EOFError, ValueError, OSError, KeyError, zipfile.BadZipFile) as exc:
        if _is_foreign_zip(path) or "magic number" in str(exc).lower():  # a zip or pickle, not torch's
            raise CheckpointError(f"{path} is not a dreaming checkpoint") from exc
        raise CheckpointError(f"{path} is not a readable checkpoint (truncated or corrupt): {_one_line(exc)}") from exc
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a dreaming checkpoint")
    version = document.get("format_version")
    if version != FORMAT_VERSION:
        written_by = document.get("package_version", "unknown version")
        raise CheckpointError(
            f"{path} was written by checkpoint format {version} (dreaming {written_by}); "
            f"this dreaming reads format {FORMAT_VERSION}"
        )
    return document


def _is_foreign_zip(path: Path) -> bool:
    """A whole zip archive (its directory is intact) that holds no torch pickle: an .npz, say."""
    try:
        with zipfile.ZipFile(path) as archive:
            return not any(name.endswith("data.pkl") for name in archive.namelist())
    except (zipfile.BadZipFile, OSError):
        return False


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


# --------------------------------------------------------------------------------- directory
class CheckpointDir:
    """`step_{step:09d}.pt` files plus `latest.pt`, a hard link to the newest, each swapped in atomically.

    `keep` bounds the disk used: after each save only the newest `keep` step files stay (default 5,
    a few hundred MB for a Dreamer-sized agent); None keeps every one. `latest.pt` is a separate
    link, so pruning never removes what it points at. The checkpoint a run finished with is
    also `final_{step:09d}.pt`, which pruning never touches: a run extended by a larger
    `--steps` keeps the agent it ended with before.
    """

    LATEST = "latest.pt"
    _STEP_RE = re.compile(r"^step_(\d+)\.pt$")
    _FINAL_RE = re.compile(r"^final_(\d+)\.pt$")

    def __init__(self, directory: Path, *, keep: int | None = 5) -> None:
        if keep is not None and keep < 1:
            raise ValueError(f"keep must be None or >= 1, got {keep}")
        self.directory = Path(directory)
        self.keep = keep

    def save(self, step: int, payload: dict[str, Any], *, final: bool = False) -> Path:
        """Write the step file, point latest.pt at it (and with `final`, keep it as the final_
        file), prune; return the step file's path."""
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.directory / f"step_{step:09d}.pt"
        save_checkpoint(path, payload)
        self._point_latest_at(path)
        if final:
            self.keep_final(path, step)
        self._prune()
        return path

    def keep_final(self, path: Path, step: int) -> Path:
        """`final_{step}.pt`, the same file as `path` (a hard link, else a copy); kept as it is
        if it exists already."""
        final = self.directory / f"final_{step:09d}.pt"
        if not final.exists():
            self._link(path, final)
        return final

    def finals(self) -> list[tuple[int, Path]]:
        """(step, path) of every final file, oldest first."""
        return self._matching(self._FINAL_RE)

    def steps(self) -> list[tuple[int, Path]]:
        """(step, path) of every step file, oldest first."""
        return self._matching(self._STEP_RE)

    def _matching(self, pattern: re.Pattern) -> list[tuple[int, Path]]:
        if not self.directory.is_dir():
            return []
        found = []
        for path in self.directory.iterdir():
            match = pattern.match(path.name)
            if match:
                found.append((int(match.group(1)), path))
        return sorted(found)

    def latest(self) -> Path | None:
        """The checkpoint to resume from: the newest step file, else latest.pt, else None.

        The step file wins because a kill between writing it and relinking latest.pt leaves
        latest.pt one checkpoint behind; both are complete files either way.
        """
        steps = self.steps()
        if steps:
            return steps[-1][1]
        latest = self.directory / self.LATEST
        return latest if latest.is_file() else None

    def _point_latest_at(self, path: Path) -> None:
        self._link(path, self.directory / self.LATEST)

    def _link(self, path: Path, target: Path) -> None:
        """`target` becomes the same file as `path`, swapped in atomically."""
        tmp = fileio.temp_path_for(target)
        try:
            os.link(path, tmp)
        except OSError:  # no hard links here (FAT, some network mounts): copy instead
            with open(path, "rb") as source:
                fileio.atomic_write(target, lambda f: shutil.copyfileobj(source, f))
            return
        try:
            os.replace(tmp, target)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        fileio.fsync_dir(self.directory)

    def _prune(self) -> None:
        if self.keep is None:
            return
        for _, path in self.steps()[: -self.keep]:
            path.unlink(missing_ok=True)
