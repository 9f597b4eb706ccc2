"""`dreaming sweep`: the shipped grids, a checked TOML schema, a failing run that does not stop
the others, and a two-run smoke sweep on a local Ray instance."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dreaming_cli.config import build_config, to_dict
from dreaming_cli.errors import UserError
from dreaming_cli.sweep.grid import load_sweep
from dreaming_cli.sweep import launch
from dreaming_cli.sweep.launch import THREAD_VARS, RunState, thread_env, to_run

REPO = Path(__file__).resolve().parents[1]
PAPER_TASKS = [
    "cup-catch", "reacher-hard", "finger-turn-hard", "ur5-reach", "connector-insert",
    "reacher-easy", "finger-turn-easy", "finger-spin", "pendulum-swingup", "acrobot-swingup",
    "cartpole-swingup-sparse", "quadruped-walk", "walker-walk", "cheetah-run", "hopper-hop",
]
TINY = """
preset = "smoke"
steps = 200
tasks = ["cartpole-balance"]
methods = {methods}
seeds = [0]
cpus_per_run = 1
set = {{ "env.fast_render" = true }}
"""


def dreaming(*args, timeout: float = 300, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dreaming_cli", *map(str, args)], check=False, capture_output=True,
                          text=True, timeout=timeout, env={**(os.environ if env is None else env), "COLUMNS": "200"})


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "grid.toml"
    path.write_text(text)
    return path


def test_paper_grid_is_table_one(tmp_path):
    sweep = load_sweep(REPO / "sweeps" / "paper.toml", tmp_path)
    assert len(sweep.runs) == 15 * 3 * 4
    assert {r.task for r in sweep.runs} == set(PAPER_TASKS)
    assert {r.method for r in sweep.runs} == {"dreaming", "dreamer", "dreamer-nce"}
    assert {r.seed for r in sweep.runs} == {0, 1, 2, 3}
    assert {r.steps for r in sweep.runs if r.task == "cup-catch"} == {100_000}
    assert {r.steps for r in sweep.runs if r.task != "cup-catch"} == {500_000}
    run = sweep.runs[0]
    assert run.logdir == tmp_path / "cup-catch" / "dreaming" / "seed0"
    assert run.train_args()[:2] == ["train", "cup-catch"] and run.preset == "paper"


def test_ablation_grid_is_tables_two_to_four(tmp_path):
    sweep = load_sweep(REPO / "sweeps" / "ablations.toml", tmp_path)
    assert {r.task for r in sweep.runs} == {"cup-catch", "reacher-hard", "finger-turn-hard"}
    assert {r.method for r in sweep.runs} == {"dreaming"}
    variants = {r.variant: dict(r.overrides) for r in sweep.runs}
    assert variants == {
        "": {}, "shared": {"objective.contrast_dynamics": "shared"},
        "augment-none": {"objective.augment": "none"}, "augment-jitter": {"objective.augment": "jitter"},
        "augment-crop+jitter": {"objective.augment": "crop+jitter"},
        "K1": {"objective.overshoot": "1"}, "K5": {"objective.overshoot": "5"}, "K7": {"objective.overshoot": "7"},
    }
    assert len(sweep.runs) == 3 * 8 * 4
    assert tmp_path / "reacher-hard" / "dreaming-K5" / "seed2" in {r.logdir for r in sweep.runs}
    # the default runs are paper.toml's: one sweep's finished runs are the other's skipped ones
    paper = {r.logdir for r in load_sweep(REPO / "sweeps" / "paper.toml", tmp_path).runs}
    assert {r.logdir for r in sweep.runs if not r.variant} <= paper


@pytest.mark.parametrize("text, message", [
    ('tasks = ["cup-catch"]\nmethods = ["dreaming"]\nseeds = [0]\nseed = 1', "unknown key seed"),
    ('tasks = ["cup-catch"]\nmethods = ["dreamr"]\nseeds = [0]', "unknown method 'dreamr'"),
    ('tasks = ["cup-cach"]\nmethods = ["dreaming"]\nseeds = [0]', "Unknown task 'cup-cach'"),
    ('tasks = ["cup-catch"]\nmethods = ["dreaming"]', "'seeds' is required"),
    ('tasks = ["cup-catch"]\nmethods = ["dreaming"]\nseeds = [0]\nset = {"model.depth" = 3}', "model.depth"),
    ('tasks = ["cup-catch"]\nseeds = [0]\n[[variants]]\noverkill = 1', "unknown key overkill"),
    ('tasks = ["cup-catch"]\nseeds = [0]\n[[variants]]\novershoot = 5', "needs a 'name'"),
    ('tasks = ["cup-catch"]\nseeds = [0]\n[[variants]]\nname = "a/b"\novershoot = 5', "'name' must be"),
    ('tasks = ["cup-catch"]\nmethods = ["dreaming"]\nseeds = [0, 0]', "listed twice"),
    ('tasks = ["cup-catch"]\nseeds = [0]', "no runs"),
    ('tasks = ["cup-catch"]\nmethods = ["dreaming"]\nseeds = [0]\nsteps = 0', "positive"),
    ('tasks = ["cup-catch"]\nmethods = ["dreaming"]\nseeds = [0]\ncpus_per_run = nan', "finite number"),
    ('tasks = "cup-catch"', "must be a list of str"),
    ('tasks = [', "not valid TOML"),
])
def test_bad_grids_are_one_line_errors(tmp_path, text, message):
    with pytest.raises(UserError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_sweep(write(tmp_path, text), tmp_path / "runs")


def test_aliases_nested_set_tables_and_nameless_variants(tmp_path):
    sweep = load_sweep(write(tmp_path, """
        preset = "smoke"
        tasks = ["ball_in_cup-catch"]
        methods = ["dreaming"]
        seeds = [0, 1]
        set = { objective = { free_nats = 2.5 }, "train.batch_size" = 8 }
        [[variants]]
        method = "dreamer"
        seeds = [3]
    """), tmp_path)
    assert [r.name for r in sweep.runs] == ["cup-catch/dreaming/seed0", "cup-catch/dreaming/seed1",
                                            "cup-catch/dreamer/seed3"]  # seed by seed
    assert dict(sweep.runs[0].overrides) == {"objective.free_nats": "2.5", "train.batch_size": "8"}
    assert sweep.runs[0].steps == 400 and sweep.cpus_per_run is None  # the preset's steps


def test_a_failed_run_is_reported_and_the_others_still_run(tmp_path):
    grid = write(tmp_path, TINY.format(methods='["dreaming", "dreamer"]'))
    root = tmp_path / "runs"
    poisoned = root / "cartpole-balance" / "dreamer" / "seed0"
    poisoned.mkdir(parents=True)  # a different run already lives here: `dreaming train` refuses it
    other = build_config("smoke", task="walker-walk")
    (poisoned / "config.json").write_text(json.dumps(to_dict(other)))
    (poisoned / "metrics.jsonl").write_text('{"step": 1000}\n')  # it has trained: nothing to take over
    assert "nothing" in dreaming("sweep", grid, "--root", root, "--dry-run").stdout
    result = dreaming("sweep", grid, "--root", root, "--workers", 2)
    assert result.returncode == 1, result.stdout + result.stderr
    summary = {line.split("│")[1].strip(): line for line in result.stdout.splitlines() if "seed0" in line}
    assert "finished" in summary["cartpole-balance/dreaming/seed0"]
    assert "failed" in summary["cartpole-balance/dreamer/seed0"] and " 2 " in summary["cartpole-balance/dreamer/seed0"]
    assert "Error:" in (poisoned / "train.log").read_text()
    assert "1 of 2 runs failed" in result.stderr


def test_two_run_smoke_sweep_on_a_local_ray_instance(tmp_path):
    grid = write(tmp_path, TINY.format(methods='["dreaming", "dreamer"]'))
    root = tmp_path / "runs"
    result = dreaming("sweep", grid, "--root", root, "--backend", "ray", "--workers", 2)
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.count("finished") == 2
    for method in ("dreaming", "dreamer"):
        rows = (root / "cartpole-balance" / method / "seed0" / "metrics.jsonl").read_text().splitlines()
        assert json.loads(rows[-1])["final"] == 1.0
        # at the suite's own priority, not Ray's worker niceness of 15, which the run would inherit
        log = (root / "cartpole-balance" / method / "seed0" / "train.log").read_text()
        ours = os.nice(0)
        assert (f"CPU priority nice {ours}:" in log) if ours > 0 else ("CPU priority" not in log)
    again = dreaming("sweep", grid, "--root", root, "--backend", "ray", "--workers", 2)
    assert again.returncode == 0 and again.stdout.count("skipped") == 2  # Ray is not even started


def test_runs_go_seed_by_seed_then_task_by_task(tmp_path):
    """A sweep stopped part-way should leave every method of seed 0 behind, not every seed of one method."""
    sweep = load_sweep(REPO / "sweeps" / "cpu-compare.toml", tmp_path)
    assert [r.name for r in sweep.runs[:7]] == [
        "cup-catch/dreaming/seed0", "cup-catch/dreamer/seed0", "cup-catch/dreamer-nce/seed0",
        "ur5-reach/dreaming/seed0", "ur5-reach/dreamer/seed0", "ur5-reach/dreamer-nce/seed0",
        "cup-catch/dreaming/seed1"]
    ablations = load_sweep(REPO / "sweeps" / "cpu-ablations.toml", tmp_path)
    assert [r.name for r in ablations.runs] == [
        "cup-catch/dreaming-shared/seed0", "cup-catch/dreaming-augment-none/seed0",
        "cup-catch/dreaming-shared/seed1", "cup-catch/dreaming-augment-none/seed1",
        "cup-catch/dreaming-shared/seed2", "cup-catch/dreaming-augment-none/seed2",
        "cup-catch/dreaming-shared/seed3", "cup-catch/dreaming-augment-none/seed3"]


def test_the_cpu_v2_plan_sweeps_list_exactly_its_runs(tmp_path):
    """results/cpu-v2/PLAN.md's grids: A tops cup-catch up to five seeds per method; B, C and D
    change the preset's updates per env step alone (and score the final policy on 50 episodes)."""
    ratio1 = load_sweep(REPO / "sweeps" / "cpu-v2-ratio1.toml", tmp_path)
    assert sorted(r.name for r in ratio1.runs) == sorted([
        "cup-catch/dreaming/seed3", "cup-catch/dreaming/seed4", "cup-catch/dreamer/seed4",
        "cup-catch/dreamer-nce/seed3", "cup-catch/dreamer-nce/seed4"])
    assert {(r.preset, r.steps, r.overrides) for r in ratio1.runs} == {("cpu", 100_000, ())}
    committed = {p.relative_to(REPO / "results" / "cpu").as_posix()
                 for p in (REPO / "results" / "cpu" / "cup-catch").glob("dream*/seed*")
                 if p.parent.name in ("dreaming", "dreamer", "dreamer-nce")}
    assert not committed & {r.name for r in ratio1.runs}  # no committed seed is run again
    assert len(committed | {r.name for r in ratio1.runs}) == 15
    ratio2 = load_sweep(REPO / "sweeps" / "cpu-v2-ratio2.toml", tmp_path)
    grids = {task: sorted(r.name for r in ratio2.runs if r.task == task)
             for task in ("cup-catch", "cartpole-balance", "ur5-reach")}
    methods = ("dreaming", "dreamer", "dreamer-nce")
    assert grids["cup-catch"] == sorted(f"cup-catch/{m}/seed{s}" for m in methods for s in range(5))
    assert grids["ur5-reach"] == sorted(f"ur5-reach/{m}/seed{s}" for m in methods for s in range(5))
    assert grids["cartpole-balance"] == sorted(f"cartpole-balance/{m}/seed0" for m in methods)
    assert len(ratio2.runs) == 33
    for run in ratio2.runs:
        assert run.preset == "cpu" and run.steps == (100_000 if run.task == "cup-catch" else 40_000)
        assert dict(run.overrides) == {"train.train_steps": "100", "train.final_eval_episodes": "50"}


