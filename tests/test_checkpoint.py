import dataclasses
import errno
import os
import pickle
import random
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from dreaming_cli.errors import CheckpointError
from dreaming_cli.training import checkpoint as ckpt
from dreaming_cli.training.checkpoint import (
    FORMAT,
    FORMAT_VERSION,
    CheckpointDir,
    load_checkpoint,
    plain,
    restore_rng_states,
    rng_states,
    save_checkpoint,
)


@dataclasses.dataclass
class _Net:
    hidden: int = 8
    act: str = "elu"


@dataclasses.dataclass
class _Config:
    seed: int = 3
    lr: float = 6e-4
    tasks: tuple[str, ...] = ("cheetah_run",)
    net: _Net = dataclasses.field(default_factory=_Net)
    logdir: str | None = None


def real_payload(np_rng: np.random.Generator, step: int = 10) -> dict:
    """What the training loop saves: modules, an optimiser that has stepped, counters, RNGs, config."""
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.LayerNorm(4), torch.nn.Linear(4, 1))
    optim = torch.optim.Adam(model.parameters(), lr=1e-3, eps=1e-5)
    model(torch.randn(5, 3)).pow(2).mean().backward()
    optim.step()
    return {
        "step": step,
        "env_steps": 2 * step,
        "agent": model.state_dict(),
        "optim": optim.state_dict(),
        "rng": rng_states(np_rng),
        "config": dataclasses.asdict(_Config()),
    }


def assert_same(a, b):
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b)
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            assert_same(a[key], b[key])
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b)
        for x, y in zip(a, b):
            assert_same(x, y)
    else:
        assert a == b and type(a) is type(b)


def test_round_trip_under_weights_only(tmp_path):
    np_rng = np.random.default_rng(5)
    payload = real_payload(np_rng)
    path = tmp_path / "c.pt"
    save_checkpoint(path, payload)
    loaded = load_checkpoint(path)
    assert loaded["format"] == FORMAT and loaded["format_version"] == FORMAT_VERSION
    assert isinstance(loaded["package_version"], str)
    for key in payload:
        assert_same(payload[key], loaded[key])
    # Every kind of value loads with torch's own strict loader, not only through ours.
    direct = torch.load(path, map_location="cpu", weights_only=True)
    assert_same(payload["optim"], direct["optim"])
    # The state dicts go back into fresh objects.
    model = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.LayerNorm(4), torch.nn.Linear(4, 1))
    model.load_state_dict(loaded["agent"])
    optim = torch.optim.Adam(model.parameters())
    optim.load_state_dict(loaded["optim"])
    assert optim.param_groups[0]["eps"] == 1e-5


def test_rng_states_restore_the_same_draws(tmp_path):
    np_rng = np.random.default_rng(11)
    np_rng.random(3)
    save_checkpoint(tmp_path / "c.pt", {"rng": rng_states(np_rng)})
    expected = (torch.rand(4), np_rng.random(4), [random.random() for _ in range(4)])
    torch.rand(100), np_rng.random(100), random.random()  # the run goes on, then is killed
    fresh = np.random.default_rng(999)
    restore_rng_states(load_checkpoint(tmp_path / "c.pt")["rng"], fresh)
    assert torch.equal(torch.rand(4), expected[0])
    np.testing.assert_array_equal(fresh.random(4), expected[1])
    assert [random.random() for _ in range(4)] == expected[2]


def test_plain_makes_numpy_states_loadable(tmp_path):
    mt = np.random.Generator(np.random.MT19937(3))
    state = plain(mt.bit_generator.state)  # holds a uint32 array before plain()
    save_checkpoint(tmp_path / "c.pt", {"mt": state, "x": plain({"a": np.float64(1.5), "p": Path("/r")})})
    loaded = load_checkpoint(tmp_path / "c.pt")
    assert loaded["x"] == {"a": 1.5, "p": "/r"}
    other = np.random.Generator(np.random.MT19937(0))
    other.bit_generator.state = loaded["mt"]
    np.testing.assert_array_equal(other.random(5), mt.random(5))


