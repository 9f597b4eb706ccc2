"""`dreaming report` and `dreaming plot` on real runs: a smoke sweep (sweeps/smoke.toml: Dreaming
on seeds 0 and 1, Dreamer on seed 0, 7 evaluation episodes each) trained once for the module by
`dreaming sweep --backend local`, then every number checked against a hand computation from the
runs' own metrics.jsonl."""
from __future__ import annotations

import csv
import io
import json
import os
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dreaming_cli.analysis import plot as plots
from dreaming_cli.analysis import runs as runs_module
from dreaming_cli.config import build_config, to_dict

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "sweeps" / "smoke.toml"
TASK = "cartpole-balance"
RUNS = {("dreaming", 0), ("dreaming", 1), ("dreamer", 0)}
CELL = re.compile(r"^(\*\*)?(-?\d+(?:\.\d+)?)(\*\*)? ± (\d+(?:\.\d+)?) \((\d+)×(\d+)\)$")


def dreaming(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dreaming_cli", *map(str, args)], check=False, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, "COLUMNS": "200"})


@pytest.fixture(scope="module")
def sweep_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("smoke") / "runs"
    result = dreaming("sweep", SMOKE, "--root", root, "--workers", 2)
    assert result.returncode == 0, result.stdout + result.stderr
    return root


def hand_returns(run: Path, step: int | None = None, count: int = 10) -> list[float]:
    """The last `count` evaluation episodes at or before `step`, straight from the JSON lines."""
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    episodes = [r for row in rows if "eval/returns" in row and (step is None or row["step"] <= step)
                for r in row["eval/returns"]]
    return episodes[-count:]


def hand_cell(root: Path, method: str, step: int | None = None, count: int = 10) -> tuple[float, float, int, int]:
    per_run = [hand_returns(root / TASK / method / f"seed{s}", step, count) for m, s in sorted(RUNS) if m == method]
    pooled = np.concatenate(per_run)
    return float(np.mean(pooled)), float(np.std(pooled)), len(per_run), len(per_run[0])


def md_rows(text: str) -> dict[str, dict[str, str]]:
    lines = [line for line in text.splitlines() if line.startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert set(lines[1]) <= set("|:-")
    rows = {}
    for line in lines[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = dict(zip(header, cells))
    return rows


def test_sweep_made_one_finished_run_dir_each(sweep_root):
    for method, seed in RUNS:
        run = sweep_root / TASK / method / f"seed{seed}"
        config = json.loads((run / "config.json").read_text())
        assert (config["objective"]["method"], config["seed"], config["task"]) == (method, seed, TASK)
        rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
        assert rows[-1]["final"] == 1.0 and len(rows[-1]["eval/returns"]) == 3
        assert "done: 400 env steps" in (run / "train.log").read_text()


def test_report_md_is_the_hand_computed_table(sweep_root):
    result = dreaming("report", sweep_root, "--decimals", "2")
    assert result.returncode == 0, result.stderr
    row = md_rows(result.stdout)[TASK]
    assert row["Steps"] == "400"
    means = {}
    for method, column in (("dreaming", "Dreaming"), ("dreamer", "Dreamer w/ J_likelihood")):
        mean, std, seeds, episodes = hand_cell(sweep_root, method)
        assert (seeds, episodes) == ((2, 7) if method == "dreaming" else (1, 7))
        match = CELL.match(row[column])
        assert match, row[column]
        assert match.group(2) == f"{mean:.2f}" and match.group(4) == f"{std:.2f}"
        assert (int(match.group(5)), int(match.group(6))) == (seeds, episodes)
        means[column] = (mean, bool(match.group(1)))
    best = max(means, key=lambda c: means[c][0])
    assert [c for c, (_, bold) in means.items() if bold] == [best]
    assert "fewer than 10 evaluation episodes" in result.stdout  # 7 per run: said, not hidden


def test_report_csv_is_unrounded_and_marks_the_best(sweep_root):
    result = dreaming("report", sweep_root, "--format", "csv", "--episodes", "4")
    assert result.returncode == 0, result.stderr
    lines = list(csv.DictReader(io.StringIO(result.stdout)))
    assert [(r["task"], r["method"]) for r in lines] == [(TASK, "dreaming"), (TASK, "dreamer")]
    for line in lines:  # 4 episodes: the final evaluation's 3, one of the periodic one's 2
        mean, std, seeds, _ = hand_cell(sweep_root, line["method"], count=4)
        assert float(line["mean"]) == pytest.approx(mean, rel=1e-12)
        assert float(line["std"]) == pytest.approx(std, rel=1e-12, abs=1e-12)
        assert int(line["seeds"]) == seeds and int(line["episodes"]) == seeds * 4 and line["step"] == "400"
    best = max(lines, key=lambda r: float(r["mean"]))
    assert [r["best"] for r in lines] == ["1" if r is best else "0" for r in lines]


def test_report_at_a_step_takes_the_evaluations_before_it(sweep_root):
    result = dreaming("report", sweep_root, "--step", 399, "--decimals", 2)
    assert result.returncode == 0, result.stderr
    row = md_rows(result.stdout)[TASK]
    assert row["Steps"] == "200"
    mean, std, seeds, episodes = hand_cell(sweep_root, "dreaming", step=399)
    assert episodes == 2
    assert CELL.match(row["Dreaming"]).group(2, 4, 5, 6) == (f"{mean:.2f}", f"{std:.2f}", str(seeds), "2")


def test_a_run_without_evaluation_before_the_step_is_missing_with_a_note(sweep_root):
    result = dreaming("report", sweep_root, "--step", 100)
    assert result.returncode == 0, result.stderr
    row = md_rows(result.stdout)[TASK]
    assert row["Dreaming"] == row["Dreamer w/ J_likelihood"] == row["Steps"] == "—"
    assert result.stdout.count("no evaluation at or before step 100") == 3
    csv_out = dreaming("report", sweep_root, "--step", 100, "--format", "csv")
    lines = list(csv.DictReader(io.StringIO(csv_out.stdout)))
    assert all(r["mean"] == "" and r["std"] == "" for r in lines)  # missing, not zero
    assert "no evaluation at or before step 100" in csv_out.stderr


@pytest.fixture(scope="module")
def second_task(sweep_root, tmp_path_factory) -> Path:
    """A copy of one Dreaming run relabelled as pendulum-swingup: a task with no Dreamer run."""
    root = tmp_path_factory.mktemp("other")
    run = root / "pendulum-swingup" / "dreaming" / "seed0"
    run.mkdir(parents=True)
    source = sweep_root / TASK / "dreaming" / "seed0"
    shutil.copy(source / "metrics.jsonl", run)
    config = json.loads((source / "config.json").read_text())
    config["task"] = "pendulum-swingup"
    (run / "config.json").write_text(json.dumps(config))
    return root


def test_missing_cells_show_as_missing_and_rows_follow_the_paper(sweep_root, second_task):
    out = dreaming("report", sweep_root, second_task).stdout
    rows = md_rows(out)
    assert list(rows) == ["pendulum-swingup", TASK]  # Table I's tasks first, then the others
    assert rows["pendulum-swingup"]["Dreamer w/ J_likelihood"] == "—"
    assert CELL.match(rows["pendulum-swingup"]["Dreaming"]).group(5, 6) == ("1", "7")
    latex = dreaming("report", sweep_root, second_task, "--format", "latex").stdout
    body = [line.strip() for line in latex.splitlines() if line.strip().endswith("\\\\")]
    assert body[0].startswith("Task & Steps & Dreaming & Dreamer w/ $\\mathcal{J}^{\\mathrm{likelihood}}$")
    assert [line.split(" & ")[0] for line in body[1:]] == ["pendulum-swingup", TASK]
    assert all(line.count(" & ") == 3 for line in body)
    assert body[1].split(" & ")[3] == "--- \\\\" and "\\textbf{" in body[2]
    assert "\\begin{tabular}{lrcc}" in latex and "\\bottomrule" in latex


def test_report_out_writes_the_file(sweep_root, tmp_path):
    out = tmp_path / "table.md"
    result = dreaming("report", sweep_root, "--out", out)
    assert result.returncode == 0 and result.stdout == ""
    assert md_rows(out.read_text())[TASK]["Steps"] == "400"
    assert dreaming("report", tmp_path / "nowhere").returncode == 2


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_plot_writes_one_panel_per_task(sweep_root, second_task, tmp_path):
    one, two = tmp_path / "one.png", tmp_path / "two.png"
    result = dreaming("plot", sweep_root, "--out", one)
    assert result.returncode == 0, result.stderr
    assert "1 panel" in result.stderr
    assert dreaming("plot", sweep_root, second_task, "--out", two).returncode == 0
    (w1, h1), (w2, h2) = png_size(one), png_size(two)
    assert w1 >= 600 and h1 >= 300 and w2 > w1 and h2 <= h1  # two panels side by side, one row
    records, _ = runs_module.load_runs([sweep_root, second_task])
    fig = plots.learning_curves(records, band="minmax")
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert sorted(ax.get_title().split()[0] for ax in panels) == sorted(["pendulum-swingup", TASK])
    labels = {text.get_text() for text in fig.legends[0].get_texts()}
    assert labels == {"Dreaming", "Dreamer w/ J_likelihood", "random (prefill)"}
    assert "min–max" in fig.get_suptitle()


def test_plot_draws_other_metrics_one_row_each(sweep_root, tmp_path):
    out = tmp_path / "metrics.png"
    result = dreaming("plot", sweep_root, "--metric", "train/return", "--metric", "imagine/action_std",
                      "--out", out)
    assert result.returncode == 0, result.stderr
    assert "2 panels" in result.stderr
    records, _ = runs_module.load_runs([sweep_root])
    fig = plots.learning_curves(records, metrics=("train/return", "imagine/action_std"))
    left = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_ylabel() for ax in left] == ["train/return", "imagine/action_std"]
    run = sweep_root / TASK / "dreaming" / "seed0"
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    by_hand = [(r["step"], r["imagine/action_std"]) for r in rows if "imagine/action_std" in r]
    assert by_hand and runs_module.metric_curve(run, "imagine/action_std") == by_hand
    unknown = dreaming("plot", sweep_root, "--metric", "no/such", "--out", tmp_path / "x.png")
    assert unknown.returncode == 2 and "no/such" in unknown.stderr and not (tmp_path / "x.png").exists()


def test_random_line_is_the_mean_prefill_return(sweep_root):
    records, _ = runs_module.load_runs([sweep_root])
    by_hand = [row["train/return"] for m, s in RUNS
               for row in map(json.loads, (sweep_root / TASK / m / f"seed{s}" / "metrics.jsonl").read_text().splitlines())
               if row["step"] <= 200]
    assert len(by_hand) == 6  # 2 episodes of 100 env steps in each run's 200-step prefill
    assert plots.random_score(records) == pytest.approx(np.mean(by_hand))


def test_rerunning_the_sweep_skips_finished_runs(sweep_root):
    logs = {run: run.read_text() for run in sweep_root.glob("*/*/*/train.log")}
    result = dreaming("sweep", SMOKE, "--root", sweep_root, "--workers", 2)
    assert result.returncode == 0, result.stderr
    assert result.stdout.count("skipped") == 3 and "3 already finished, 0 to run" in result.stderr
    assert {run: run.read_text() for run in logs} == logs  # no run was started


# ---------------------------------------------------------------------------------- columns
def fake_run(root: Path, name: str, method: str = "dreaming", seed: int = 0, **overrides) -> Path:
    cfg = build_config("smoke", overrides, task="cup-catch", seed=seed, **{"objective.method": method})
    run = root / name / f"seed{seed}"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(to_dict(cfg)))
    (run / "metrics.jsonl").write_text(json.dumps({"step": 10, "eval/returns": [1.0]}) + "\n")
    return run


def test_columns_are_labelled_by_what_differs(tmp_path):
    fake_run(tmp_path, "dreaming")
    fake_run(tmp_path, "dreaming", seed=1)
    fake_run(tmp_path, "k5", **{"objective.overshoot": 5})
    fake_run(tmp_path, "k1", **{"objective.overshoot": 1})
    fake_run(tmp_path, "shared", **{"objective.contrast_dynamics": "shared"})
    fake_run(tmp_path, "none", **{"objective.augment": "none"})
    fake_run(tmp_path, "dreamer", method="dreamer", **{"objective.overshoot": 5})  # not read by dreamer
    fake_run(tmp_path, "nce", method="dreamer-nce", **{"train.batch_size": 8})
    fake_run(tmp_path, "nce", method="dreamer-nce", seed=1, **{"train.eval_every": 7})  # not the experiment
    records, notes = runs_module.load_runs([tmp_path])
    assert notes == []
    columns = sorted({r.column for r in records}, key=lambda c: c.sort_key)
    assert [c.label for c in columns] == [
        "Dreaming", "Dreaming (shared)", "Dreaming (augment=none)", "Dreaming (K=1)", "Dreaming (K=5)",
        "Dreamer w/ J_likelihood", "Dreamer w/ J_NCE", "Dreamer w/ J_NCE (batch_size=8)"]


def test_a_tie_between_two_non_default_values_labels_both_sides(tmp_path):
    fake_run(tmp_path, "a", **{"behavior.actor_entropy": 3e-4})
    fake_run(tmp_path, "b", **{"behavior.actor_entropy": 1e-2})
    records, _ = runs_module.load_runs([tmp_path])
    assert sorted(r.label for r in records) == [
        "Dreaming (actor_entropy=0.0003)", "Dreaming (actor_entropy=0.01)"]


def test_a_tie_with_the_default_on_one_side_labels_both_sides(tmp_path):
    """Two runs apart only in a key one of them leaves at the default: each is named by its value
    (a legend saying `actor_entropy=0.01` beside a bare name would hide what the other ran)."""
    fake_run(tmp_path, "a", **{"behavior.actor_entropy": 0.0})
    fake_run(tmp_path, "b", **{"behavior.actor_entropy": 1e-2})
    records, _ = runs_module.load_runs([tmp_path])
    assert sorted(r.label for r in records) == [
        "Dreaming (actor_entropy=0.0)", "Dreaming (actor_entropy=0.01)"]


def test_a_key_missing_from_an_old_config_reads_as_the_behaviour_it_had(tmp_path):
    """`optim.update_order` absent (a run from before the key) is `sequential`, the order it ran
    with: beside a run that names `sequential`, no label; beside `joint`, that one is labelled."""
    old = fake_run(tmp_path, "old", **{"optim.update_order": "sequential"})
    config = json.loads((old / "config.json").read_text())
    del config["optim"]["update_order"]
    (old / "config.json").write_text(json.dumps(config))
    fake_run(tmp_path, "new", **{"optim.update_order": "sequential"})
    fake_run(tmp_path, "new", seed=1, **{"optim.update_order": "sequential"})
    records, _ = runs_module.load_runs([tmp_path])
    assert {r.label for r in records} == {"Dreaming"}
    fake_run(tmp_path, "joint", **{"optim.update_order": "joint"})
    records, _ = runs_module.load_runs([tmp_path])
    assert sorted(r.label for r in records) == ["Dreaming"] * 3 + ["Dreaming (update_order=joint)"]


# ---------------------------------------------------------------------------------- paper rows
def test_paper_rows_sit_under_each_column_of_the_same_method_and_ablation(tmp_path):
    fake_run(tmp_path, "dreaming")
    fake_run(tmp_path, "shared", **{"objective.contrast_dynamics": "shared"})
    fake_run(tmp_path, "none", **{"objective.augment": "none"})
    fake_run(tmp_path, "k2", **{"objective.overshoot": 2})  # not in Table IV
    fake_run(tmp_path, "dreamer", method="dreamer")
    fake_run(tmp_path, "nce", method="dreamer-nce")
    result = dreaming("report", tmp_path, "--paper")
    assert result.returncode == 0, result.stderr
    rows = md_rows(result.stdout)
    paper = rows["cup-catch (paper)"]
    assert paper["Steps"] == "100K"  # Table I's budget for cup-catch
    assert paper["Dreaming"] == "925 ± 48"  # Table I
    assert paper["Dreaming (shared)"] == "575 ± 449"  # Table II
    assert paper["Dreaming (augment=none)"] == "866 ± 133"  # Table III, no crop, no jitter
    assert paper["Dreaming (K=2)"] == "—"
    assert paper["Dreamer w/ J_likelihood"] == "698 ± 350"
    assert paper["Dreamer w/ J_NCE"] == "609 ± 404"
    assert CELL.match(rows["cup-catch"]["Dreaming"])  # the run's own row is unchanged
    assert "(paper)" not in dreaming("report", tmp_path).stdout


def test_paper_fields_in_csv_and_no_paper_row_for_a_task_the_paper_did_not_run(tmp_path):
    fake_run(tmp_path, "cup")
    cfg = build_config("smoke", {}, task="cartpole-balance", seed=0)
    other = tmp_path / "balance" / "seed0"
    other.mkdir(parents=True)
    (other / "config.json").write_text(json.dumps(to_dict(cfg)))
    (other / "metrics.jsonl").write_text(json.dumps({"step": 10, "eval/returns": [2.0]}) + "\n")
    md = dreaming("report", tmp_path, "--paper").stdout
    assert "cup-catch (paper)" in md and "cartpole-balance (paper)" not in md
    lines = list(csv.DictReader(io.StringIO(dreaming("report", tmp_path, "--paper", "--format", "csv").stdout)))
    by_task = {line["task"]: line for line in lines}
    assert (by_task["cup-catch"]["paper_mean"], by_task["cup-catch"]["paper_steps"],
            by_task["cup-catch"]["paper_table"]) == ("925", "100000", "I")
    assert by_task["cartpole-balance"]["paper_mean"] == ""
    latex = dreaming("report", tmp_path, "--paper", "--format", "latex").stdout
    assert "\\quad\\textit{paper} & 100K & \\textit{925} $\\pm$ {\\scriptsize 48}" in latex


def test_every_paper_score_is_for_a_task_of_the_suite():
    from dreaming_cli.analysis import paper_scores
    from dreaming_cli.envs.registry import paper_task_names

    assert paper_scores.tasks() == paper_task_names()  # Table I, all 15, in its order
    assert {task for task, _, _ in paper_scores.SCORES} == set(paper_task_names())
    ablated = {task for task, _, variant in paper_scores.SCORES if variant}
    assert ablated == {"cup-catch", "reacher-hard", "finger-turn-hard"}
