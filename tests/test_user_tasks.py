"""A task defined outside the package (tests/fixtures/user_task/point_reach.py, the example of
docs/tasks.md) is listed, checked, trained, evaluated and rendered through the CLI, with real
MuJoCo physics and rendering; a broken task file is one line and exit code 2."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

TASK_FILE = Path(__file__).parent / "fixtures" / "user_task" / "point_reach.py"


def dreaming(*args: str, env: dict | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items() if k != "DREAMING_TASKS"}
    return subprocess.run([sys.executable, "-m", "dreaming_cli", *args], capture_output=True, text=True,
                          timeout=600, env={**environ, **(env or {})}, cwd=cwd)


def with_task(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return dreaming("--tasks-from", str(TASK_FILE), *args, **kwargs)


def test_a_user_task_is_listed_beside_the_papers():
    done = with_task("tasks", "list", "--json")
    assert done.returncode == 0, done.stderr
    [ours] = [r for r in json.loads(done.stdout) if r["suite"] == "user"]
    assert ours["name"] == "point-reach" and ours["action_dim"] == 2 and ours["cameras"] == ["top"]
    assert len(json.loads(done.stdout)) == 16  # the paper's 15, then it
    plain = dreaming("tasks", "list", "--json")
    assert "point-reach" not in plain.stdout


def test_a_user_task_passes_the_checks_a_broken_one_fails_them(tmp_path):
    done = with_task("tasks", "check", "point-reach")
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.strip().endswith("point-reach: 4 of 4 checks passed")
    unseeded = tmp_path / "unseeded_reach.py"  # draws its targets from numpy's global generator
    unseeded.write_text(TASK_FILE.read_text().replace('NAME = "point-reach"', 'NAME = "unseeded-reach"')
                        .replace("self.random.uniform", "np.random.uniform"))
    done = dreaming("--tasks-from", str(unseeded), "tasks", "check", "unseeded-reach")
    assert done.returncode == 1
    assert "FAIL seeding: one seed, one episode: two envs of seed 7 differ" in done.stdout
    assert "unseeded-reach: 3 of 4 checks passed" in done.stdout


def test_a_user_task_trains_evaluates_and_renders_through_the_cli(tmp_path):
    """Two envs stepped by worker processes: each loads the task file from DREAMING_TASKS."""
    run = tmp_path / "run"
    done = with_task("train", "point-reach", "--preset", "smoke", "--set", "train.envs=2", "--logdir", str(run))
    assert done.returncode == 0, done.stderr
    ckpt = run / "checkpoints" / "latest.pt"
    config = json.loads((run / "config.json").read_text())
    assert config["task"] == "point-reach" and ckpt.exists()
    scores = tmp_path / "scores.json"
    done = with_task("eval", str(ckpt), "--episodes", "1", "--json", str(scores))
    assert done.returncode == 0, done.stderr
    assert len(json.loads(scores.read_text())["returns"]) == 1
    video = tmp_path / "rollout.mp4"
    done = with_task("video", str(ckpt), "--size", "64", "--out", str(video))
    assert done.returncode == 0, done.stderr
    assert video.stat().st_size > 1000
    # A checkpoint never loads code: without the task file, one line says what to pass.
    done = dreaming("eval", str(ckpt), "--episodes", "1")
    assert done.returncode == 2 and done.stderr.count("\n") == 1
    assert "Unknown task 'point-reach'" in done.stderr and "--tasks-from" in done.stderr


def test_the_environment_variable_names_task_files_too():
    done = dreaming("tasks", "show", "point-reach", "--json", env={"DREAMING_TASKS": str(TASK_FILE)})
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["suite"] == "user"


@pytest.mark.parametrize("change, message", [
    (("CAMERAS = (\"top\",)", ""), "lacks CAMERAS"),
    (("import numpy as np", "import numpy as np\nimport no_such_module"), "failed to import: ModuleNotFoundError"),
    (("NAME = \"point-reach\"", "NAME = \"cup-catch\""), "has the name of a built-in task"),
    (("CAMERAS = (\"top\",)", "CAMERAS = \"top\""), "CAMERAS must be a non-empty list"),
])
def test_a_broken_task_file_is_one_line_and_exit_code_2(tmp_path, change, message):
    broken = tmp_path / "broken_task.py"
    broken.write_text(TASK_FILE.read_text().replace(*change))
    done = dreaming("--tasks-from", str(broken), "tasks", "list")
    assert done.returncode == 2, done.stdout
    assert done.stderr.count("\n") == 1 and message in done.stderr, done.stderr
