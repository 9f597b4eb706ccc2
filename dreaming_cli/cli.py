"""The `dreaming` command: one click group, one module per subcommand under `commands/`."""
from __future__ import annotations

import contextlib
import sys
import traceback
from collections.abc import Iterator
from typing import NoReturn

import click
from click.exceptions import NoArgsIsHelpError

from dreaming_cli.errors import UserError


class _Group(click.Group):
    """Every error the user caused is one line on stderr and exit code 2: a `UserError` from a
    command (its traceback too with --debug), an OSError no command turned into one (a file
    or folder it could not read or write), and click's own usage errors (an unknown option or
    command, a bad value, a missing argument), which click would print as a usage block."""

    def main(self, *args, prog_name: str | None = None, **kwargs):
        # `python -m dreaming_cli` too: the messages name the command users type
        return super().main(*args, prog_name=prog_name or "dreaming", **kwargs)

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        with _one_line_usage_errors():
            return super().parse_args(ctx, args)

    def invoke(self, ctx: click.Context):
        try:
            with _one_line_usage_errors():  # a subcommand parses its options in here
                return super().invoke(ctx)
        except UserError as exc:
            if ctx.obj and ctx.obj.get("debug"):
                traceback.print_exc()
            _fail(str(exc))
        except OSError as exc:  # a file or folder of the user's that a command could not use
            if ctx.obj and ctx.obj.get("debug"):
                traceback.print_exc()
            where = f": {exc.filename}" if exc.filename else ""
            _fail(f"{exc.strerror or exc}{where}")


def _fail(message: str) -> NoReturn:
    click.echo("Error: " + " ".join(message.split()), err=True)
    sys.exit(2)


@contextlib.contextmanager
def _one_line_usage_errors() -> Iterator[None]:
    try:
        yield
    except NoArgsIsHelpError:  # `dreaming` alone prints its help, as click does
        raise
    except click.UsageError as exc:
        hint = f" See '{exc.ctx.command_path} --help'." if exc.ctx is not None else ""
        _fail(exc.format_message() + hint)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show full tracebacks for errors.")
@click.option("--tasks-from", "task_files", multiple=True, metavar="FILE.py",
              help="A task of your own (docs/tasks.md): train, evaluate, render and list it like a "
                   "built-in one. Repeatable; adds to $DREAMING_TASKS for the runs it starts.")
@click.pass_context
def main(ctx: click.Context, debug: bool, task_files: tuple[str, ...]) -> None:
    """Dreaming: model-based RL from pixels without reconstruction (Okada & Taniguchi, 2021)."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    if task_files:
        from dreaming_cli.envs import user_tasks

        try:
            user_tasks.add_sources(list(task_files))
        except UserError as exc:
            _fail(str(exc))


def _register() -> None:
    from dreaming_cli.commands import config, evaluate, tasks, train, video
    from dreaming_cli.commands import plot, report, sweep

    main.add_command(tasks.tasks)
    main.add_command(train.train)
    main.add_command(config.config)
    main.add_command(evaluate.eval_command)
    main.add_command(video.video)
    main.add_command(report.report)
    main.add_command(plot.plot)
    main.add_command(sweep.sweep)


_register()
