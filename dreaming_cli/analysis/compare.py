"""How sure a table's differences are: each column against a reference column, per task, over seeds.

The unit of replication is the seed (a run): its score is the mean of its evaluation episodes
in the cell. Episodes of one run are not independent samples of the method, so the tests
below never treat them as such:
- Welch's t over the per-seed scores (unequal variances), two-sided p;
- a 95% bootstrap interval of the difference of means, resampling seeds with replacement and
  then episodes within each resampled seed (a hierarchical bootstrap), seeded, so a report is
  reproducible.
With fewer than `MIN_SEEDS` seeds on either side the verdict says so, whatever the numbers.
A report makes several comparisons at once, so it also gives each p adjusted for all of them
(Holm's step-down, which bounds the chance of any false "ahead"/"behind" among them at the
level); the verdict reads the unadjusted p, one comparison on its own.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from dreaming_cli.analysis.runs import ABLATION_KEYS, Column
from dreaming_cli.analysis.table import Cell, Table

MIN_SEEDS = 3
"""Below this many seeds per side a difference is reported but not judged."""
BOOTSTRAP_SAMPLES = 10_000


@dataclasses.dataclass(frozen=True)
class Comparison:
    task: str
    column: Column
    reference: Column
    delta: float
    """Mean of the column's seed scores minus the reference's."""
    ci: tuple[float, float]
    t: float
    df: float
    p: float
    seeds: tuple[int, int]
    p_holm: float = math.nan
    """`p` adjusted for every comparison of the same report (`holm`)."""
    improvement: float = math.nan
    """P(a seed of the column scores above a seed of the reference), `improvement_probability`."""
    verdict_on: str = "p"
    """"p": the verdict reads this comparison's own p; "holm": its Holm-adjusted p."""

    @property
    def verdict(self) -> str:
        if min(self.seeds) < MIN_SEEDS:
            return f"too few seeds to tell ({self.seeds[0]} vs {self.seeds[1]}; {MIN_SEEDS}+ each needed)"
        low, high = self.ci
        p = self.p_holm if self.verdict_on == "holm" else self.p
        if low > 0 and p < 0.05:
            return "ahead"
        if high < 0 and p < 0.05:
            return "behind"
        return "no clear difference"


def seed_scores(cell: Cell) -> np.ndarray:
    return np.array([np.mean(run.returns) for run in cell.runs], dtype=float)


