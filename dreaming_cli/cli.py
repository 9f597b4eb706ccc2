"""The `dreaming` command: one click group, one module per subcommand under `commands/`."""
from __future__ import annotations

import sys
import traceback

import click

from dreaming_cli.errors import UserError


class _Group(click.Group):
    """Turns a `UserError` into one line on stderr and exit code 2 (traceback with --debug)."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except UserError as exc:
            if ctx.obj and ctx.obj.get("debug"):
                traceback.print_exc()
            click.echo(f"Error: {exc}", err=True)
            sys.exit(2)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show full tracebacks for errors.")
@click.pass_context
def main(ctx: click.Context, debug: bool) -> None:
    """Dreaming: model-based RL from pixels without reconstruction (Okada & Taniguchi, 2021)."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


def _register() -> None:
    from dreaming_cli.commands import evaluate, tasks, train, video

    main.add_command(tasks.tasks)
    main.add_command(train.train)
    main.add_command(evaluate.eval_command)
    main.add_command(video.video)


_register()