def test_unfinished_runs_are_resumed_before_new_ones_start(tmp_path):
    sweep = load_sweep(REPO / "sweeps" / "cpu-easy.toml", tmp_path)
    kinds = ["new", "finished", "partial", "new", "partial", "finished"]
    states = {spec: RunState(kind) for spec, kind in zip(sweep.runs, kinds)}
    order = to_run(sweep.runs, states)
    assert order == [sweep.runs[2], sweep.runs[4], sweep.runs[0], sweep.runs[3]]


def test_only_selects_runs_by_name_and_a_pattern_matching_nothing_is_an_error(tmp_path):
    sweep = load_sweep(REPO / "sweeps" / "cpu-compare.toml", tmp_path)
    assert len(sweep.runs) == 24
    ur5 = sweep.select(["ur5-reach/*"])
    assert len(ur5.runs) == 12 and {r.task for r in ur5.runs} == {"ur5-reach"}
    picked = sweep.select(["*/dreamer/seed1", "cup-catch/dreaming/*"])
    assert sorted(r.name for r in picked.runs) == [
        "cup-catch/dreamer/seed1", "cup-catch/dreaming/seed0", "cup-catch/dreaming/seed1",
        "cup-catch/dreaming/seed2", "cup-catch/dreaming/seed3", "ur5-reach/dreamer/seed1"]
    with pytest.raises(UserError, match="matches no run"):
        sweep.select(["ur5/*"])
    grid = write(tmp_path, TINY.format(methods='["dreaming", "dreamer"]'))
    result = dreaming("sweep", grid, "--root", tmp_path / "runs", "--only", "*/dreamer/*", "--dry-run")
    assert result.returncode == 0, result.stderr
    assert "cartpole-balance/dreamer/seed0" in result.stdout and "dreaming/seed0" not in result.stdout
    result = dreaming("sweep", grid, "--root", tmp_path / "runs", "--only", "walker/*", "--dry-run")
    assert result.returncode == 2 and "matches no run" in result.stderr and "Traceback" not in result.stderr


