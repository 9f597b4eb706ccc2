"""The paper's results table from run records: aggregation, then md, csv or LaTeX.

A cell is one task × one column: the last `episodes` evaluation episodes of every run (seed) at
(or nearest before) the asked step, pooled (`episodes` None: each run's newest evaluation, its
final one for a finished run, whatever its number of episodes); mean ± std (population std) over seeds × episodes,
as Table I reports 4 seeds × 10 consecutive episodes. A missing cell is shown as missing,
never as a zero; the best mean of a row is bold.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Callable, Sequence

from dreaming_cli import methods as objectives
from dreaming_cli.analysis import paper_scores
from dreaming_cli.analysis.runs import Column, Episodes, RunRecord
from dreaming_cli.envs.registry import paper_task_names

MISSING = "—"
FORMATS = ("md", "csv", "latex")


@dataclasses.dataclass(frozen=True)
class Cell:
    runs: tuple[Episodes, ...]

    @property
    def returns(self) -> list[float]:
        return [r for run in self.runs for r in run.returns]

    @property
    def mean(self) -> float:
        values = self.returns
        return sum(values) / len(values)

    @property
    def std(self) -> float:
        values, mean = self.returns, self.mean
        return math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))

    @property
    def seeds(self) -> int:
        return len(self.runs)

    @property
    def episodes(self) -> int:
        return len(self.returns)

    @property
    def count_text(self) -> str:
        """"4×10": seeds × episodes each; "3 seeds, 27 ep" where the seeds differ."""
        per_run = {len(run.returns) for run in self.runs}
        if len(per_run) == 1:
            return f"{self.seeds}×{per_run.pop()}"
        return f"{self.seeds} seeds, {self.episodes} ep"


@dataclasses.dataclass(frozen=True)
class Table:
    tasks: list[str]
    columns: list[Column]
    cells: dict[tuple[str, Column], Cell]
    notes: list[str]
    step: int | None
    episodes: int | None
    """None: each run's newest (final) evaluation, all its episodes."""

    def cell(self, task: str, column: Column) -> Cell | None:
        return self.cells.get((task, column))

    def best(self, task: str) -> set[Column]:
        """Columns holding the row's highest mean (none where the row has fewer than two cells)."""
        present = {c: cell.mean for c in self.columns if (cell := self.cell(task, c)) is not None}
        if len(present) < 2:
            return set()
        top = max(present.values())
        return {c for c, mean in present.items() if mean == top}

    def steps(self, task: str) -> tuple[int, int] | None:
        used = [run.step for c in self.columns if (cell := self.cell(task, c)) for run in cell.runs]
        return (min(used), max(used)) if used else None


def task_order(tasks: set[str]) -> list[str]:
    """The paper's Table I order for its tasks, then the others alphabetically."""
    known = [t for t in paper_task_names() if t in tasks]
    return known + sorted(tasks - set(known))


def build_table(records: Sequence[RunRecord], *, step: int | None = None, episodes: int | None = 10) -> Table:
    notes: list[str] = []
    picked: dict[tuple[str, Column], list[Episodes]] = {}
    for record in sorted(records, key=lambda r: (r.task, r.column.sort_key, r.seed, str(r.path))):
        key = (record.task, record.column)
        picked.setdefault(key, [])
        got = record.last_episodes(step, episodes)
        where = f"{record.path} ({record.label}, seed {record.seed})"
        if got is None:
            at = "yet" if step is None else f"at or before step {step}"
            notes.append(f"{where}: no evaluation {at}; left out")
            continue
        if step is not None and record.last_step < step:
            notes.append(f"{where}: has not reached step {step}; its evaluation at step {got.step} is used")
        elif step is None and not record.finished:
            target = record.target_steps
            notes.append(f"{where}: not finished ({record.last_step} of {target} steps); "
                         f"its evaluation at step {got.step} is used")
        picked[key].append(got)
    for (task, column), runs in picked.items():
        short = [len(run.returns) for run in runs if episodes is not None and len(run.returns) < episodes]
        if short:
            upto = "in all" if step is None else f"up to step {step}"
            notes.append(f"{task} / {column.label}: {len(short)} of {len(runs)} runs have fewer than {episodes} "
                         f"evaluation episodes {upto} ({', '.join(map(str, short))}); all of theirs are used")
    seeds: dict[tuple[str, Column], list[int]] = {}
    for record in records:
        seeds.setdefault((record.task, record.column), []).append(record.seed)
    for (task, column), values in seeds.items():
        repeated = sorted({s for s in values if values.count(s) > 1})
        if repeated:
            notes.append(f"{task} / {column.label}: several runs with seed {', '.join(map(str, repeated))}; each counts")
    notes += mixed_provenance_notes(records)
    cells = {key: Cell(tuple(runs)) for key, runs in picked.items() if runs}
    tasks = task_order({r.task for r in records})
    columns = sorted({r.column for r in records}, key=lambda c: c.sort_key)
    return Table(tasks, columns, cells, notes, step, episodes)


