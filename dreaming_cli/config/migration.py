"""Old configs (a run's config.json, a checkpoint's) read as the behaviour they had: keys added
since read as `ABSENT_MEANS` says, retired keys (`RETIRED`) are dropped at today's behaviour and
refused at another."""
from __future__ import annotations

import dataclasses
import json
from typing import Any

from dreaming_cli.config.overrides import _unknown_key, set_value, validate
from dreaming_cli.config.schema import ABSENT_MEANS, RETIRED, Config, flatten
from dreaming_cli.errors import ConfigError


def drop_retired(flat: dict[str, Any]) -> dict[str, Any]:
    """A flattened saved config without its retired keys (`RETIRED`); ConfigError where one asks
    for a behaviour this code no longer has."""
    for key, (value, what) in RETIRED.items():
        if key in flat and flat[key] != value:
            raise ConfigError(f"{key}={json.dumps(flat[key])} ({what}) was retired; a run made with "
                              "it resumes only with the code that made it (its commit)")
    return {k: v for k, v in flat.items() if k not in RETIRED}


def from_dict(data: dict[str, Any]) -> Config:
    """Rebuilds a Config from `to_dict` output (a checkpoint's or a run's config.json)."""
    cfg = Config()

    def fill(obj: Any, values: dict[str, Any], prefix: str) -> None:
        for key, value in values.items():
            if isinstance(value, dict):
                if not dataclasses.is_dataclass(getattr(obj, str(key), None)):
                    raise _unknown_key(f"{prefix}{key}")
                fill(getattr(obj, key), value, f"{prefix}{key}.")
            elif prefix + key not in RETIRED:
                set_value(cfg, prefix + key, value)

    if not isinstance(data, dict):
        raise ConfigError(f"A config is a mapping of sections and keys, not a {type(data).__name__}")

    saved = drop_retired(flatten(data))
    for key, value in ABSENT_MEANS.items():
        if key not in saved:
            set_value(cfg, key, value)
    fill(cfg, data, "")
    validate(cfg)
    return cfg