def test_the_cpu_grids_hold_the_cpu_preset_studies(tmp_path):
    """cpu-easy: the preset's learning check; cpu-compare: Table I at CPU scale; cpu-ablations: II and III."""
    easy = load_sweep(REPO / "sweeps" / "cpu-easy.toml", tmp_path)
    assert {(r.task, r.method, r.seed, r.steps) for r in easy.runs} == {
        (t, m, 0, 40_000) for t in ("cartpole-balance", "reacher-easy") for m in ("dreaming", "dreamer", "dreamer-nce")}
    compare = load_sweep(REPO / "sweeps" / "cpu-compare.toml", tmp_path)
    assert {(r.task, r.steps) for r in compare.runs} == {("cup-catch", 100_000), ("ur5-reach", 40_000)}
    ablations = load_sweep(REPO / "sweeps" / "cpu-ablations.toml", tmp_path)
    assert {r.variant: dict(r.overrides) for r in ablations.runs} == {
        "shared": {"objective.contrast_dynamics": "shared"}, "augment-none": {"objective.augment": "none"}}
    for sweep in (easy, compare, ablations):
        assert {r.preset for r in sweep.runs} == {"cpu"}


@pytest.mark.parametrize("exported, threads, torch_threads", [
    ({}, 1, 1),                           # the grid's cpus_per_run
    ({"OMP_NUM_THREADS": "2"}, 1, 2),     # the user's count wins over it, in both variables
    ({"MKL_NUM_THREADS": "2"}, 1, 2),
    ({}, None, None),                     # neither: torch's own default, untouched
])
def test_a_run_gets_the_thread_count_asked_for(exported, threads, torch_threads):
    """torch takes MKL_NUM_THREADS over OMP_NUM_THREADS, so an exported OMP_NUM_THREADS=2 beside
    a defaulted MKL_NUM_THREADS=1 ran one thread: both must carry the same count."""
    base = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    env = thread_env({**base, **exported}, threads)
    if torch_threads is None:
        assert not any(name in env for name in THREAD_VARS)
        return
    assert {env[name] for name in THREAD_VARS} == {str(torch_threads)}
    got = subprocess.run([sys.executable, "-c", "import torch; print(torch.get_num_threads())"],
                         env=env, capture_output=True, text=True, check=True).stdout
    assert int(got) == torch_threads


