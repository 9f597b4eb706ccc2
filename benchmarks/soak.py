"""Crash soak: a smoke-preset `dreaming train` killed with SIGKILL at seeded random moments and
resumed after each kill, then compared with the same run left alone.

    python -m benchmarks.soak [--kills 20] [--seed 0] [--steps 3000] [--root DIR] [--json FILE]

After every kill, what is on disk reads back (episodes with `allow_pickle=False`, their keys and
lengths checked; checkpoints as `dreaming eval` loads them; metrics lines; only hidden temp files
and a torn last metrics line may be half-written), every episode of before the kill is still there byte for byte, and the run's
frontier (env steps in checkpoints or episodes) never went back. After the last resume, against
the run left alone: the same episode files, one metrics row per episode at strictly increasing
steps, evaluations at the same steps, one final row at the last step, every checkpoint loadable,
no temp file left, the same final counters. The kill moments are drawn from `--seed`
(`_kill_moment`): every fifth in the startup, the others at a random moment of an episode in the
i-th slice of the run, so they spread over the whole run and over collection, updates and writes.

Not a test (minutes on one core); tests/test_soak.py checks that its checks catch what they
should. The figures of the last run are in docs/runs_and_safety.md.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dreaming_cli.training.checkpoint import load_checkpoint
from dreaming_cli.training.metrics import read_metrics

TRAIN = [
    "train", "cartpole-balance", "--preset", "smoke",
    "--set", "train.checkpoint_every=100", "--set", "train.train_every=50",
    "--set", "train.train_steps=6", "--set", "train.eval_every=1000", "--set", "train.threads=1",
]
"""Episodes of 100 env steps, a checkpoint after each, update phases mid-episode too."""
REPEAT = 2  # the smoke preset's env.action_repeat
TEMP = re.compile(r"^\..+\.tmp$")
EPISODE_KEYS = {"image", "action", "reward", "discount"}


@dataclass
class Snapshot:
    """What a run directory holds, every file read back as the trainer and `eval` read it."""

    episodes: dict[str, str] = field(default_factory=dict)
    """Episode file name -> sha256."""
    checkpoints: dict[str, dict] = field(default_factory=dict)
    """Checkpoint file name -> its counters."""
    rows: list[dict] = field(default_factory=list)
    torn_metrics: bool = False
    """The last line of metrics.jsonl lacks its newline (a kill mid-append)."""
    temp_files: list[str] = field(default_factory=list)
    unreadable: list[str] = field(default_factory=list)
    """Files (not temp files) that did not read back, with why."""

    @property
    def frontier(self) -> int:
        episodes = sum(REPEAT * _length(name) for name in self.episodes)
        return max([episodes, *(c["step"] for c in self.checkpoints.values())], default=0)


def _length(episode_name: str) -> int:
    return int(episode_name.split("-")[1].removesuffix(".npz"))


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def snapshot(run: Path) -> Snapshot:
    snap = Snapshot()
    if not run.exists():
        return snap
    snap.temp_files = sorted(str(p.relative_to(run)) for p in run.rglob("*") if TEMP.match(p.name))
    for path in sorted((run / "episodes").glob("*.npz")) if (run / "episodes").is_dir() else []:
        if TEMP.match(path.name):
            continue
        try:
            with np.load(path, allow_pickle=False) as data:
                if set(data.files) != EPISODE_KEYS or len(data["reward"]) != _length(path.name) + 1:
                    raise ValueError(f"keys {sorted(data.files)}, {len(data['reward'])} rewards")
            snap.episodes[path.name] = _sha256(path)
        except Exception as exc:  # noqa: BLE001 - any failure to read back is the finding
            snap.unreadable.append(f"{path.name}: {exc}")
    for path in sorted((run / "checkpoints").glob("*.pt")) if (run / "checkpoints").is_dir() else []:
        if TEMP.match(path.name):
            continue
        try:
            snap.checkpoints[path.name] = dict(load_checkpoint(path)["counters"])
        except Exception as exc:  # noqa: BLE001
            snap.unreadable.append(f"{path.name}: {exc}")
    metrics = run / "metrics.jsonl"
    if metrics.exists():
        data = metrics.read_bytes()
        snap.torn_metrics = bool(data) and not data.endswith(b"\n")
        snap.rows = read_metrics(metrics)
    return snap


def _episode_rows(rows: list[dict]) -> list[dict]:
    return [row for row in rows if "train/episodes" in row]


def _row_problems(rows: list[dict]) -> list[str]:
    steps = [row["step"] for row in _episode_rows(rows)]
    problems = []
    if any(b <= a for a, b in zip(steps, steps[1:])):
        problems.append(f"episode rows not strictly increasing in step: {steps}")
    if [row["train/episodes"] for row in _episode_rows(rows)] != list(range(1, len(steps) + 1)):
        problems.append("episode rows do not count 1, 2, ...: a row missing or twice")
    if [row["step"] for row in rows] != sorted(row["step"] for row in rows):
        problems.append("metrics rows out of step order")
    return problems


def kill_problems(before: Snapshot, after: Snapshot) -> list[str]:
    """What a kill (and the resume before it) must not have done."""
    problems = [f"unreadable after a kill: {item}" for item in after.unreadable]
    for name, digest in before.episodes.items():
        if after.episodes.get(name) != digest:
            problems.append(f"episode {name} lost or changed")
    if after.frontier < before.frontier:
        problems.append(f"frontier went back: {before.frontier} -> {after.frontier}")
    return problems + _row_problems(after.rows)


def final_problems(reference: Snapshot, soaked: Snapshot, steps: int) -> list[str]:
    """The soaked run, finished, against the run left alone."""
    problems = [f"unreadable: {item}" for item in soaked.unreadable]
    problems += [f"temp file left: {name}" for name in soaked.temp_files]
    if soaked.torn_metrics:
        problems.append("metrics.jsonl ends in a torn line")
    if sorted(soaked.episodes) != sorted(reference.episodes):
        problems.append(f"episodes on disk: {len(soaked.episodes)}, left alone: {len(reference.episodes)}")
    problems += _row_problems(soaked.rows)
    if len(_episode_rows(soaked.rows)) != len(_episode_rows(reference.rows)):
        problems.append(f"episode rows: {len(_episode_rows(soaked.rows))}, left alone: "
                        f"{len(_episode_rows(reference.rows))}")
    evals = [[row["step"] for row in snap.rows if "eval/return" in row] for snap in (soaked, reference)]
    if evals[0] != evals[1]:
        problems.append(f"evaluations at steps {evals[0]}, left alone {evals[1]}")
    finals = [row["step"] for row in soaked.rows if "final" in row]
    if finals != [steps] or "final" not in soaked.rows[-1]:  # finals == [steps]: rows not empty
        problems.append(f"final rows at steps {finals}, expected one, last, at {steps}")
    latest, expected = soaked.checkpoints.get("latest.pt"), reference.checkpoints.get("latest.pt")
    if latest is None or latest != expected or latest["step"] != steps or not latest["finished"]:
        problems.append(f"final counters {latest}, left alone {expected}")
    return problems


def _launch(run: Path, steps: int, log: Path) -> subprocess.Popen:
    with open(log, "ab") as err:
        return subprocess.Popen(
            [sys.executable, "-m", "dreaming_cli", *TRAIN, "--steps", str(steps), "--logdir", str(run)],
            stdout=subprocess.DEVNULL, stderr=err)


def _episode_steps(run: Path) -> int:
    """Env steps of the finished episodes on disk (their names say their lengths)."""
    folder = run / "episodes"
    names = [p.name for p in folder.glob("0*.npz")] if folder.is_dir() else []
    return sum(REPEAT * _length(name) for name in names)


def _run_until(proc: subprocess.Popen, condition, timeout: float = 600.0) -> bool:
    """Poll `condition` while `proc` runs; False if the process ended first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        if condition():
            return True
        time.sleep(0.02)
    raise SystemExit("timed out waiting on the training process")


