"""Learning curves: evaluation return against env steps, one panel per task, one colour per column.

Each line is the mean over seeds of each run's evaluation return at that step; the band is
±1 std over seeds (or their min–max). The dashed grey line is a uniform-random policy's return:
the mean train/return of the prefill episodes. Other metrics of metrics.jsonl (train/return,
imagine/action_std, ...) can be drawn too, one row of panels per metric. matplotlib is imported here only, and drawn with
its Agg canvas directly (no pyplot, no global backend switch).
"""
from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from pathlib import Path

from dreaming_cli import fileio
from dreaming_cli.analysis.runs import Column, RunRecord, metric_curve
from dreaming_cli.analysis.table import format_steps, task_order
from dreaming_cli.errors import UserError

BANDS = ("std", "minmax")
FORMATS = ("png", "pdf", "svg")
_BAND_TEXT = {"std": "mean ± 1 std over seeds", "minmax": "mean, min–max over seeds"}


EVAL_RETURN = "eval/return"
RETURN_METRICS = (EVAL_RETURN, "train/return")
"""Metrics drawn with the random policy's line."""


def run_curve(run: RunRecord, metric: str = EVAL_RETURN) -> list[tuple[int, float]]:
    return run.curve() if metric == EVAL_RETURN else metric_curve(run.path, metric)


def mean_curve(
    runs: Sequence[RunRecord], band: str = "std", metric: str = EVAL_RETURN,
) -> tuple[list[int], list[float], list[float], list[float]]:
    """Steps, mean, band low, band high over the runs that logged `metric` at each step."""
    by_step: dict[int, list[float]] = {}
    for run in runs:
        for step, value in run_curve(run, metric):
            by_step.setdefault(step, []).append(value)
    steps, means, lows, highs = [], [], [], []
    for step, values in sorted(by_step.items()):
        mean = sum(values) / len(values)
        if band == "minmax":
            low, high = min(values), max(values)
        else:
            std = math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))
            low, high = mean - std, mean + std
        steps.append(step)
        means.append(mean)
        lows.append(low)
        highs.append(high)
    return steps, means, lows, highs


def random_score(runs: Sequence[RunRecord]) -> float | None:
    """Mean train/return of the episodes that ended within the prefill (uniform random actions)."""
    values = [r for run in runs for r in run.prefill_returns]
    return sum(values) / len(values) if values else None


def learning_curves(records: Sequence[RunRecord], *, band: str = "std",
                    metrics: Sequence[str] = (EVAL_RETURN,)):
    """A matplotlib Figure: one panel per task (paper order) and metric, one colour per column."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    if band not in BANDS:
        raise ValueError(f"band must be one of {BANDS}, got {band!r}")
    tasks = task_order({r.task for r in records})
    columns = sorted({r.column for r in records}, key=lambda c: c.sort_key)
    colours = _colours(columns)
    ncols = len(tasks) if len(tasks) <= 3 else min(4, math.ceil(math.sqrt(len(tasks))))
    task_rows = math.ceil(len(tasks) / ncols)
    nrows = task_rows * len(metrics)
    width = max(6.4, 4.2 * ncols)
    # a legend entry is its marker plus ~0.075 in per character at 10 pt: long labels, fewer per row
    longest = max([len(c.label) for c in columns] + [len("random (prefill)")])
    per_row = max(1, min(len(columns) + 1, int(width / (0.8 + 0.075 * longest))))
    legend_inches = 0.3 * math.ceil((len(columns) + 1) / per_row) + 0.2
    fig = Figure(figsize=(width, 3.1 * nrows + 0.5 + legend_inches), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    steps_axis = FuncFormatter(lambda x, _: format_steps(int(x)) if x >= 0 else "")
    handles: dict[str, object] = {}
    panels = [(m, index, task) for m, metric in enumerate(metrics) for index, task in enumerate(tasks)]
    for m, index, task in panels:
        metric = metrics[m]
        ax = axes[m * task_rows + index // ncols][index % ncols]
        task_runs = [r for r in records if r.task == task]
        for column in columns:
            runs = [r for r in task_runs if r.column == column]
            if not runs:
                continue
            steps, mean, low, high = mean_curve(runs, band, metric)
            if not steps:
                continue
            colour = colours[column]
            (line,) = ax.plot(steps, mean, color=colour, lw=1.8, marker="o" if len(steps) < 8 else None,
                              ms=3.5, label=column.label)
            if len(runs) > 1:
                ax.fill_between(steps, low, high, color=colour, alpha=0.2, lw=0)
            handles.setdefault(column.label, line)
        chance = random_score(task_runs) if metric in RETURN_METRICS else None
        if chance is not None:
            handles.setdefault("random (prefill)", ax.axhline(chance, color="0.45", ls="--", lw=1.2,
                                                              label="random (prefill)"))
        seeds = len({(r.column, r.seed) for r in task_runs})
        ax.set_title(f"{task}  ({seeds} run{'s' * (seeds != 1)})", fontsize=11)
        ax.xaxis.set_major_formatter(steps_axis)
        ax.tick_params(labelsize=9)
        ax.grid(alpha=0.3)
        ax.set_xlabel("env steps", fontsize=9)
        if index % ncols == 0:
            ax.set_ylabel("eval return" if metric == EVAL_RETURN else metric, fontsize=10)
    for m in range(len(metrics)):
        for index in range(len(tasks), task_rows * ncols):
            axes[m * task_rows + index // ncols][index % ncols].set_visible(False)
    title = "Evaluation return" if list(metrics) == [EVAL_RETURN] else ", ".join(metrics)
    # ~11 characters per inch at 12 pt: a long title wraps rather than running off a narrow figure
    fig.suptitle(textwrap.fill(f"{title} ({_BAND_TEXT[band]})", width=int(11 * width)), fontsize=12)
    fig.legend(list(handles.values()), list(handles), loc="outside lower center",
               ncols=min(per_row, len(handles)), fontsize=10, frameon=False)
    return fig


def _colours(columns: Sequence[Column]) -> dict[Column, str]:
    """Each method's own column a fixed colour by its place in the objective registry (Dreaming
    blue, Dreamer orange, Dreamer w/ J_NCE green, a method registered after them the next), so
    figures compare; the variants take the rest of tab10 in column order."""
    fixed = ["tab:blue", "tab:orange", "tab:green"]
    rest = ["tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray"]
    by_rank = fixed + rest
    colours, variants = {}, 0
    for column in columns:
        if column.variant:
            colours[column] = rest[variants % len(rest)]
            variants += 1
        else:
            colours[column] = by_rank[column.method_rank % len(by_rank)]
    return colours


def save_figure(fig, path: Path, dpi: int = 110) -> None:
    """Write the figure atomically; the format follows the suffix (png, pdf, svg)."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in FORMATS:
        raise UserError(f"--out {path}: unknown image format {path.suffix!r}; use .png, .pdf or .svg")
    if not path.parent.resolve().is_dir():
        raise UserError(f"Folder of --out does not exist: {path.parent}")
    fileio.atomic_write(path, lambda f: fig.savefig(f, format=fmt, dpi=dpi))