def test_the_plan_says_how_many_torch_threads_each_run_gets(tmp_path):
    grid = write(tmp_path, TINY.format(methods='["dreaming"]'))  # cpus_per_run = 1
    base = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    for exported, says in (({}, "1 torch thread each"), ({"OMP_NUM_THREADS": "2"}, "2 torch threads each")):
        result = dreaming("sweep", grid, "--root", tmp_path / "runs", "--dry-run", env={**base, **exported})
        assert result.returncode == 0, result.stderr
        assert f"on local, 1 at a time, {says}" in result.stdout


def test_a_run_stopped_before_its_first_checkpoint_is_resumed_with_its_episodes(tmp_path):
    """A kill in the prefill leaves episodes and no checkpoint: the plan says so and the rerun keeps them."""
    import numpy as np

    from dreaming_cli.parts import env_factory
    from dreaming_cli.replay import Replay
    from dreaming_cli.training.episode import run_episode

    grid = write(tmp_path, TINY.format(methods='["dreaming"]'))
    run = load_sweep(grid, tmp_path / "runs").runs[0]
    env = env_factory(build_config(run.preset, task=run.task, seed=run.seed, overrides=dict(run.overrides)))(run.seed)
    rng = np.random.default_rng(0)
    spec = env.action_spec()
    episode = run_episode(env, lambda step, first: rng.uniform(spec.minimum, spec.maximum, spec.shape).astype(np.float32))
    kept = Replay(run.logdir / "episodes").add_episode(episode.finish())  # what the prefill writes
    content = kept.read_bytes()

    plan = dreaming("sweep", grid, "--root", tmp_path / "runs", "--dry-run")
    assert plan.returncode == 0, plan.stderr
    row = next(line for line in plan.stdout.splitlines() if run.name in line)
    assert "partial: 1 episode, no checkpoint yet" in row and "resume" in row

    result = dreaming("sweep", grid, "--root", tmp_path / "runs")
    assert result.returncode == 0, result.stdout + result.stderr
    assert kept.read_bytes() == content
    episodes = sorted(p.name for p in (run.logdir / "episodes").glob("*.npz"))
    assert episodes[0] == kept.name and len(episodes) > 1  # collection went on after it