@pytest.mark.parametrize(
    "value, where",
    [
        (np.float64(1.0), "payload['config']['lr']"),
        (Path("/runs/a"), "payload['config']['lr']"),
        (np.zeros(3), "payload['config']['lr']"),
        (_Net(), "payload['config']['lr']"),
    ],
)
def test_save_refuses_what_cannot_be_loaded_back(tmp_path, value, where):
    with pytest.raises(TypeError, match="^" + re.escape(where) + " is a "):
        save_checkpoint(tmp_path / "c.pt", {"config": {"lr": value}})
    assert not (tmp_path / "c.pt").exists()


def test_save_refuses_reserved_keys(tmp_path):
    with pytest.raises(ValueError, match="reserved"):
        save_checkpoint(tmp_path / "c.pt", {"format": "mine"})


def test_failed_save_keeps_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "c.pt"
    save_checkpoint(path, {"step": 1})

    def full_disk(obj, f):
        f.write(b"PK\x03\x04 partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full_disk)
    with pytest.raises(OSError):
        save_checkpoint(path, {"step": 2})
    monkeypatch.undo()
    assert load_checkpoint(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]


# ------------------------------------------------------------------------------- directory
def test_checkpoint_dir_latest_and_pruning(tmp_path):
    directory = CheckpointDir(tmp_path / "ckpt", keep=2)
    assert directory.latest() is None
    for step in (100, 2000, 30000):
        path = directory.save(step, {"step": step})
    assert path.name == "step_000030000.pt"
    names = sorted(p.name for p in directory.directory.iterdir())
    assert names == ["latest.pt", "step_000002000.pt", "step_000030000.pt"]
    assert os.path.samefile(directory.directory / "latest.pt", path)
    assert directory.latest() == path
    assert load_checkpoint(directory.directory / "latest.pt")["step"] == 30000
    # Only latest.pt left (a user copied it alone): it is still found.
    for _, step_path in directory.steps():
        step_path.unlink()
    assert directory.latest() == directory.directory / "latest.pt"
    assert load_checkpoint(directory.latest())["step"] == 30000


def test_a_final_checkpoint_outlives_pruning(tmp_path):
    """The checkpoint a run finished with stays as final_{step}.pt however many saves follow
    (a run extended by --steps), the same file as its step file while that one lasts."""
    directory = CheckpointDir(tmp_path, keep=1)
    directory.save(100, {"step": 100})
    ended = directory.save(200, {"step": 200}, final=True)
    assert os.path.samefile(tmp_path / "final_000000200.pt", ended)
    for step in (300, 400):
        directory.save(step, {"step": step})
    assert [step for step, _ in directory.steps()] == [400]
    assert [(step, load_checkpoint(path)["step"]) for step, path in directory.finals()] == [(200, 200)]
    assert load_checkpoint(directory.latest())["step"] == 400
    # A second call (the trainer's, on resuming a finished run) keeps what is there.
    assert directory.keep_final(directory.latest(), 200) == tmp_path / "final_000000200.pt"
    assert load_checkpoint(tmp_path / "final_000000200.pt")["step"] == 200


def test_kill_between_step_file_and_latest_resumes_newest(tmp_path):
    directory = CheckpointDir(tmp_path)
    directory.save(1, {"step": 1})
    save_checkpoint(tmp_path / "step_000000002.pt", {"step": 2})  # killed before relinking latest
    assert load_checkpoint(tmp_path / "latest.pt")["step"] == 1
    assert load_checkpoint(directory.latest())["step"] == 2


def test_keep_none_keeps_everything_and_default_is_five(tmp_path):
    every = CheckpointDir(tmp_path / "all", keep=None)
    default = CheckpointDir(tmp_path / "default")
    for step in range(7):
        every.save(step, {"step": step})
        default.save(step, {"step": step})
    assert len(every.steps()) == 7
    assert [step for step, _ in default.steps()] == [2, 3, 4, 5, 6]
    with pytest.raises(ValueError):
        CheckpointDir(tmp_path, keep=0)


def test_latest_falls_back_to_copy_without_hard_links(tmp_path, monkeypatch):
    def no_links(src, dst):
        raise OSError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(ckpt.os, "link", no_links)
    directory = CheckpointDir(tmp_path)
    directory.save(1, {"step": 1})
    directory.save(2, {"step": 2})
    latest = tmp_path / "latest.pt"
    assert not os.path.samefile(latest, tmp_path / "step_000000002.pt")
    assert latest.read_bytes() == (tmp_path / "step_000000002.pt").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest.pt", "step_000000001.pt", "step_000000002.pt"]


# ------------------------------------------------------------------------------- load errors
def _error(path) -> str:
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_missing_file_and_directory(tmp_path):
    assert _error(tmp_path / "nope.pt") == f"Checkpoint not found: {tmp_path / 'nope.pt'}"
    assert "is a directory" in _error(tmp_path)


@pytest.mark.parametrize("keep", [0, 10, 0.5, -1])
def test_truncated_checkpoint(tmp_path, keep):
    path = tmp_path / "c.pt"
    save_checkpoint(path, real_payload(np.random.default_rng(0)))
    data = path.read_bytes()
    cut = int(len(data) * keep) if isinstance(keep, float) else (keep if keep >= 0 else len(data) - 1)
    path.write_bytes(data[:cut])
    assert _error(path).startswith(f"{path} is not a readable checkpoint (truncated or corrupt): ")


def test_truncated_legacy_pickle_checkpoint(tmp_path):
    path = tmp_path / "c.pt"
    document = {"format": FORMAT, "format_version": 1, "w": torch.ones(100)}
    torch.save(document, path, _use_new_zipfile_serialization=False)
    path.write_bytes(path.read_bytes()[:40])
    assert "is not a readable checkpoint (truncated or corrupt)" in _error(path)


def test_files_from_other_programs(tmp_path):
    cases = {
        "state_dict.pt": lambda p: torch.save({"weight": torch.ones(2)}, p),
        "tensor.pt": lambda p: torch.save(torch.ones(2), p),
        "episode.npz": lambda p: np.savez(p, image=np.zeros(3)),
        "dict.pkl": lambda p: p.write_bytes(pickle.dumps({"a": 1})),
        "notes.txt": lambda p: p.write_text("hello\n"),
        "noise.bin": lambda p: p.write_bytes(bytes(range(256)) * 4),
    }
    for name, write in cases.items():
        path = tmp_path / name
        write(path)
        assert _error(path) == f"{path} is not a dreaming checkpoint", name


def test_incompatible_format_version(tmp_path):
    path = tmp_path / "future.pt"
    torch.save({"format": FORMAT, "format_version": 2, "package_version": "9.1.0", "agent": {}}, path)
    assert _error(path) == (
        f"{path} was written by checkpoint format 2 (dreaming 9.1.0); this dreaming reads format 1"
    )


def _write_marker(path):
    Path(path).write_text("pwned")
    return {}


class _Evil:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (_write_marker, (self.marker,))


@pytest.mark.parametrize("legacy", [False, True])
def test_crafted_pickle_is_refused_without_running_code(tmp_path, legacy):
    marker = tmp_path / "marker"
    path = tmp_path / "evil.pt"
    document = {"format": FORMAT, "format_version": 1, "package_version": "0.1.0", "agent": _Evil(marker)}
    torch.save(document, path, _use_new_zipfile_serialization=not legacy)
    # The file really is armed: an unsafe load runs the code.
    torch.load(path, weights_only=False)
    assert marker.exists()
    marker.unlink()
    assert _error(path) == (
        f"{path} contains objects that are not plain tensors/metadata; refusing to load untrusted pickle"
    )
    assert not marker.exists()


@pytest.mark.parametrize("protocol", [2, pickle.HIGHEST_PROTOCOL])
def test_plain_pickle_with_code_is_refused(tmp_path, protocol):
    marker = tmp_path / "marker"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps(_Evil(marker), protocol=protocol))
    message = _error(path)
    if protocol == 2:
        assert message.endswith("refusing to load untrusted pickle")
    else:  # torch.save never writes this protocol, so it is refused before any object is read
        assert message == f"{path} is not a dreaming checkpoint"
    assert not marker.exists()
