"""`dreaming report RUNS...`: the paper's results table (Table I) from run directories."""
from __future__ import annotations

from pathlib import Path

import click

from dreaming_cli.errors import UserError


class EpisodesType(click.ParamType):
    """A count of episodes (1 or more), or 'final' (None): each run's final evaluation."""

    name = "N|final"

    def convert(self, value, param, ctx):
        if value is None or value == "final":
            return None
        try:
            count = int(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is neither a number of episodes nor 'final'", param, ctx)
        if count < 1:
            self.fail(f"must be at least 1, got {count}", param, ctx)
        return count


EPISODES = EpisodesType()


@click.command()
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--step", type=int, default=None,
              help="Take each run's evaluations at or before this env step (default: each run's final step).")
@click.option("--format", "fmt", type=click.Choice(["md", "csv", "latex"]), default="md", show_default=True,
              help="Markdown, CSV (one line per cell, unrounded) or a LaTeX tabular.")
@click.option("--episodes", type=EPISODES, default="10", show_default=True,
              help="Evaluation episodes per run: the last N, counting back through the evaluations; "
                   "'final': every episode of each run's final (newest) evaluation, however many.")
@click.option("--decimals", type=int, default=0, show_default=True, help="Decimals of mean and std (md, latex).")
@click.option("--out", type=click.Path(path_type=Path), default=None, help="Write the table to FILE instead of stdout.")
@click.option("--compare", is_flag=True,
              help="After the table, every column against the first (Dreaming) per task: difference, "
                   "bootstrap interval over seeds, Welch's t (md only).")
@click.option("--verdict", "verdict_on", type=click.Choice(["p", "holm"]), default="p", show_default=True,
              help="With --compare: the verdict reads each comparison's own p, or its p adjusted "
                   "for all the table's comparisons (Holm), as a pre-registered family does.")
@click.option("--paper", is_flag=True,
              help="Under each task, the paper's scores for the same methods and ablations (Tables I-IV; "
                   "csv: four more fields per line).")
def report(runs, step, fmt, episodes, decimals, out, compare, verdict_on, paper):
    """Tasks × methods table of RUNS (run directories, or folders searched for them).

    Each cell: mean ± std over seeds × the last --episodes evaluation episodes, with
    (seeds×episodes); the best mean of a task in bold; a missing cell as "—".
    """
    if step is not None and step < 0:
        raise UserError(f"--step must be ≥ 0, got {step}")
    if not 0 <= decimals <= 6:
        raise UserError(f"--decimals must be between 0 and 6, got {decimals}")
    if compare and fmt != "md":
        raise UserError("--compare writes Markdown: use it with --format md")
    from dreaming_cli import fileio

    if out is not None:
        fileio.check_output_file(out, "--out")
    from dreaming_cli.analysis import table as tables
    from dreaming_cli.analysis.runs import load_runs

    records, notes = load_runs(runs)
    table = tables.build_table(records, step=step, episodes=episodes)
    table.notes[:0] = notes
    text = tables.render(table, fmt, decimals, paper)
    if compare:
        from dreaming_cli.analysis import compare as comparing

        text += "\n" + comparing.to_markdown(comparing.compare(table, verdict_on=verdict_on), decimals)
    if fmt == "csv":  # the document stays machine-readable; md and LaTeX carry their notes
        for note in table.notes:
            click.echo(f"note: {note}", err=True)
    if out is None:
        click.echo(text, nl=False)
    else:
        fileio.atomic_write(out, lambda f: f.write(text.encode()))
        click.echo(f"wrote {out} ({len(table.tasks)} tasks × {len(table.columns)} columns)", err=True)
