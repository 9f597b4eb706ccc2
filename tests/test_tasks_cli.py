"""`dreaming tasks list|show|random|score`, in-process through click and once through the installed script."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from dreaming_cli.cli import main

PAPER_NAMES = [
    "cup-catch", "reacher-hard", "finger-turn-hard", "ur5-reach", "connector-insert",
    "reacher-easy", "finger-turn-easy", "finger-spin", "pendulum-swingup", "acrobot-swingup",
    "cartpole-swingup-sparse", "quadruped-walk", "walker-walk", "cheetah-run", "hopper-hop",
]
FIELDS = {
    "name", "suite", "action_dim", "image_size", "cameras", "time_limit", "action_repeat",
    "version", "description", "domain", "task", "module",
}


@pytest.fixture(scope="module")
def custom_tasks():
    """The custom tasks are written beside this file; the listing needs them."""
    tasks = pytest.importorskip("dreaming_cli.tasks")
    if not {"ur5-reach", "connector-insert"} <= set(getattr(tasks, "TASKS", {})):
        pytest.skip("custom tasks not written yet")


def _invoke(*args: str):
    return CliRunner(env={"COLUMNS": "200"}).invoke(main, list(args))


def test_list_prints_a_table_of_the_paper_tasks(custom_tasks):
    result = _invoke("tasks", "list")
    assert result.exit_code == 0, result.output
    for name in PAPER_NAMES:
        assert name in result.stdout
    assert "walker-run" not in result.stdout
    for header in ("suite", "dim", "image", "camera(s)", "time limit", "repeat", "version"):
        assert header in result.stdout


def test_list_json_is_the_15_paper_tasks(custom_tasks):
    result = _invoke("tasks", "list", "--json")
    assert result.exit_code == 0, result.output
    records = json.loads(result.stdout)
    assert [r["name"] for r in records] == PAPER_NAMES
    assert all(set(r) == FIELDS for r in records)
    by_name = {r["name"]: r for r in records}
    assert by_name["quadruped-walk"]["cameras"] == [2] and by_name["cup-catch"]["cameras"] == [0]
    assert len(by_name["ur5-reach"]["cameras"]) == 2
    assert {r["suite"] for r in records} == {"dmc", "custom"}
    assert all(r["time_limit"] == 1000 and r["action_repeat"] == 2 for r in records)


def test_list_all_adds_every_other_dmc_task(custom_tasks):
    records = json.loads(_invoke("tasks", "list", "--all", "--json").stdout)
    names = [r["name"] for r in records]
    assert names[:15] == PAPER_NAMES and len(names) == len(set(names)) == 15 + 51 - 13
    assert {"walker-run", "cartpole-balance", "point_mass-easy", "finger-turn-easy"} <= set(names)


def test_show_accepts_any_spelling():
    result = _invoke("tasks", "show", "ball_in_cup-catch", "--json")
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert record["name"] == "cup-catch"
    assert (record["domain"], record["task"]) == ("ball_in_cup", "catch")


def test_an_unknown_task_is_one_line_and_exit_code_2():
    result = _invoke("tasks", "show", "cartpole-swing")
    assert result.exit_code == 2
    assert result.stderr.strip().count("\n") == 0
    assert result.stderr.startswith(
        "Error: Unknown task 'cartpole-swing'. Did you mean: cartpole-swingup, "
    )


def _script(*args: str) -> subprocess.CompletedProcess:
    script = Path(sys.executable).with_name("dreaming")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    return subprocess.run([str(script), *args], capture_output=True, text=True, env=env, timeout=60)


def test_the_installed_console_script_lists_fast(custom_tasks):
    """The `dreaming` entry point, as a user runs it: fast and machine-readable."""
    start = time.perf_counter()
    listed = _script("tasks", "list", "--json")
    elapsed = time.perf_counter() - start
    assert listed.returncode == 0, listed.stderr
    assert [r["name"] for r in json.loads(listed.stdout)] == PAPER_NAMES
    assert elapsed < 10, f"`dreaming tasks list` took {elapsed:.1f} s"


def test_the_installed_console_script_reports_an_unknown_task_in_one_line():
    unknown = _script("tasks", "show", "walker-wlak")
    assert unknown.returncode == 2 and unknown.stdout == ""
    assert unknown.stderr.strip().splitlines() == [
        "Error: Unknown task 'walker-wlak'. Did you mean: walker-walk? See 'dreaming tasks list'; "
        "a task of your own: 'dreaming --tasks-from FILE.py ...' (docs/tasks.md)."
    ]


@pytest.mark.parametrize("repeat", [2, 8])
def test_random_baseline_is_reproducible_and_matches_a_hand_rollout(repeat):
    """`tasks random` scores what a uniform policy scores through the real pipeline."""
    import numpy as np

    from dreaming_cli.envs.factory import make_env

    args = ("tasks", "random", "cartpole-balance", "--episodes", "1", "--seed", "3",
            "--action-repeat", str(repeat), "--json")
    first, again = _invoke(*args), _invoke(*args)
    assert first.exit_code == 0, first.output
    result = json.loads(first.output)
    assert result == json.loads(again.output) and result["action_repeat"] == repeat
    env = make_env("cartpole-balance", seed=3, fast_render=True, action_repeat=repeat)
    rng = np.random.default_rng(3)
    time_step, total, agent_steps = env.reset(), 0.0, 0
    while not time_step.last():
        time_step = env.step(rng.uniform(-1, 1, env.action_spec().shape).astype(np.float32))
        total += time_step.reward
        agent_steps += 1
    assert agent_steps == 1000 // repeat
    assert result["returns"] == [pytest.approx(total)]
    assert 0 < result["mean"] < 1000


def test_score_runs_the_scripted_oracles_and_matches_a_hand_rollout(custom_tasks):
    """`tasks score` is `oracle_policy` on the bare task, episode i on env seed S+i."""
    import numpy as np

    from dreaming_cli.tasks import ur5_reach

    result = _invoke("tasks", "score", "ur5-reach", "--policy", "oracle", "--episodes", "1",
                     "--seed", "4", "--json")
    assert result.exit_code == 0, result.output
    scored = json.loads(result.stdout)
    env = ur5_reach.make(random=4)
    time_step, total = env.reset(), 0.0
    while not time_step.last():
        time_step = env.step(ur5_reach.oracle_policy(env.physics))
        total += time_step.reward
    assert scored["returns"] == [pytest.approx(total)] and scored["seeds"] == [4, 4]
    assert total > 800  # docs/tasks.md: 943 ± 22 over 20 seeds
    inserted = _invoke("tasks", "score", "connector-insert", "--policy", "oracle", "--episodes", "1")
    assert inserted.exit_code == 0, inserted.output
    assert re.fullmatch(r"connector-insert: oracle policy (9[5-9]\d|1000)\.\d ± 0\.0 over 1 episode "
                        r"\(seed 0, 1000 env steps each\)\n", inserted.stdout), inserted.stdout


def test_score_at_an_action_repeat_holds_the_oracles_action_and_tells_it_the_repeat(custom_tasks):
    """At `--action-repeat R` the oracle decides every R env steps, told R; the reach stays."""
    import numpy as np

    from dreaming_cli.tasks import ur5_reach

    result = _invoke("tasks", "score", "ur5-reach", "--policy", "oracle", "--episodes", "1",
                     "--seed", "4", "--action-repeat", "8", "--json")
    assert result.exit_code == 0, result.output
    scored = json.loads(result.stdout)
    env = ur5_reach.make(random=4)
    time_step, total, decisions = env.reset(), 0.0, 0
    while not time_step.last():
        action = ur5_reach.oracle_policy(env.physics, action_repeat=8)
        decisions += 1
        for _ in range(8):
            time_step = env.step(action)
            total += time_step.reward
            if time_step.last():
                break
    assert decisions == 125 and scored["action_repeat"] == 8
    assert scored["returns"] == [pytest.approx(total)]
    assert total > 800  # docs/tasks.md: 939 ± 24 over 20 seeds at repeat 8
    # Told the repeat, the oracle's step is 1/R of its repeat-1 step wherever it is unclipped.
    env.reset()
    held, single = ur5_reach.oracle_policy(env.physics, 8), ur5_reach.oracle_policy(env.physics)
    free = np.abs(single) < 1
    assert np.allclose(held[free], single[free] / 8)


def test_score_random_is_reproducible_on_any_task():
    args = ("tasks", "score", "cartpole-balance", "--episodes", "2", "--seed", "5", "--json")
    first, again = _invoke(*args), _invoke(*args)
    assert first.exit_code == 0, first.output
    assert json.loads(first.stdout) == json.loads(again.stdout)
    result = json.loads(first.stdout)
    assert result["policy"] == "random" and result["seeds"] == [5, 6]
    assert len(set(result["returns"])) == 2 and 0 < result["mean"] < 1000


@pytest.mark.parametrize("args, message", [
    (("cup-catch", "--policy", "oracle"),
     "cup-catch has no scripted oracle; ur5-reach and connector-insert have one. Use --policy random"),
    (("ur5-reach", "--episodes", "0"), "--episodes must be positive, got 0"),
    (("ur5-reach", "--seed", "-2"), "Invalid value for '--seed': -2 is not in the range 0<=x<=2147483647."),
])
def test_score_refuses_bad_input_in_one_line(args, message):
    result = _invoke("tasks", "score", *args)
    assert result.exit_code == 2
    assert result.stderr.startswith(f"Error: {message}") and result.stderr.count("\n") == 1
