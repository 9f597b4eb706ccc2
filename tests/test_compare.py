"""`dreaming report --compare`: Welch's t and the hierarchical bootstrap over seeds, checked by hand
on run directories written here (config.json + metrics.jsonl, read by the real loader)."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dreaming_cli.analysis import compare as comparing
from dreaming_cli.analysis import table as tables
from dreaming_cli.analysis.runs import load_runs
from dreaming_cli.config import build_config, to_dict


def write_run(root: Path, method: str, seed: int, returns: list[float]) -> None:
    cfg = build_config("smoke", {"objective.method": method}, task="cup-catch", seed=seed)
    run = root / method / f"seed{seed}"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(to_dict(cfg)))
    row = {"step": 400, "eval/returns": returns, "final": 1.0}
    (run / "metrics.jsonl").write_text(json.dumps(row) + "\n")


SCORES = {
    "dreaming": [[500.0, 520.0], [610.0, 590.0], [450.0, 470.0]],
    "dreamer": [[300.0, 320.0], [280.0, 260.0], [350.0, 330.0]],
}


@pytest.fixture
def runs(tmp_path) -> Path:
    for method, per_seed in SCORES.items():
        for seed, returns in enumerate(per_seed):
            write_run(tmp_path, method, seed, returns)
    return tmp_path


def test_welch_is_the_textbook_formula():
    a, b = np.array([510.0, 600.0, 460.0]), np.array([310.0, 270.0, 340.0])
    t, df, p = comparing.welch(a, b)
    va, vb = a.var(ddof=1) / 3, b.var(ddof=1) / 3
    assert t == pytest.approx((a.mean() - b.mean()) / math.sqrt(va + vb))
    assert df == pytest.approx((va + vb) ** 2 / (va ** 2 / 2 + vb ** 2 / 2))
    from scipy import stats

    ref = stats.ttest_ind(a, b, equal_var=False)
    assert t == pytest.approx(ref.statistic) and p == pytest.approx(ref.pvalue)


def test_welch_needs_two_seeds_a_side():
    assert all(math.isnan(x) for x in comparing.welch(np.array([1.0]), np.array([1.0, 2.0])))


def test_improvement_probability_counts_seed_pairs():
    a, b = np.array([3.0, 5.0, 7.0]), np.array([4.0, 5.0])
    # pairs a > b: (5,4), (7,4), (7,5); one tie (5,5) counts half: 3.5 of 6
    assert comparing.improvement_probability(a, b) == pytest.approx(3.5 / 6)
    assert comparing.improvement_probability(b, a) == pytest.approx(1 - 3.5 / 6)
    assert comparing.improvement_probability(np.array([1.0]), np.array([2.0, 3.0])) == 0.0


def test_holm_adjusts_by_rank_and_stays_monotone():
    # m = 4 tests (nan is none): sorted 0.01, 0.02, 0.03, 0.04 times 4, 3, 2, 1 -> 0.04, 0.06,
    # 0.06, and 0.04 raised to 0.06 (an adjusted p is never below the one ranked before it)
    got = comparing.holm([0.03, 0.01, math.nan, 0.04, 0.02])
    assert math.isnan(got[2])
    assert got[:2] + got[3:] == pytest.approx([0.06, 0.04, 0.06, 0.06])
    assert comparing.holm([0.5, 0.9]) == [1.0, 1.0]  # capped at 1
    assert comparing.holm([0.2]) == [0.2] and comparing.holm([]) == []


def test_bootstrap_interval_holds_the_difference_and_shrinks_with_no_spread():
    a, b = [[10.0, 12.0], [14.0, 16.0]], [[1.0, 3.0], [2.0, 4.0]]
    low, high = comparing.bootstrap_ci(a, b, samples=4000)
    assert 0 < low <= 13.0 - 2.5 <= high  # the observed difference (13 − 2.5) inside, 0 outside
    assert comparing.bootstrap_ci(a, b, samples=4000) == (low, high)  # seeded: reproducible
    assert comparing.bootstrap_ci([[5.0, 5.0]] * 3, [[2.0, 2.0]] * 3) == (3.0, 3.0)


def test_compare_against_dreaming_per_task(runs):
    records, _ = load_runs([runs])
    table = tables.build_table(records)
    (only,) = comparing.compare(table)
    assert only.reference.method == "dreaming" and only.column.method == "dreamer"
    dreaming = np.array([np.mean(r) for r in SCORES["dreaming"]])
    dreamer = np.array([np.mean(r) for r in SCORES["dreamer"]])
    assert only.delta == pytest.approx(dreamer.mean() - dreaming.mean())
    assert only.seeds == (3, 3)
    assert only.ci[1] < 0 and only.p < 0.05 and only.verdict == "behind"
    assert only.p_holm == pytest.approx(only.p)  # one test: nothing to adjust for
    assert only.improvement == 0.0  # every dreamer seed below every dreaming seed


def test_two_seeds_are_reported_but_not_judged(tmp_path):
    for method, per_seed in SCORES.items():
        for seed, returns in enumerate(per_seed[:2]):
            write_run(tmp_path, method, seed, returns)
    records, _ = load_runs([tmp_path])
    (only,) = comparing.compare(tables.build_table(records))
    assert only.verdict.startswith("too few seeds to tell")


def test_report_compare_through_the_cli(runs):
    env = {**os.environ, "COLUMNS": "200"}
    result = subprocess.run([sys.executable, "-m", "dreaming_cli", "report", str(runs), "--compare"],
                            capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == 0, result.stderr
    row = next(line for line in result.stdout.splitlines() if line.startswith("| cup-catch | Dreamer"))
    assert "| Dreaming |" in row and row.rstrip().endswith("| behind |")
    bad = subprocess.run([sys.executable, "-m", "dreaming_cli", "report", str(runs), "--compare",
                          "--format", "csv"], capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def write_grid_run(root: Path, method: str, seed: int, returns: list[list[float]], **overrides) -> None:
    """A run whose evaluations are `returns` (periodic rows, the last one final), with config overrides."""
    cfg = build_config("smoke", {"objective.method": method, **overrides}, task="cup-catch", seed=seed)
    run = root / method / f"seed{seed}"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(to_dict(cfg)))
    rows = [{"step": 100 * (i + 1), "eval/returns": r} for i, r in enumerate(returns)]
    rows[-1]["final"] = 1.0
    (run / "metrics.jsonl").write_text("".join(json.dumps(row) + "\n" for row in rows))


def two_ratio_grid(tmp_path: Path) -> Path:
    """Three methods at two update ratios: 10 final episodes at the first, 50 at the second."""
    rng = np.random.default_rng(0)
    centre = {"dreaming": 800, "dreamer": 400, "dreamer-nce": 500}
    for ratio, (folder, finals) in {2: ("ratio1", 10), 4: ("ratio2", 50)}.items():
        for method, mean in centre.items():
            for seed in range(4):
                periodic = [0.0, 100.0, 200.0]  # an evaluation before the final one
                final = list(rng.normal(mean - 100 * (ratio == 4) * (method == "dreaming"), 50, finals))
                write_grid_run(tmp_path / folder, method, seed, [periodic, final],
                               **{"train.train_steps": ratio, "train.final_eval_episodes": finals})
    return tmp_path


def test_a_table_of_two_update_ratios_compares_the_methods_within_each_ratio(tmp_path):
    """The pre-registered family of results/cpu-v2/PLAN.md: each baseline against Dreaming at
    the same ratio, four tests, Holm over those four; nothing across ratios."""
    root = two_ratio_grid(tmp_path)
    records, _ = load_runs([root])
    table = tables.build_table(records, episodes=None)
    pairs = {(c.column.label, c.reference.label) for c in comparing.compare(table)}
    assert pairs == {
        ("Dreamer w/ J_likelihood (train_steps=2)", "Dreaming (train_steps=2)"),
        ("Dreamer w/ J_NCE (train_steps=2)", "Dreaming (train_steps=2)"),
        ("Dreamer w/ J_likelihood (train_steps=4)", "Dreaming (train_steps=4)"),
        ("Dreamer w/ J_NCE (train_steps=4)", "Dreaming (train_steps=4)"),
    }
    counts = {c.label: {len(run.returns) for run in table.cell("cup-catch", c).runs} for c in table.columns}
    assert counts["Dreaming (train_steps=2)"] == {10} and counts["Dreaming (train_steps=4)"] == {50}


def test_episodes_final_takes_each_runs_final_evaluation_whatever_its_size(tmp_path):
    root = two_ratio_grid(tmp_path)
    records, _ = load_runs([root / "ratio2" / "dreaming"])
    final = tables.build_table(records, episodes=None).cells
    [cell] = final.values()
    assert [len(run.returns) for run in cell.runs] == [50] * 4
    last10 = tables.build_table(records, episodes=10).cells
    assert [len(run.returns) for run in next(iter(last10.values())).runs] == [10] * 4
    records, _ = load_runs([root / "ratio1" / "dreamer"])
    spanning = tables.build_table(records, episodes=12)  # 10 final + 2 of the periodic row before
    assert [run.returns[:2] for run in spanning.cell("cup-catch", spanning.columns[0]).runs][0] == (100.0, 200.0)


def test_a_holm_verdict_reads_the_adjusted_p(tmp_path):
    root = two_ratio_grid(tmp_path)
    records, _ = load_runs([root])
    table = tables.build_table(records, episodes=None)
    own, family = comparing.compare(table), comparing.compare(table, verdict_on="holm")
    assert [c.p_holm for c in own] == [c.p_holm for c in family]
    for mine, theirs in zip(own, family):
        adjusted = comparing.Comparison(**{**vars(mine), "p": mine.p_holm})
        assert theirs.verdict == adjusted.verdict  # the p Holm, read as if it were the p
    text = comparing.to_markdown(family)
    assert "The verdict reads p Holm, the comparisons as one family." in text


def test_report_episodes_final_and_verdict_holm_through_the_cli(tmp_path):
    from click.testing import CliRunner

    from dreaming_cli.cli import main

    root = two_ratio_grid(tmp_path)
    done = CliRunner().invoke(main, ["report", str(root), "--episodes", "final", "--compare", "--verdict", "holm"])
    assert done.exit_code == 0, done.output
    assert "the episodes of the newest evaluation" in done.output and "(4×50)" in done.output
    assert done.output.count("| cup-catch |") == 4 + 1  # four comparisons and the table's row
    bad = CliRunner().invoke(main, ["report", str(root), "--episodes", "last"])
    assert bad.exit_code == 2 and "neither a number of episodes nor 'final'" in bad.output
