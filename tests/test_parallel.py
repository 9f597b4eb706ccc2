"""`train.envs` > 1: envs in worker processes (real MuJoCo, real rendering), stepped together; the
loop's schedule over rounds of N episodes; a dead worker named in one line; resume after kills.
"""
from __future__ import annotations

import functools
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from dreaming_cli.config import build_config
from dreaming_cli.envs.factory import robot_model
from dreaming_cli.envs.factory import EnvFactory
from dreaming_cli.parts import env_factory
from dreaming_cli.envs.parallel import EnvWorkerError, EnvWorkers, SerialEnvs
from dreaming_cli.training.checkpoint import load_checkpoint
from dreaming_cli.training.metrics import read_metrics
from dreaming_cli.training.schedule import Schedule
from test_crash_resume import TEMP, assert_whole, check_resumed, episode_steps, kill, wait_until
from test_loop import SCHEDULE, DotEnv, run_loop

# 20 env steps per episode, no shadows: a worker's envs build and step in a fraction of a second.
TINY = EnvFactory("cartpole-swingup", action_repeat=2, image_size=64, time_limit=20, fast_render=True)


def test_worker_envs_step_as_the_same_envs_in_this_process():
    """Seeded alike, a worker's envs give the in-process envs' time steps, image for image, and
    the envs of a batched step are stepped with their own actions."""
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, (2, 1)).astype(np.float32) for _ in range(10)]
    runs = []
    for kind in (EnvWorkers, SerialEnvs):
        with kind(TINY, [1, 2], [3, 4]) as envs:
            assert envs.info.action_dim == 1 and envs.info.robot_model is None
            steps = [envs.train.reset([0, 1]), envs.eval.reset([1])]
            for a in actions:
                steps.append(envs.train.step({0: a[0], 1: a[1]}))
            runs.append(steps)
    workers, serial = runs
    for ours, theirs in zip(workers, serial):
        ours = ours.values() if isinstance(ours, dict) else ours
        theirs = theirs.values() if isinstance(theirs, dict) else theirs
        for a, b in zip(ours, theirs, strict=True):
            assert a.step_type == b.step_type and a.reward == b.reward
            np.testing.assert_array_equal(a.observation["image"], b.observation["image"])
    first = workers[0]
    assert not np.array_equal(first[0].observation["image"], first[1].observation["image"])  # seeds 1, 2
    assert workers[-1][0].last() and workers[-1][1].last()  # 10 agent steps = the 20-step limit


@pytest.mark.parametrize("task", ["ur5-reach", "connector-insert"])
def test_the_custom_tasks_build_and_step_in_workers(task):
    """The tasks of this project's own (their robot option travels in the factory): the same
    first images as in this process, and the arm model the checkpoints record."""
    factory = env_factory(build_config("smoke", {"task": task}))
    with EnvWorkers(factory, [5], [6]) as workers:
        first = workers.train.reset([0])[0]
        step = workers.train.step({0: np.zeros(workers.info.action_dim, np.float32)})[0]
        info = workers.info
    here = factory(5)
    np.testing.assert_array_equal(first.observation["image"], here.reset().observation["image"])
    assert step.mid() and info.action_dim == 3
    assert info.robot_model == robot_model(here)


def test_a_worker_killed_with_sigkill_is_named_in_the_error():
    with EnvWorkers(TINY, [1, 2], [3, 4]) as envs:
        envs.train.reset([0, 1])
        victim = envs.pids[1]
        os.kill(victim, signal.SIGKILL)
        with pytest.raises(EnvWorkerError) as caught:
            envs.train.step({0: np.zeros(1, np.float32), 1: np.zeros(1, np.float32)})
    assert str(caught.value) == (
        f"Env worker 1 of 2 (cartpole-swingup, pid {victim}) died (killed by signal 9, SIGKILL) "
        "while stepping its training env. Every finished episode and checkpoint of the run is on "
        "disk: rerun the same command to resume.")


def test_an_env_that_fails_in_a_worker_is_named_with_its_error():
    broken = EnvFactory("cartpole-swingup", action_repeat=2, image_size=64, time_limit=0, fast_render=True)
    with pytest.raises(EnvWorkerError, match=r"^Env worker 0 of 1 \(cartpole-swingup, pid \d+\) failed "
                                             r"while building its envs: ValueError: time limit"):
        EnvWorkers(broken, [1], [2])


# ---- the loop over rounds, on the numpy env of test_loop (in this process) ----------------------
def serial_dots(cfg):
    return functools.partial(SerialEnvs, functools.partial(DotEnv, size=cfg.render_size))


def test_two_envs_keep_the_schedule_of_one(tmp_path):
    """Rounds of two 40-step episodes: the same episodes, updates (phases caught up when due),
    evaluations and rows as with one env; rows at the env steps of the episodes ended so far."""
    cfg = build_config("smoke")
    calls: list[dict] = []
    counters, moved = run_loop(tmp_path, cfg, SCHEDULE, spy=calls, envs=2, make_envs=serial_dots(cfg))
    assert (counters.step, counters.episodes, counters.updates, counters.finished) == (160, 4, 8, True)
    assert moved and len(calls) == 8
    assert sorted(p.name for p in (tmp_path / "episodes").glob("*.npz")) == [f"{i:06d}-20.npz" for i in range(4)]
    rows = read_metrics(tmp_path / "metrics.jsonl")
    assert [r["step"] for r in rows] == [40, 80, 120, 160, 160]
    assert [r.get("train/episodes") for r in rows] == [1, 2, 3, 4, None]
    assert [r["step"] for r in rows if "eval/return" in r] == [80, 160, 160]
    assert len(rows[-1]["eval/returns"]) == 2 and rows[-1]["final"] == 1.0
    assert load_checkpoint(tmp_path / "checkpoints" / "latest.pt")["counters"] == vars(counters)
    # resumed with a larger budget: two more episodes, two more phases
    counters, _ = run_loop(tmp_path, cfg, Schedule(**{**vars(SCHEDULE), "steps": 240}), envs=2,
                           make_envs=serial_dots(cfg))
    assert (counters.step, counters.episodes, counters.updates) == (240, 6, 12)


