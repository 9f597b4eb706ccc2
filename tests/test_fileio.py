import errno
import os
import time

import pytest

from dreaming_cli import fileio
from dreaming_cli.errors import UserError


def _temps(directory):
    return sorted(p.name for p in directory.glob(".*.tmp"))


def test_atomic_write_creates_and_replaces(tmp_path):
    target = tmp_path / "a.bin"
    fileio.atomic_write(target, lambda f: f.write(b"one"))
    assert target.read_bytes() == b"one"
    fileio.atomic_write(target, lambda f: f.write(b"two"))
    assert target.read_bytes() == b"two"
    assert _temps(tmp_path) == []


def test_disk_full_mid_write_keeps_old_file_and_no_temp(tmp_path):
    target = tmp_path / "episode.npz"
    target.write_bytes(b"old content")

    def fill_disk(f):
        f.write(b"x" * 10_000)  # part of the new content reaches the temp file...
        raise OSError(errno.ENOSPC, "No space left on device")  # ...then the disk is full

    with pytest.raises(OSError, match="No space"):
        fileio.atomic_write(target, fill_disk)
    assert target.read_bytes() == b"old content"
    assert _temps(tmp_path) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode.npz"]


def test_failure_in_fsync_or_interrupt_leaves_no_trace(tmp_path, monkeypatch):
    target = tmp_path / "new.bin"

    def broken_fsync(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(fileio.os, "fsync", broken_fsync)
    with pytest.raises(OSError):
        fileio.atomic_write(target, lambda f: f.write(b"data"))
    monkeypatch.undo()

    def interrupted(f):
        f.write(b"half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fileio.atomic_write(target, interrupted)
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_written_file_has_default_permissions(tmp_path):
    target = tmp_path / "perm.bin"
    fileio.atomic_write(target, lambda f: f.write(b"x"))
    plain = tmp_path / "plain.bin"
    plain.write_bytes(b"x")
    assert target.stat().st_mode == plain.stat().st_mode


def test_check_writable_creates_directory(tmp_path):
    run = tmp_path / "runs" / "a"
    fileio.check_writable(run)
    assert run.is_dir()
    assert list(run.iterdir()) == []  # the probe is gone


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere")
def test_check_writable_read_only_directory(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(UserError, match=r"^Run directory .*locked is not writable: ") as info:
            fileio.check_writable(locked)
        assert "\n" not in str(info.value)
    finally:
        locked.chmod(0o700)


def test_check_writable_path_is_a_file(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(UserError, match="is not writable"):
        fileio.check_writable(blocker / "run")


def test_check_writable_needs_free_space(tmp_path):
    with pytest.raises(UserError, match=r"is not writable: only \d+ MB free, need at least"):
        fileio.check_writable(tmp_path, min_free_bytes=2**62)


def test_cleanup_removes_stale_temp_files_only(tmp_path):
    stale = tmp_path / ".000001-10.npz.abcd1234.tmp"
    fresh = tmp_path / ".latest.pt.beef0000.tmp"
    keep = [tmp_path / "000001-10.npz", tmp_path / "notes.tmp", tmp_path / ".hidden"]
    for path in [stale, fresh, *keep]:
        path.write_bytes(b"x")
    old = time.time() - 3600
    os.utime(stale, (old, old))
    assert fileio.cleanup_temp_files(tmp_path) == [stale]
    assert not stale.exists() and fresh.exists()  # a live writer may own the fresh one
    assert fileio.cleanup_temp_files(tmp_path, min_age_s=0) == [fresh]
    assert all(path.exists() for path in keep)
    assert fileio.cleanup_temp_files(tmp_path / "missing") == []


def test_check_writable_permission_denied_is_one_line(tmp_path, monkeypatch):
    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(fileio, "open", denied, raising=False)
    with pytest.raises(UserError) as info:
        fileio.check_writable(tmp_path)
    assert str(info.value) == f"Run directory {tmp_path} is not writable: Permission denied"
