"""The crash soak's checks (`benchmarks/soak.py`, run by hand: minutes) catch what they must: a
whole run passes, and each kind of damage a kill or a bad resume could do is reported."""
from __future__ import annotations

import json
import random
import shutil

import pytest

from dreaming_cli.config import build_config
from dreaming_cli.training.run_dir import RunDir
from dreaming_cli.parts import built_trainer

from benchmarks import soak

STEPS = 200


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A real smoke run of 2 episodes, its final eval and checkpoint, and what is on disk."""
    run = tmp_path_factory.mktemp("soak") / "run"
    with built_trainer(build_config("smoke", {"train.steps": STEPS}), RunDir(run)) as trainer:
        trainer.run_training()
    return run, soak.snapshot(run)


def test_a_whole_run_passes(finished_run):
    run, snap = finished_run
    assert sorted(snap.episodes) == ["000000-50.npz", "000001-50.npz"]
    assert snap.frontier == STEPS and snap.checkpoints["latest.pt"]["finished"]
    assert soak.final_problems(snap, snap, STEPS) == []
    assert soak.kill_problems(soak.Snapshot(), snap) == []


def _damaged(finished_run, tmp_path, damage) -> soak.Snapshot:
    run = tmp_path / "run"
    shutil.copytree(finished_run[0], run)
    damage(run)
    return soak.snapshot(run)


def _repeat_a_row(run):
    lines = (run / "metrics.jsonl").read_text().splitlines(keepends=True)
    (run / "metrics.jsonl").write_text("".join(lines[:1] + lines))


def _evaluate_twice(run):
    """The first episode's row as if it had evaluated too (a resume that redid an evaluation)."""
    lines = (run / "metrics.jsonl").read_text().splitlines(keepends=True)
    row = json.loads(lines[0])
    row["eval/return"] = 1.0
    (run / "metrics.jsonl").write_text(json.dumps(row) + "\n" + "".join(lines[1:]))


def _cut(path, keep=0.5):
    path.write_bytes(path.read_bytes()[: int(path.stat().st_size * keep)])


@pytest.mark.parametrize("damage, found", [
    (_repeat_a_row, "episode rows not strictly increasing in step"),
    (lambda run: (run / "episodes" / ".000002-50.npz.1234.tmp").write_bytes(b"PK"),
     "temp file left: episodes/.000002-50.npz.1234.tmp"),
    (lambda run: _cut(run / "episodes" / "000001-50.npz"), "unreadable: 000001-50.npz"),
    (lambda run: _cut(run / "checkpoints" / "latest.pt"), "unreadable: latest.pt"),
    (lambda run: (run / "metrics.jsonl").write_bytes((run / "metrics.jsonl").read_bytes()[:-1]),
     "metrics.jsonl ends in a torn line"),
    (lambda run: (run / "episodes" / "000001-50.npz").unlink(), "episodes on disk: 1, left alone: 2"),
    (_evaluate_twice, "evaluations at steps [100, 200, 200], left alone [200, 200]"),
])
def test_each_kind_of_damage_is_reported(finished_run, tmp_path, damage, found):
    snap = _damaged(finished_run, tmp_path, damage)
    problems = soak.final_problems(finished_run[1], snap, STEPS)
    assert any(p.startswith(found) for p in problems), problems


def _lose_the_last_episode_and_every_checkpoint(run):
    (run / "episodes" / "000001-50.npz").unlink()
    for path in (run / "checkpoints").glob("*.pt"):
        path.unlink()


def test_a_kill_that_lost_an_episode_or_went_back_is_reported(finished_run, tmp_path):
    before = finished_run[1]
    after = _damaged(finished_run, tmp_path, _lose_the_last_episode_and_every_checkpoint)
    assert after.rows == before.rows  # the metrics alone would not show it
    assert soak.kill_problems(before, after) == [
        "episode 000001-50.npz lost or changed", f"frontier went back: {STEPS} -> {STEPS // 2}"]


def test_kill_moments_are_seeded_and_spread_over_the_run():
    draw = [soak._kill_moment(random.Random(0), i, 20, 3000, 3.0, 1.0) for i in range(20)]
    again = [soak._kill_moment(random.Random(0), i, 20, 3000, 3.0, 1.0) for i in range(20)]
    assert draw == again
    startup = [d for d in draw if d[0] == "startup"]
    assert len(startup) == 4 and all(0.2 <= delay <= 3.0 for _, _, delay in startup)
    targets = [target for kind, target, _ in draw if kind == "run"]
    assert targets == sorted(targets) and targets[0] < 3000 / 20 < 3000 * 0.9 < targets[-1] < 3000