def test_the_last_round_starts_only_the_episodes_the_run_needs(tmp_path):
    cfg = build_config("smoke")
    counters, _ = run_loop(tmp_path, cfg, Schedule(**{**vars(SCHEDULE), "steps": 120}), envs=3,
                           make_envs=serial_dots(cfg))
    assert (counters.step, counters.episodes) == (120, 3)
    counters, _ = run_loop(tmp_path, cfg, Schedule(**{**vars(SCHEDULE), "steps": 200}), envs=3,
                           make_envs=serial_dots(cfg))
    assert (counters.step, counters.episodes) == (200, 5)  # a round of two, not three


# ---- `dreaming train --set train.envs=2`: a kill -9 of a worker, of the trainer, then resume -----
STEPS = 600
TRAIN = ["train", "cartpole-swingup", "--preset", "smoke", "--steps", str(STEPS), "--set", "train.envs=2",
         "--set", "train.checkpoint_every=100", "--set", "train.threads=1"]


def start(run: Path, log: Path) -> subprocess.Popen:
    with open(log, "ab") as err:
        return subprocess.Popen([sys.executable, "-m", "dreaming_cli", *TRAIN, "--logdir", str(run)],
                                stdout=subprocess.DEVNULL, stderr=err)


def workers_of(pid: int) -> list[int]:
    """The env workers among a process's children (not multiprocessing's resource tracker)."""
    children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    return [int(c) for c in children if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def episodes(run: Path) -> int:
    folder = run / "episodes"
    return len([p for p in folder.glob("*.npz") if not TEMP.match(p.name)]) if folder.is_dir() else 0


def test_two_envs_through_the_cli_survive_kills_and_resume(tmp_path):
    run, log = tmp_path / "run", tmp_path / "stderr.txt"
    # 1. A worker killed mid-run: one line naming it, exit 2, nothing on disk half-written.
    proc = start(run, log)
    assert wait_until(proc, lambda: (run / "checkpoints" / "latest.pt").exists(), poll=0.02), log.read_text()
    victim = workers_of(proc.pid)[0]
    os.kill(victim, signal.SIGKILL)
    assert proc.wait(timeout=120) == 2
    last = log.read_text().splitlines()[-1]
    assert re.fullmatch(rf"Error: Env worker [01] of 2 \(cartpole-swingup, pid {victim}\) died \(killed by "
                        r"signal 9, SIGKILL\) while (stepping|resetting) its (training|evaluation) env\. Every "
                        r"finished episode and checkpoint of the run is on disk: rerun the same command to "
                        r"resume\.", last), last
    history = [assert_whole(run)]
    # 2. The trainer killed mid-run: its workers exit with it; the rerun resumes.
    proc = start(run, log)
    n = episodes(run)
    assert wait_until(proc, lambda: episodes(run) > n, poll=0.02), log.read_text()
    workers = workers_of(proc.pid)
    assert len(workers) == 2
    kill(proc)
    deadline = time.monotonic() + 30
    while any(map(alive, workers)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(map(alive, workers))
    history.append(assert_whole(run))
    check_resumed(history[0], history[1])
    # 3. The rerun finishes the run, with every episode, row and counter of an unbroken one.
    proc = start(run, log)
    assert proc.wait(timeout=300) == 0, log.read_text()
    final = assert_whole(run)
    check_resumed(history[1], final)
    names = sorted(final["episodes"])
    assert names == [f"{i:06d}-50.npz" for i in range(len(names))]
    latest = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert latest["counters"]["finished"] and latest["counters"]["episodes"] == len(names)
    assert latest["counters"]["step"] == sum(episode_steps(final["episodes"])) == STEPS
    assert latest["config"]["train"]["envs"] == 2
    rows = final["rows"]
    assert [r["train/episodes"] for r in rows if "train/episodes" in r] == list(range(1, len(names) + 1))
    steps = [r["step"] for r in rows if "train/episodes" in r]
    assert steps == sorted(set(steps)) == [100 * (i + 1) for i in range(len(names))]
    assert [r["step"] for r in rows if "final" in r] == [STEPS]
    assert all(np.isfinite(r["loss/model"]) for r in rows if "loss/model" in r)
    assert torch.isfinite(torch.stack([p.float().norm() for p in latest["agent"].values()])).all()


def test_train_envs_is_checked():
    with pytest.raises(Exception, match=r"train.envs must be in \[1, 256\], got 0"):
        build_config("smoke", {"train.envs": 0})
    assert env_factory(build_config("smoke", {"train.envs": 2})).fast_render


def test_a_run_started_before_train_envs_existed_resumes(tmp_path):
    """A run's config.json without the key reads as its default (one env); another value is a
    different run."""
    from dreaming_cli.commands.train import _check_same_run
    from dreaming_cli.config import to_dict
    from dreaming_cli.errors import ConfigError

    saved = to_dict(build_config("smoke"))
    del saved["train"]["envs"]
    _check_same_run(saved, to_dict(build_config("smoke")), tmp_path)
    with pytest.raises(ConfigError, match=r"holds a run with a different config \(train\.envs\)"):
        _check_same_run(saved, to_dict(build_config("smoke", {"train.envs": 2})), tmp_path)