@pytest.mark.parametrize("isolate", [launch.BOOTSTRAP, None], ids=["bootstrap", "this-python"])
def test_a_run_imports_the_installed_package_not_a_dreaming_cli_folder_in_the_current_folder(
        tmp_path, monkeypatch, isolate):
    """Started from a checkout's root with a non-editable install, `python -m dreaming_cli` imported
    the checkout's dreaming_cli/, which lacks the tasks/ the install maps into it, and every
    ur5-reach run failed. The bootstrap is what Python 3.10 gets instead of -P."""
    if isolate is not None:
        monkeypatch.setattr(launch, "_NO_CWD", isolate)
    shadow = tmp_path / "dreaming_cli"
    shadow.mkdir()
    (shadow / "__init__.py").write_text("")
    (shadow / "__main__.py").write_text("raise SystemExit('the folder in the current directory ran')")
    result = subprocess.run(launch.cli_command("tasks", "list"), cwd=tmp_path, capture_output=True,
                            text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr
    assert "ur5-reach" in result.stdout and "connector-insert" in result.stdout


def test_a_checkpoint_without_counters_plans_its_run_as_partial(tmp_path):
    """The plan reads each run's latest checkpoint; one that loads but lacks what the plan reads
    is a run to resume (`dreaming train` then says what is wrong with it), not a traceback."""
    import torch

    from dreaming_cli.sweep.launch import run_state

    grid = write(tmp_path, TINY.format(methods='["dreaming"]'))
    run = load_sweep(grid, tmp_path / "runs").runs[0]
    (run.logdir / "checkpoints").mkdir(parents=True)
    for counters in ({}, {"step": "x"}, None):
        payload = {"format": "dreaming-checkpoint", "format_version": 1, "package_version": "0"}
        if counters is not None:
            payload["counters"] = counters
        torch.save(payload, run.logdir / "checkpoints" / "latest.pt")
        assert run_state(run).kind == "partial", counters
