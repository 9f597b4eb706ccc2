"""Crash-safe file writing: a file the user made is either its old self or its new self, never half.

Every episode, checkpoint and rewritten log goes through `atomic_write`: the bytes land in a hidden
temp file beside the target, are fsync'd, and only then renamed over it. A kill -9, a power cut or
a full disk mid-write leaves the old file untouched (at worst a stale temp file, which
`cleanup_temp_files` removes on the next start).
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

from dreaming_cli.errors import UserError

TEMP_SUFFIX = ".tmp"
MIN_FREE_BYTES = 50 * 2**20
"""Refuse to start a run with less free space than this: the first episode file would not fit."""
WRITE_PROBE = "write-probe"
"""The file `check_writable` writes (as a temp file) and removes."""


def atomic_write(path: str | os.PathLike[str], write_fn: Callable[[BinaryIO], object]) -> None:
    """Write `path` by calling `write_fn(binary_file)`, atomically and durably.

    On any exception (ENOSPC included) the temp file is removed and the exception re-raised, so
    the target keeps its previous content, or stays absent.
    """
    path = Path(path)
    fd, tmp = _open_temp(path)
    try:
        with os.fdopen(fd, "wb") as f:
            write_fn(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def temp_path_for(path: Path) -> Path:
    """A fresh hidden temp name beside `path`: '.<name>.<random>.tmp' (what cleanup removes)."""
    return path.with_name(f".{path.name}.{secrets.token_hex(4)}{TEMP_SUFFIX}")


def _open_temp(path: Path) -> tuple[int, Path]:
    # os.open with mode 0o666 honours the umask, unlike mkstemp's 0o600, so the final file gets
    # the permissions a plain open() would have given it.
    while True:
        tmp = temp_path_for(path)
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), tmp
        except FileExistsError:
            continue


def fsync_dir(directory: Path) -> None:
    """Make a rename inside `directory` durable. A no-op where directories can't be opened."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some filesystems (and Windows) refuse fsync on a directory; the rename still holds
    finally:
        os.close(fd)


def check_writable(directory: str | os.PathLike[str], min_free_bytes: int = MIN_FREE_BYTES) -> None:
    """Create `directory` if needed and prove we can write there, before days of training start.

    Raises UserError with a one-line reason (permission, read-only filesystem, full disk).
    """
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = temp_path_for(directory / WRITE_PROBE)
        try:
            with open(probe, "wb") as f:
                f.write(b"dreaming write probe\n")
                f.flush()
                os.fsync(f.fileno())
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(probe)
        free = shutil.disk_usage(directory).free
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise UserError(f"Run directory {directory} is not writable: {reason}") from exc
    if free < min_free_bytes:
        raise UserError(
            f"Run directory {directory} is not writable: only {free / 2**20:.0f} MB free, "
            f"need at least {min_free_bytes / 2**20:.0f} MB"
        )


def check_output_file(path: str | os.PathLike[str], option: str) -> Path:
    """A file a command will write at its end (`--out`, `--json`): its folder exists and takes a
    file, and the path is no folder. Checked before the work, so a wrong path costs nothing;
    UserError with a one-line reason otherwise."""
    path = Path(path)
    if not path.parent.resolve().is_dir():
        raise UserError(f"Folder of {option} does not exist: {path.parent}")
    if path.is_dir():
        raise UserError(f"{option} is a directory: {path}")
    try:
        fd, probe = _open_temp(path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UserError(f"Cannot write {option} {path}: {exc.strerror or exc}") from exc
    return path


def cleanup_temp_files(
    directory: str | os.PathLike[str], *, min_age_s: float = 300.0, targets: Iterable[str] | None = None,
) -> list[Path]:
    """Remove '.*.tmp' files a killed run left in `directory` (not recursive); return them.

    Only files untouched for `min_age_s` go: a temp file that is younger may belong to a writer
    that is still running (say `dreaming eval` started beside a live `train`), and deleting it
    would make that writer's rename fail. `targets` limits the sweep to the temp files of those
    file names (a writer that holds the lock on them may pass min_age_s=0).
    """
    directory = Path(directory)
    if not directory.is_dir():
        return []
    removed = []
    now = time.time()
    prefixes = None if targets is None else tuple(f".{name}." for name in targets)
    for tmp in directory.glob(f".*{TEMP_SUFFIX}"):
        if prefixes is not None and not tmp.name.startswith(prefixes):
            continue
        try:
            if not tmp.is_file() or now - tmp.stat().st_mtime < min_age_s:
                continue
            tmp.unlink()
        except FileNotFoundError:
            continue  # another cleaner, or the writer itself, got there first
        removed.append(tmp)
    return removed


@contextlib.contextmanager
def exclusive_lock(path: str | os.PathLike[str], what: str) -> Iterator[None]:
    """Hold an advisory lock on `path` (created if missing) for the `with` block, or raise
    UserError if another process holds it. The OS drops the lock when its holder dies, kill -9
    included, so a killed run never leaves its folder locked. Where there is no `fcntl`
    (Windows) the block runs unguarded."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            raise UserError(f"{what} is in use by another process (pid {holder}); wait for it to "
                            "finish or stop it first") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)  # for the message above; the lock is the flock
        yield
    finally:
        os.close(fd)
