"""Click subcommands, one module each."""
import click

from dreaming_cli.config import MAX_SEED

SEED = click.IntRange(0, MAX_SEED)
"""Every `--seed`: a negative or huge one is a usage error, not numpy's traceback."""
