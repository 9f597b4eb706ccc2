"""What survives what, with real `dreaming train` subprocesses: kill -9 at several moments, a loss
that overflows to inf, a disk that fills up. After each, what is on disk is whole, and the same
command resumes from it, losing at most the episode under way.
"""
from __future__ import annotations

import hashlib
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from dreaming_cli.config import build_config
from dreaming_cli.training.checkpoint import load_checkpoint
from dreaming_cli.training.metrics import read_metrics
from dreaming_cli.training.run_dir import RunDir
from dreaming_cli.parts import built_trainer

STEPS = 600
# Episodes of 100 env steps (50 agent steps), a checkpoint after each, updates from step 200 on in
# phases every 50 env steps (mid-episode too), no periodic eval: the final eval ends the run.
TRAIN = [
    "train", "cartpole-balance", "--preset", "smoke", "--steps", str(STEPS),
    "--set", "train.checkpoint_every=100", "--set", "train.train_every=50", "--set", "train.train_steps=6",
    "--set", "train.eval_every=1000000", "--set", "train.threads=1",
]
REPEAT = 2  # the smoke preset's env.action_repeat
TEMP = re.compile(r"^\..+\.tmp$")


def train_process(run: Path, *args: str, log: Path) -> subprocess.Popen:
    with open(log, "ab") as err:
        return subprocess.Popen([sys.executable, "-m", "dreaming_cli", *args, "--logdir", str(run)],
                                stdout=subprocess.DEVNULL, stderr=err)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def files(run: Path, folder: str, pattern: str) -> dict[str, str]:
    return {p.name: sha256(p) for p in sorted((run / folder).glob(pattern)) if not TEMP.match(p.name)}


def temp_files(run: Path) -> list[Path]:
    return [p for p in run.rglob("*") if TEMP.match(p.name)]