def mixed_provenance_notes(records: Sequence[RunRecord]) -> list[str]:
    """One line each where the table's runs ran more than one code commit, or more than one
    precision (a run that resumed at another is counted under each)."""
    notes = []
    for what, values in (("code commits", [r.commits for r in records]),
                         ("precisions", [r.precisions for r in records])):
        counts: dict[str, int] = {}
        for run_values in values:
            for value in run_values:
                counts[value] = counts.get(value, 0) + 1
        if len(counts) > 1:
            parts = "; ".join(f"{value}: {n} run{'s' if n != 1 else ''}" for value, n in sorted(counts.items()))
            notes.append(f"this table mixes {len(counts)} {what} ({parts})")
    return notes


# ---------------------------------------------------------------------------------- formatting
def format_steps(step: int) -> str:
    """500000 -> '500K', 1500 -> '1.5K', 2000000 -> '2M', 400 -> '400'."""
    for size, suffix in ((1_000_000, "M"), (1_000, "K")):
        if step >= size:
            return f"{step / size:.4g}{suffix}"
    return str(step)


def _steps_text(table: Table, task: str) -> str:
    span = table.steps(task)
    if span is None:
        return MISSING
    low, high = span
    return format_steps(high) if low == high else f"{format_steps(low)}–{format_steps(high)}"


PAPER_CAPTION = ("Rows marked \"paper\": the paper's Tables I–IV for the same method and ablation "
                 "(mean ± std over its seeds × 10 episodes; action repeat 2, its model sizes).")


def caption(table: Table, paper: bool = False) -> str:
    at = "each run's final step" if table.step is None else f"step {table.step} (or the nearest evaluation before it)"
    which = ("the episodes of the newest evaluation" if table.episodes is None
             else f"the last {table.episodes} evaluation episodes")
    text = (f"Mean ± std over seeds × {which} at {at}; "
            f"(seeds×episodes) behind each cell; best per task in bold; {MISSING}: no run.")
    return f"{text} {PAPER_CAPTION}" if paper else text


def paper_row(table: Table, task: str, missing: str,
              fmt: Callable[[paper_scores.PaperScore], str]) -> tuple[str, list[str]] | None:
    """The paper's steps and its scores under `task`'s columns, each `fmt(score)` or `missing`;
    None where the paper has none of them."""
    scores = [paper_scores.lookup(task, column) for column in table.columns]
    present = [s for s in scores if s is not None]
    if not present:
        return None
    return format_steps(max(s.steps for s in present)), [missing if s is None else fmt(s) for s in scores]


def to_markdown(table: Table, decimals: int = 0, paper: bool = False) -> str:
    header = ["Task", "Steps", *(c.label for c in table.columns)]
    lines = [caption(table, paper), "", _md_row(header), "|:--|--:|" + "--:|" * len(table.columns)]
    def fmt(cell, best: bool) -> str:
        mean = f"{cell.mean:.{decimals}f}"
        return f"{f'**{mean}**' if best else mean} ± {cell.std:.{decimals}f} ({cell.count_text})"

    for task in table.tasks:
        lines.append(_md_row([task, _steps_text(table, task), *_row_cells(table, task, MISSING, fmt)]))
        if paper and (row := paper_row(table, task, MISSING, lambda s: f"{s.mean:.0f} ± {s.std:.0f}")):
            paper_steps, cells = row
            lines.append(_md_row([f"{task} (paper)", paper_steps, *cells]))
    if table.notes:
        lines += ["", "Notes:", *(f"- {note}" for note in table.notes)]
    return "\n".join(lines) + "\n"


