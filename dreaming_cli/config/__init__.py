"""Typed configuration: dataclasses with a doc line per field, presets applied, `--set` overrides.

The `paper` preset is the defaults of docs/method.md (the dataclass defaults). Other presets
(dreaming_cli/presets.py) change only the fields they name. A run's merged config is saved in its
run directory as `config.json`. One concern a module: `schema` (the dataclasses and their
choices), `overrides` (presets, `--set`, validation), `migration` (old configs).
"""
from dreaming_cli.config.migration import drop_retired, from_dict
from dreaming_cli.config.overrides import (
    DEVICE_HINT, build_config, check_device_name, is_device_name, parse_overrides, set_value, validate,
)
from dreaming_cli.config.schema import (
    ABSENT_MEANS, ACTION_REPEAT, AUGMENTS, CONTRAST_DYNAMICS, EVAL_ACTIONS, IMAGE_SIZE, MAX_ENVS,
    MAX_SEED, RETIRED, TIME_LIMIT, UPDATE_ORDERS, BehaviorConfig, Config, EnvConfig, ModelConfig,
    ObjectiveConfig, OptimConfig, TrainConfig, all_keys, describe_fields, flatten, to_dict,
)

__all__ = [
    "ABSENT_MEANS", "ACTION_REPEAT", "AUGMENTS", "CONTRAST_DYNAMICS", "DEVICE_HINT", "EVAL_ACTIONS",
    "IMAGE_SIZE", "MAX_ENVS", "MAX_SEED", "RETIRED", "TIME_LIMIT", "UPDATE_ORDERS", "BehaviorConfig",
    "Config", "EnvConfig", "ModelConfig", "ObjectiveConfig", "OptimConfig", "TrainConfig", "all_keys",
    "build_config", "check_device_name", "describe_fields", "drop_retired", "flatten", "from_dict",
    "is_device_name", "parse_overrides", "set_value", "to_dict", "validate",
]
