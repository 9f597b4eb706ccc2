"""`dreaming config show`: every config key with its value and doc line, under a preset and --set."""
from __future__ import annotations

import json

import click

from dreaming_cli.config import build_config, describe_fields, parse_overrides
from dreaming_cli.presets import PRESETS


@click.group("config")
def config() -> None:
    """The configuration `dreaming train` runs with: every key, its value, what it means."""


@config.command("show")
@click.option("--preset", type=click.Choice(list(PRESETS)), default="paper", show_default=True,
              help="Named config preset, as for `dreaming train`.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a config value, as for `dreaming train`. Repeatable.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list (for scripts).")
def show(preset: str, overrides: tuple[str, ...], as_json: bool) -> None:
    """Every config key, its value under PRESET and --set, and its doc line.

    One line per key, spelled as `--set` takes it, so `dreaming config show | grep warmup`
    finds `train.actor_warmup`. A value that differs from the defaults (the `paper` preset)
    ends its line with the default in brackets.
    """
    cfg = build_config(preset, parse_overrides(overrides))
    defaults = {key: value for key, value, _ in describe_fields()}
    rows = describe_fields(cfg)
    if as_json:
        records = [{"key": key, "value": value, "default": defaults[key], "doc": doc}
                   for key, value, doc in rows]
        click.echo(json.dumps(records, indent=2))
        return
    settings = [f"{key} = {json.dumps(value)}" for key, value, _ in rows]
    width = max(map(len, settings))
    click.echo(f"# preset {preset}" + "".join(f" --set {item}" for item in overrides))
    for setting, (key, value, doc) in zip(settings, rows):
        changed = f" [default {json.dumps(defaults[key])}]" if value != defaults[key] else ""
        click.echo(f"{setting:<{width}}  # {doc}{changed}")
