"""`dreaming plot RUNS...`: learning curves, one panel per task, one colour per method."""
from __future__ import annotations

from pathlib import Path

import click

from dreaming_cli.errors import UserError


@click.command()
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), default=Path("curves.png"), show_default=True,
              help="Image to write: .png, .pdf or .svg.")
@click.option("--band", type=click.Choice(["std", "minmax"]), default="std", show_default=True,
              help="Shaded band over seeds: ±1 std, or min–max.")
@click.option("--metric", "metrics", multiple=True, default=("eval/return",), show_default=True,
              help="A metrics.jsonl key to draw (repeatable: one row of panels each), e.g. train/return, "
                   "imagine/action_std.")
def plot(runs, out, band, metrics):
    """Evaluation return vs env steps of RUNS (run directories, or folders searched for them).

    Lines: mean over seeds; shaded: the --band over seeds; dashed grey: the random policy of the
    prefill episodes.
    """
    from dreaming_cli import fileio
    from dreaming_cli.analysis.plot import FORMATS, learning_curves, save_figure
    from dreaming_cli.analysis.runs import load_runs

    if out.suffix.lstrip(".").lower() not in FORMATS:
        raise UserError(f"--out {out}: unknown image format {out.suffix!r}; use .png, .pdf or .svg")
    fileio.check_output_file(out, "--out")

    records, notes = load_runs(runs)
    for note in notes:
        click.echo(f"note: {note}", err=True)
    from dreaming_cli.analysis.plot import run_curve

    for metric in metrics:
        if not any(run_curve(r, metric) for r in records):
            raise UserError(f"--metric {metric}: no run logged it (keys are those of metrics.jsonl, "
                            "e.g. eval/return, train/return, imagine/action_std)")
    fig = learning_curves(records, band=band, metrics=metrics)
    save_figure(fig, out)
    panels = sum(ax.get_visible() for ax in fig.axes)
    click.echo(f"wrote {out} ({panels} panel{'s' * (panels != 1)}, {len(records)} runs)", err=True)