def welch(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """(t, df, two-sided p) of mean(a) − mean(b); nan where a side has one seed or no spread."""
    if len(a) < 2 or len(b) < 2:
        return math.nan, math.nan, math.nan
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    if va + vb == 0:
        return math.nan, math.nan, math.nan
    t = (a.mean() - b.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    from scipy import stats  # a dependency of dm_control; imported only here

    return float(t), float(df), float(2 * stats.t.sf(abs(t), df))


def improvement_probability(a: np.ndarray, b: np.ndarray) -> float:
    """Share of (seed of a, seed of b) pairs where a's seed scores higher, ties counting half:
    the Mann–Whitney U over |a|·|b| (rliable's "probability of improvement"). 0 or 1 when every
    run of one side is above every run of the other."""
    if not len(a) or not len(b):
        return math.nan
    wins = (a[:, None] > b[None, :]).sum() + 0.5 * (a[:, None] == b[None, :]).sum()
    return float(wins / (len(a) * len(b)))


def holm(ps: Sequence[float]) -> list[float]:
    """Holm–Bonferroni adjusted p values, in the order given; nan (no test) stays nan and is not
    counted among the m tests."""
    finite = sorted((p, i) for i, p in enumerate(ps) if not math.isnan(p))
    adjusted = [math.nan] * len(ps)
    running = 0.0
    for rank, (p, i) in enumerate(finite):
        running = max(running, min(1.0, (len(finite) - rank) * p))
        adjusted[i] = running
    return adjusted


def bootstrap_ci(
    a: Sequence[Sequence[float]], b: Sequence[Sequence[float]], *, samples: int = BOOTSTRAP_SAMPLES,
    seed: int = 0, level: float = 0.95,
) -> tuple[float, float]:
    """Interval of mean(seed scores of a) − mean(seed scores of b); a, b: episodes per seed."""
    rng = np.random.default_rng(seed)

    def resampled_means(runs: Sequence[Sequence[float]]) -> np.ndarray:
        runs = [np.asarray(r, dtype=float) for r in runs]
        picks = rng.integers(0, len(runs), size=(samples, len(runs)))
        scores = np.empty((samples, len(runs)))
        for i, run in enumerate(runs):
            episodes = rng.integers(0, len(run), size=(samples, len(run)))
            scores[:, i] = run[episodes].mean(axis=1)
        return np.take_along_axis(scores, picks, axis=1).mean(axis=1)

    diff = resampled_means(a) - resampled_means(b)
    tail = (1 - level) / 2
    return float(np.quantile(diff, tail)), float(np.quantile(diff, 1 - tail))


def setting(column: Column) -> tuple:
    """The column's config values apart from the paper's ablations: what a baseline is compared
    at (train_steps=100, say), where an ablation is a variant of the reference method."""
    return tuple((k, v) for k, v in column.variant if k not in ABLATION_KEYS)


def references(columns: Sequence[Column], reference: Column | None = None) -> dict[Column, Column]:
    """The column each other column is compared with. By default every column is compared with
    the first (the reference method's own); where columns differ in a setting other than the
    ablations (update ratio, discount, ...), each is compared with the reference method's column
    at the same setting, if there is one, so that a table holding two update ratios compares
    the methods within each ratio and not one ratio against the other."""
    if not columns:
        return {}
    first = columns[0] if reference is None else reference
    if reference is not None:
        return {c: first for c in columns if c != first}
    own = {setting(c): c for c in reversed(columns)
           if c.method_rank == first.method_rank and not [k for k, _ in c.variant if k in ABLATION_KEYS]}
    grouped = {key: [c for c in columns if setting(c) == key] for key in {setting(c) for c in columns}}
    out = {}
    for column in columns:
        if column == first:
            continue
        ref = own.get(setting(column))
        if ref is not None and ref != column:
            out[column] = ref
        elif ref == column and len(grouped[setting(column)]) > 1:
            continue  # the reference of its own setting's columns
        else:
            out[column] = first
    return out


def compare(table: Table, reference: Column | None = None, *, verdict_on: str = "p") -> list[Comparison]:
    """Every other column of every task against its reference (`references`; `reference` given:
    that column for all). `verdict_on` "holm": the verdicts read the Holm-adjusted p."""
    if not table.columns:
        return []
    refs = references(table.columns, reference)
    out = []
    for task in table.tasks:
        for column in table.columns:
            cell, reference_column = table.cell(task, column), refs.get(column)
            ref = table.cell(task, reference_column) if reference_column is not None else None
            if cell is None or ref is None:
                continue
            a, b = seed_scores(cell), seed_scores(ref)
            t, df, p = welch(a, b)
            ci = bootstrap_ci([r.returns for r in cell.runs], [r.returns for r in ref.runs])
            out.append(Comparison(task, column, reference_column, float(a.mean() - b.mean()), ci, t, df, p,
                                  (len(a), len(b)), improvement=improvement_probability(a, b),
                                  verdict_on=verdict_on))
    adjusted = holm([c.p for c in out])
    return [dataclasses.replace(c, p_holm=q) for c, q in zip(out, adjusted)]


VERDICT_TEXT = {"p": "The verdict reads p, each comparison on its own.",
                "holm": "The verdict reads p Holm, the comparisons as one family."}


def to_markdown(comparisons: Sequence[Comparison], decimals: int = 0) -> str:
    if not comparisons:
        return "No two columns share a task: nothing to compare.\n"
    lines = [
        "Each column against the reference, per task: Δ = difference of the means of per-seed "
        "scores (a seed's score: the mean of its evaluation episodes); 95% interval from a "
        f"hierarchical bootstrap (seeds, then episodes; {BOOTSTRAP_SAMPLES} samples); Welch's t "
        "over seeds, two-sided p; p Holm: the same p adjusted for all "
        f"{sum(not math.isnan(c.p) for c in comparisons)} tests of this table (Holm–Bonferroni). "
        f"{VERDICT_TEXT[comparisons[0].verdict_on]} P(>): the share of (column seed, "
        "reference seed) pairs in which the column's seed scores higher (ties half).", "",
        "| Task | Column | vs | Δ | 95% CI | Welch t (df) | p | p Holm | P(>) | verdict |",
        "|:--|:--|:--|--:|--:|--:|--:|--:|--:|:--|",
    ]
    f = f".{decimals}f"
    for c in comparisons:
        welch_text = "—" if math.isnan(c.t) else f"{c.t:.2f} ({c.df:.1f})"
        p_text, holm_text = ("—" if math.isnan(x) else f"{x:.3f}" for x in (c.p, c.p_holm))
        lines.append(f"| {c.task} | {c.column.label} | {c.reference.label} | {c.delta:+{f}} | "
                     f"[{c.ci[0]:{f}}, {c.ci[1]:{f}}] | {welch_text} | {p_text} | {holm_text} | "
                     f"{c.improvement:.2f} | {c.verdict} |")
    return "\n".join(lines) + "\n"