def _kill_moment(rng: random.Random, i: int, kills: int, steps: int, startup_s: float,
                 episode_s: float) -> tuple[str, float | None, float]:
    """(kind, env-step target, delay): every fifth kill lands in startup (imports, the lock, the
    restore), `delay` seconds after launch; the others `delay` seconds after the episodes on disk
    pass a target step, the i-th target in the i-th of `kills` slices of the run, so the kills
    land across the whole run, mid-episode, mid-update or mid-write."""
    if i % 5 == 2:
        return "startup", None, rng.uniform(0.2, startup_s)
    return "run", rng.uniform(i, i + 1) * steps / (kills + 1), rng.uniform(0.0, episode_s)


def soak(root: Path, *, kills: int, seed: int, steps: int) -> dict:
    reference_dir, run = root / "reference", root / "soaked"
    log = root / "train.log"
    started = time.monotonic()
    proc = _launch(reference_dir, steps, log)
    _run_until(proc, lambda: _episode_steps(reference_dir) > 0)
    first = time.monotonic() - started
    if proc.wait() != 0:
        raise SystemExit(f"the reference run failed; see {log}")
    reference_s = time.monotonic() - started
    reference = snapshot(reference_dir)
    problems = [f"reference: {p}" for p in final_problems(reference, reference, steps)]
    episode_s = (reference_s - first) / max(1, len(reference.episodes) - 1)
    startup_s = max(0.5, first - episode_s)
    rng = random.Random(seed)
    history, records = [Snapshot()], []
    soak_started = time.monotonic()
    for i in range(kills):
        kind, target, delay = _kill_moment(rng, i, kills, steps, startup_s, episode_s)
        proc = _launch(run, steps, log)
        if target is not None and not _run_until(proc, lambda: _episode_steps(run) >= target):
            break  # the run finished before this kill
        try:
            proc.wait(timeout=delay)
            break
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        after = snapshot(run)
        problems += [f"kill {i + 1}: {p}" for p in kill_problems(history[-1], after)]
        records.append({"kind": kind, "target": target and round(target), "delay_s": round(delay, 2),
                        "frontier": after.frontier, "temp_files": len(after.temp_files),
                        "torn_metrics": after.torn_metrics})
        history.append(after)
    proc = _launch(run, steps, log)
    if proc.wait() != 0:
        problems.append(f"the last resume failed; see {log}")
    final = snapshot(run)
    problems += [f"last resume: {p}" for p in kill_problems(history[-1], final)]
    problems += final_problems(reference, final, steps)
    if len(records) < kills:
        problems.append(f"only {len(records)} kills before the run finished")
    return {
        "kills": len(records), "seed": seed, "steps": steps,
        "kills_in_startup": sum(r["kind"] == "startup" for r in records),
        "kills_leaving_temp_files": sum(r["temp_files"] > 0 for r in records),
        "kills_tearing_metrics": sum(r["torn_metrics"] for r in records),
        "frontier_at_kills": [r["frontier"] for r in records],
        "episodes": len(final.episodes), "reference_episodes": len(reference.episodes),
        "metrics_rows": len(final.rows), "reference_metrics_rows": len(reference.rows),
        "checkpoints": len(final.checkpoints), "final_counters": final.checkpoints.get("latest.pt"),
        "reference_counters": reference.checkpoints.get("latest.pt"),
        "reference_s": round(reference_s, 1), "soak_s": round(time.monotonic() - soak_started, 1),
        "machine": _machine(), "records": records, "problems": problems,
    }


def _machine() -> dict:
    cpuinfo = Path("/proc/cpuinfo")
    names = [line.split(":", 1)[1].strip() for line in
             (cpuinfo.read_text().splitlines() if cpuinfo.exists() else []) if line.startswith("model name")]
    return {"cpu": names[0] if names else platform.processor(), "cores": os.cpu_count(),
            "load_avg_1min": round(os.getloadavg()[0], 2), "python": platform.python_version()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=3000, help="env steps of the run (episodes of 100)")
    parser.add_argument("--root", type=Path, default=None, help="where the two runs go (default: a temp dir, removed)")
    parser.add_argument("--json", type=Path, default=None, help="also write the summary here")
    args = parser.parse_args(argv)
    root = args.root or Path(tempfile.mkdtemp(prefix="dreaming_soak_"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        summary = soak(root, kills=args.kills, seed=args.seed, steps=args.steps)
    finally:
        if args.root is None:
            shutil.rmtree(root, ignore_errors=True)
    text = json.dumps(summary, indent=2)
    if args.json:
        args.json.write_text(text + "\n")
    print(text)
    sys.exit(1 if summary["problems"] else 0)


if __name__ == "__main__":
    main()