def wait_until(proc: subprocess.Popen, condition: Callable[[], bool], timeout: float = 120.0,
               poll: float = 0.005) -> bool:
    """Poll `condition` while `proc` runs; True if it held before the process ended."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(poll)
    raise AssertionError("timed out waiting on the training process")


def lock_holder(run: Path) -> str | None:
    lock = run / "run.lock"
    return lock.read_text().strip() if lock.exists() else None


def kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    proc.wait()


def checkpoint_steps(run: Path) -> dict[str, int]:
    """Every checkpoint file, loaded as `dreaming eval` would: name -> env steps."""
    return {p.name: int(load_checkpoint(p)["counters"]["step"]) for p in (run / "checkpoints").glob("*.pt")}


def assert_whole(run: Path) -> dict:
    """Every file a kill may have hit reads back; returns what is on disk."""
    episodes = files(run, "episodes", "*.npz")
    for name in episodes:
        with np.load(run / "episodes" / name, allow_pickle=False) as data:
            assert set(data.files) == {"image", "action", "reward", "discount"}
            assert len(data["reward"]) == int(name.split("-")[1][:-4]) + 1
    steps = checkpoint_steps(run)
    rows = read_metrics(run / "metrics.jsonl") if (run / "metrics.jsonl").exists() else []
    return {"episodes": episodes, "checkpoints": steps, "rows": rows,
            "frontier": max([*steps.values(), 0, sum(episode_steps(episodes))])}


def episode_steps(episodes: dict[str, str]) -> list[int]:
    return [REPEAT * int(name.split("-")[1][:-4]) for name in episodes]


def test_kill_9_anywhere_then_resume(tmp_path):
    run, log = tmp_path / "run", tmp_path / "stderr.txt"
    rng = random.Random(0)
    ckpts, eps = run / "checkpoints", run / "episodes"

    def count(folder: Path, pattern: str) -> int:
        return len([p for p in folder.glob(pattern) if not TEMP.match(p.name)]) if folder.is_dir() else 0

    def temps() -> set[str]:
        return {p.name for d in (ckpts, eps) if d.is_dir() for p in d.iterdir() if TEMP.match(p.name)}

    def after(condition: Callable[[], bool], delay: float) -> Callable[[], bool]:
        since = []

        def check() -> bool:
            if not since and condition():
                since.append(time.monotonic())
            return bool(since) and time.monotonic() - since[0] >= delay
        return check

    def kill_points():
        # 1. Right after the first checkpoint's step file lands (latest.pt may not point at it yet).
        yield "first checkpoint", lambda: (ckpts / "step_000000100.pt").exists()
        # 2. Mid-write of the next episode or checkpoint if the poll catches the temp file, else
        #    right after the next episode file, before its checkpoint.
        n, left = count(eps, "*.npz"), temps()  # temp files an earlier kill left don't count
        yield "mid-write", lambda: bool(temps() - left) or count(eps, "*.npz") > n
        # 3. Past the prefill, at a random moment of an episode with update phases in it.
        n = count(eps, "*.npz")
        yield "mid-episode, updates", after(lambda: count(eps, "*.npz") > n, rng.uniform(0.3, 1.5))
        # 4. After the final eval's row, before (or while) the final checkpoint is written.
        yield "final save", lambda: b'"final"' in ((run / "metrics.jsonl").read_bytes()
                                                   if (run / "metrics.jsonl").exists() else b"")

    history = []  # what was on disk after each kill
    for name, condition in kill_points():
        proc = train_process(run, *TRAIN, log=log)
        if name == "final save":  # meanwhile a second `train` on the same folder is refused
            assert wait_until(proc, lambda pid=str(proc.pid): lock_holder(run) == pid)
            second = subprocess.run([sys.executable, "-m", "dreaming_cli", *TRAIN, "--logdir", str(run)],
                                    capture_output=True, text=True, timeout=120, check=False)
            assert second.returncode == 2
            assert second.stderr == (f"Error: Run directory {run} is in use by another process (pid {proc.pid}); "
                                     "wait for it to finish or stop it first\n")
        hit = wait_until(proc, condition)
        kill(proc)
        assert hit or proc.returncode == 0, log.read_text()
        state = assert_whole(run)  # nothing a kill left is half-written (only temp files may be)
        if history:
            check_resumed(history[-1], state)
        history.append(state)

    # A kill mid-write leaves temp files, fresh ones: they go on resume. A fresh temp file of a
    # file the trainer doesn't own (a `dreaming eval --json` running beside it, say) stays.
    checkpoint = next(iter(sorted(ckpts.glob("step_*.pt"))))
    (ckpts / ".step_000000900.pt.0badf00d.tmp").write_bytes(checkpoint.read_bytes()[:1000])
    (eps / ".000099-50.npz.0badf00d.tmp").write_bytes(b"PK\x03\x04")
    (run / ".metrics.jsonl.0badf00d.tmp").write_bytes(b'{"step": 1')
    foreign = run / ".scores.json.0badf00d.tmp"
    foreign.write_bytes(b"{")

    proc = train_process(run, *TRAIN, log=log)
    assert proc.wait(timeout=300) == 0, log.read_text()
    final = assert_whole(run)
    check_resumed(history[-1], final)

    assert temp_files(run) == [foreign]
    latest = load_checkpoint(ckpts / "latest.pt")
    newest = max(ckpts.glob("step_*.pt"))
    assert sha256(ckpts / "latest.pt") == sha256(newest)
    assert latest["counters"]["finished"] is True and latest["counters"]["step"] >= STEPS
    # Nothing lost, nothing counted twice: the episodes on disk are the run's episodes, and the
    # step counter is their env steps (each kill lost at most the episode under way).
    names = sorted(final["episodes"])
    assert names == [f"{i:06d}-50.npz" for i in range(len(names))]
    assert latest["counters"]["episodes"] == len(names)
    assert latest["counters"]["step"] == sum(episode_steps(final["episodes"])) == STEPS
    # One metrics row per episode, in order; one final row; no row twice.
    rows = final["rows"]
    assert (run / "metrics.jsonl").read_bytes().endswith(b"\n")
    assert [row["step"] for row in rows] == sorted(row["step"] for row in rows)
    keys = [(row["step"], row.get("train/episodes")) for row in rows]
    assert len(keys) == len(set(keys))
    assert [row["train/episodes"] for row in rows if "train/episodes" in row] == list(range(1, len(names) + 1))
    assert [row["step"] for row in rows if "final" in row] == [STEPS]


def check_resumed(before: dict, after: dict) -> None:
    """The run after a kill kept every finished episode byte for byte and its step counter never
    went back."""
    for name, digest in before["episodes"].items():
        assert after["episodes"].get(name) == digest, f"episode {name} lost or changed"
    assert after["frontier"] >= before["frontier"]
    new = {n: s for n, s in after["checkpoints"].items() if s not in before["checkpoints"].values()}
    assert all(step >= before["frontier"] for step in new.values()), (before, after["checkpoints"])
    assert [r["step"] for r in after["rows"]] == sorted(r["step"] for r in after["rows"])


# ------------------------------------------------------------------------------- a NaN/inf loss
def test_inf_loss_stops_with_one_line_and_keeps_the_checkpoint(tmp_path):
    run, log = tmp_path / "run", tmp_path / "stderr.txt"
    # 1e39 overflows float32: the scaled reward loss is inf at the first update (step 200, the end
    # of the prefill); the checkpoint at step 100 is the last good one.
    args = ["train", "cartpole-balance", "--preset", "smoke", "--set", "objective.reward_scale=1e39",
            "--set", "train.checkpoint_every=100", "--set", "train.threads=1"]
    proc = train_process(run, *args, log=log)
    ckpts = run / "checkpoints"
    assert wait_until(proc, lambda: (ckpts / "latest.pt").exists(), poll=0.02), log.read_text()
    before = files(run, "checkpoints", "*.pt")
    assert proc.wait(timeout=300) == 2
    stderr = log.read_text()
    assert "Traceback" not in stderr
    errors = [line for line in stderr.splitlines() if line.startswith("Error:")]
    assert errors == [stderr.splitlines()[-1]]
    assert re.fullmatch(
        r"Error: Training diverged at env step 200: non-finite loss term\(s\): [^.]*loss/model[^.]*\. "
        rf"The last good checkpoint was kept \({re.escape(str(ckpts / 'step_000000100.pt'))}\)\.", errors[0]), errors[0]
    assert before.keys() == {"latest.pt", "step_000000100.pt"}
    assert files(run, "checkpoints", "*.pt") == before
    assert temp_files(run) == []


# ------------------------------------------------------------------------------- a full disk
@pytest.fixture
def small_disk(tmp_path) -> Callable[[str], Path]:
    """Mount a tmpfs of the given size (`mount` needs root, or CAP_SYS_ADMIN)."""
    mounted = []

    def mount(size: str) -> Path:
        where = tmp_path / f"disk{len(mounted)}"
        where.mkdir()
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                              capture_output=True, text=True, check=False)
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
        mounted.append(where)
        return where

    yield mount
    for where in mounted:
        subprocess.run(["umount", "-l", str(where)], check=False)


def test_full_disk_before_the_run_is_refused(small_disk):
    disk = small_disk("2m")
    result = subprocess.run([sys.executable, "-m", "dreaming_cli", *TRAIN, "--logdir", str(disk / "run")],
                            capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 2
    assert result.stderr == f"Error: Run directory {disk / 'run'} is not writable: only 2 MB free, need at least 50 MB\n"
    assert [p.name for p in (disk / "run").iterdir()] == []


def test_disk_full_mid_run_keeps_what_was_written(small_disk, tmp_path):
    disk = small_disk("60m")
    run, log = disk / "run", tmp_path / "stderr.txt"
    args = ["train", "cartpole-balance", "--preset", "smoke", "--steps", "300",
            "--set", "train.checkpoint_every=100", "--set", "train.threads=1"]
    proc = train_process(run, *args, log=log)
    assert wait_until(proc, lambda: (run / "checkpoints" / "latest.pt").exists(), poll=0.02), log.read_text()
    # Fill the disk to 300 kB: the next episode file fits, the next checkpoint (~1 MB) does not.
    with open(disk / "ballast", "wb") as f:
        f.write(bytes(shutil.disk_usage(disk).free - 300_000))
    before = {"checkpoints": files(run, "checkpoints", "*.pt"), "episodes": files(run, "episodes", "*.npz")}
    assert proc.wait(timeout=300) == 2
    stderr = log.read_text()
    assert "Traceback" not in stderr
    assert stderr.splitlines()[-1] == (
        f"Error: Writing to {run} failed (No space left on device); nothing already written was changed. "
        "Free space (or fix the folder) and rerun the same command to resume.")
    assert temp_files(run) == []
    assert files(run, "checkpoints", "*.pt") == before["checkpoints"]
    state = assert_whole(run)
    assert before["episodes"].items() <= state["episodes"].items()

    os.unlink(disk / "ballast")  # space again: the same command resumes and finishes
    proc = train_process(run, *args, log=log)
    assert proc.wait(timeout=300) == 0, log.read_text()
    final = assert_whole(run)
    assert state["episodes"].items() <= final["episodes"].items()
    latest = load_checkpoint(run / "checkpoints" / "latest.pt")["counters"]
    assert latest["finished"] and latest["step"] == 300


# --------------------------------------------------------- a kill between an episode and its checkpoint
def test_resume_past_the_checkpoint_keeps_the_schedule_of_a_run_left_alone(tmp_path):
    """Killed after episode 2's file, before its checkpoint: the resumed run keeps episode 2 and
    its evaluation row, redoes neither, and ends with the counters of the run left alone (the
    crash soak, benchmarks/soak.py, found the checkpoint schedule one period behind)."""
    # smoke: episodes of 100 env steps, an evaluation at 200; a checkpoint after every episode
    cfg = build_config("smoke", {"train.steps": 300, "train.checkpoint_every": 100})
    alone, killed = tmp_path / "alone", tmp_path / "killed"
    with built_trainer(cfg, RunDir(alone)) as trainer:
        trainer.run_training()
    shutil.copytree(alone, killed)
    for name in ("checkpoints/step_000000200.pt", "checkpoints/step_000000300.pt",
                 "checkpoints/latest.pt", "episodes/000002-50.npz"):
        (killed / name).unlink()
    lines = (killed / "metrics.jsonl").read_text().splitlines(keepends=True)
    (killed / "metrics.jsonl").write_text("".join(lines[:2]))  # the rows of episodes 1 and 2
    with built_trainer(cfg, RunDir(killed)) as trainer:
        trainer.run_training()
    counters = [load_checkpoint(run / "checkpoints" / "latest.pt")["counters"] for run in (alone, killed)]
    assert counters[1] == counters[0]
    evals = [[row["step"] for row in read_metrics(run / "metrics.jsonl") if "eval/return" in row]
             for run in (alone, killed)]
    assert evals[1] == evals[0] == [200, 300]  # the periodic one at 200, the final one