def _row_cells(table: Table, task: str, missing: str, fmt) -> list[str]:
    """One formatted cell per column of `task`: `fmt(cell, is_best)`, or `missing`."""
    best = table.best(task)
    cells = []
    for column in table.columns:
        cell = table.cell(task, column)
        cells.append(missing if cell is None else fmt(cell, column in best))
    return cells


def _md_row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


CSV_FIELDS = ("task", "column", "method", "variant", "mean", "std", "seeds", "episodes", "step", "best")
CSV_PAPER_FIELDS = ("paper_mean", "paper_std", "paper_steps", "paper_table")


def to_csv(table: Table, paper: bool = False) -> str:
    """One line per cell (missing cells too, with empty mean and std); numbers unrounded.
    With `paper`, the paper's score of the cell's method and ablation (empty where it has none)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_FIELDS + (CSV_PAPER_FIELDS if paper else ()))
    for task in table.tasks:
        best = table.best(task)
        for column in table.columns:
            cell = table.cell(task, column)
            fields = [task, column.label, column.method, column.variant_text]
            if cell is None:
                fields += ["", "", 0, 0, "", ""]
            else:
                step = max(run.step for run in cell.runs)
                fields += [repr(cell.mean), repr(cell.std), cell.seeds, cell.episodes, step, int(column in best)]
            if paper:
                score = paper_scores.lookup(task, column)
                fields += ["", "", "", ""] if score is None else [score.mean, score.std, score.steps, score.table]
            writer.writerow(fields)
    return out.getvalue()


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                  "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text)


def _latex_label(column: Column) -> str:
    name = objectives.get(column.method).latex_label
    return f"{name} ({latex_escape(column.variant_text)})" if column.variant else name


def _latex_paper_score(score: paper_scores.PaperScore) -> str:
    return f"\\textit{{{score.mean:.0f}}} $\\pm$ {{\\scriptsize {score.std:.0f}}}"


def to_latex(table: Table, decimals: int = 0, paper: bool = False) -> str:
    """A booktabs tabular in the paper's style: \\textbf{mean} $\\pm$ {\\scriptsize std}."""
    lines = ["% Requires \\usepackage{booktabs}. " + caption(table, paper),
             "\\begin{tabular}{lr" + "c" * len(table.columns) + "}", "  \\toprule",
             "  " + " & ".join(["Task", "Steps", *map(_latex_label, table.columns)]) + " \\\\",
             "  \\midrule"]
    def fmt(cell, best: bool) -> str:
        mean = f"{cell.mean:.{decimals}f}"
        mean = f"\\textbf{{{mean}}}" if best else mean
        count = cell.count_text.replace("×", "$\\times$")
        return f"{mean} $\\pm$ {{\\scriptsize {cell.std:.{decimals}f}}} {{\\tiny ({count})}}"

    for task in table.tasks:
        cells = _row_cells(table, task, "---", fmt)
        steps = _steps_text(table, task).replace("–", "--").replace(MISSING, "---")
        lines.append("  " + " & ".join([latex_escape(task), steps, *cells]) + " \\\\")
        if paper and (row := paper_row(table, task, "---", _latex_paper_score)):
            paper_steps, cells = row
            lines.append("  " + " & ".join(["\\quad\\textit{paper}", paper_steps, *cells]) + " \\\\")
    lines += ["  \\bottomrule", "\\end{tabular}"]
    lines += [f"% Note: {note}" for note in table.notes]
    return "\n".join(lines) + "\n"


def render(table: Table, fmt: str, decimals: int = 0, paper: bool = False) -> str:
    if fmt == "md":
        return to_markdown(table, decimals, paper)
    if fmt == "csv":
        return to_csv(table, paper)
    if fmt == "latex":
        return to_latex(table, decimals, paper)
    raise ValueError(f"unknown format {fmt!r}; formats: {', '.join(FORMATS)}")
