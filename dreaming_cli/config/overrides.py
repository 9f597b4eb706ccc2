"""`--set` overrides and presets onto the schema, with every value type-checked, and `validate`,
the checks a config must pass before anything runs."""
from __future__ import annotations

import dataclasses
import difflib
import math
import typing
from typing import Any

from dreaming_cli import methods as objectives
from dreaming_cli.config.schema import (
    AUGMENTS, CONTRAST_DYNAMICS, EVAL_ACTIONS, IMAGE_SIZE, MAX_ENVS, MAX_SEED, RETIRED, UPDATE_ORDERS,
    Config, _field_names, all_keys,
)
from dreaming_cli.errors import ConfigError
from dreaming_cli.presets import PRESETS


def _section(cfg: Config, dotted: str) -> tuple[Any, str]:
    parts = dotted.split(".")
    obj: Any = cfg
    for name in parts[:-1]:
        if not dataclasses.is_dataclass(obj) or name not in _field_names(obj):
            raise _unknown_key(dotted)
        obj = getattr(obj, name)
    leaf = parts[-1]
    if not dataclasses.is_dataclass(obj) or leaf not in _field_names(obj) or dataclasses.is_dataclass(
        getattr(obj, leaf)
    ):
        raise _unknown_key(dotted)
    return obj, leaf


def _unknown_key(dotted: str) -> ConfigError:
    if dotted in RETIRED:
        return ConfigError(f"Config key '{dotted}' was retired ({RETIRED[dotted][1]}); "
                           "every key: `dreaming config show`")
    keys = all_keys()
    close = difflib.get_close_matches(dotted, keys, n=3, cutoff=0.75)
    hint = f" Did you mean: {', '.join(close)}?" if close else ""
    return ConfigError(f"Unknown config key '{dotted}'.{hint} Every key: `dreaming config show`")


def _coerce(key: str, kind: type, value: Any) -> Any:
    """Converts a `--set` string (or a JSON value) to the field's declared type, strictly."""
    if isinstance(value, str):
        text = value.strip()
        if kind is bool:
            if text.lower() in ("true", "1", "yes", "on"):
                return True
            if text.lower() in ("false", "0", "no", "off"):
                return False
            raise ConfigError(f"Config key '{key}' expects true/false, got '{value}'")
        try:
            return kind(text.replace("_", "")) if kind in (int, float) else kind(text)
        except ValueError:
            raise ConfigError(f"Config key '{key}' expects {kind.__name__}, got '{value}'") from None
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ConfigError(f"Config key '{key}' expects {kind.__name__}, got {value!r}")
    return value


def set_value(cfg: Config, key: str, value: Any) -> None:
    obj, leaf = _section(cfg, key)
    kind = typing.get_type_hints(type(obj))[leaf]
    setattr(obj, leaf, _coerce(key, kind, value))


def parse_overrides(items: typing.Iterable[str]) -> dict[str, str]:
    overrides = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set expects key=value, got '{item}'")
        overrides[key.strip()] = value
    return overrides


def build_config(
    preset: str = "paper", overrides: dict[str, Any] | None = None, **top: Any
) -> Config:
    """Defaults, then the preset's values, then `top` (task, seed, ...), then `overrides`."""
    if preset not in PRESETS:
        raise ConfigError(f"Unknown preset '{preset}'. Presets: {', '.join(PRESETS)}")
    cfg = Config()
    for key, value in PRESETS[preset].items():
        set_value(cfg, key, value)
    for key, value in top.items():
        if value is not None:
            set_value(cfg, key, value)
    for key, value in (overrides or {}).items():
        set_value(cfg, key, value)
    validate(cfg)
    return cfg


DEVICE_HINT = "Unknown device '{}'. Use cpu, cuda, cuda:N or auto"


def is_device_name(name: str) -> bool:
    """`auto`, `cpu`, `cuda` or `cuda:N`: what --device and `device` take."""
    return name in ("auto", "cpu", "cuda") or (name.startswith("cuda:") and name[5:].isdigit())


def check_device_name(name: str) -> None:
    """--device is `auto`, `cpu`, `cuda` or `cuda:N` (a one-line ConfigError otherwise)."""
    if not is_device_name(name):
        raise ConfigError(DEVICE_HINT.format(name))


def validate(cfg: Config) -> None:
    obj, b, o = cfg.objective, cfg.behavior, cfg.optim
    floats = {f"{section.name}.{f.name}": getattr(getattr(cfg, section.name), f.name)
              for section in dataclasses.fields(cfg) if dataclasses.is_dataclass(getattr(cfg, section.name))
              for f in dataclasses.fields(getattr(cfg, section.name)) if f.type in (float, "float")}
    checks = [(math.isfinite(value), f"{name} must be a finite number, got {value}") for name, value in floats.items()]
    checks += [
        (obj.method in objectives.names(),
         f"Unknown method '{obj.method}'. Methods: {', '.join(objectives.names())}"),
        (obj.augment in AUGMENTS, f"Unknown augment '{obj.augment}'. Choices: {', '.join(AUGMENTS)}"),
        (
            obj.contrast_dynamics in CONTRAST_DYNAMICS,
            f"Unknown contrast dynamics '{obj.contrast_dynamics}'. Choices: linear, shared",
        ),
        (obj.overshoot >= 0, "objective.overshoot must be ≥ 0"),
        (cfg.optim.update_order in UPDATE_ORDERS,
         f"Unknown optim.update_order '{cfg.optim.update_order}'. Choices: {', '.join(UPDATE_ORDERS)}"),
        (cfg.train.eval_action in EVAL_ACTIONS,
         f"Unknown train.eval_action '{cfg.train.eval_action}'. Choices: {', '.join(EVAL_ACTIONS)}"),
        (obj.probe_every > 0, "objective.probe_every must be positive"),
        (0 <= cfg.seed <= MAX_SEED, f"seed must be in [0, {MAX_SEED}], got {cfg.seed}"),
        (cfg.train.steps > 0, f"train.steps must be positive, got {cfg.train.steps}"),
        (cfg.train.batch_size > 0, "train.batch_size must be positive"),
        (obj.kl_shift in (0, 1), "objective.kl_shift must be 0 (docs/method.md §8.5) or 1 (the paper's indexing)"),
        (cfg.train.seq_len > obj.overshoot + obj.kl_shift,
         "train.seq_len must exceed objective.overshoot + objective.kl_shift"),
        (cfg.train.train_every > 0, "train.train_every must be positive"),
        (cfg.train.eval_every > 0, "train.eval_every must be positive"),
        (cfg.train.checkpoint_every > 0, "train.checkpoint_every must be positive"),
        (cfg.train.train_steps > 0, "train.train_steps must be positive"),
        (min(cfg.train.eval_episodes, cfg.train.final_eval_episodes) > 0,
         "train.eval_episodes and train.final_eval_episodes must be positive"),
        (min(cfg.train.prefill, cfg.train.pretrain, cfg.train.actor_warmup,
             cfg.train.keep_checkpoints) >= 0,
         "train.prefill, pretrain, actor_warmup and keep_checkpoints must be ≥ 0"),
        (1 <= cfg.train.envs <= MAX_ENVS, f"train.envs must be in [1, {MAX_ENVS}], got {cfg.train.envs}"),
        (0 <= cfg.objective.kl_balance < 1,
         f"objective.kl_balance must be 0 (off) or in (0, 1), got {cfg.objective.kl_balance}"),
        (cfg.env.action_repeat > 0, "env.action_repeat must be positive"),
        (cfg.env.time_limit > 0, "env.time_limit must be positive"),
        (cfg.model.image_size == IMAGE_SIZE,
         f"model.image_size must be {IMAGE_SIZE} (the conv stack of docs/method.md §2)"),
        (is_device_name(cfg.device), DEVICE_HINT.format(cfg.device)),
        (not (cfg.train.graph and cfg.train.compile),
         "train.graph and train.compile exclude each other: the graph replays the whole update, "
         "compiled steps included; pick one"),
    ]
    sizes = {f.name: getattr(cfg.model, f.name) for f in dataclasses.fields(cfg.model) if f.type in (int, "int")}
    checks += [(value > 0, f"model.{name} must be positive, got {value}") for name, value in sizes.items()]
    checks += [
        (min(cfg.model.min_std, cfg.model.actor_init_std, cfg.model.actor_min_std,
             cfg.model.actor_mean_scale) > 0,
         "model.min_std, actor_init_std, actor_min_std and actor_mean_scale must be positive"),
        (cfg.train.threads >= 0, f"train.threads must be ≥ 0 (0: torch's default), got {cfg.train.threads}"),
        (min(o.model_lr, o.actor_lr, o.value_lr, o.probe_lr) >= 0,
         "optim.model_lr, actor_lr, value_lr and probe_lr must be ≥ 0 (0 holds that part still)"),
        (min(o.eps, o.grad_clip) > 0, "optim.eps and grad_clip must be positive"),
        (b.horizon > 0, f"behavior.horizon must be positive, got {b.horizon}"),
        (0 < b.discount <= 1, f"behavior.discount must be in (0, 1], got {b.discount}"),
        (0 <= b.lambda_ <= 1, f"behavior.lambda_ must be in [0, 1], got {b.lambda_}"),
        (0 <= b.return_norm_decay < 1, f"behavior.return_norm_decay must be in [0, 1), got {b.return_norm_decay}"),
        (b.actor_entropy >= 0, f"behavior.actor_entropy must be ≥ 0 (0: off), got {b.actor_entropy}"),
        (cfg.train.expl_noise >= 0, f"train.expl_noise must be ≥ 0, got {cfg.train.expl_noise}"),
        (obj.crop_pad >= 0, f"objective.crop_pad must be ≥ 0, got {obj.crop_pad}"),
        (min(obj.free_nats, obj.kl_scale, obj.nce_scale, obj.image_scale, obj.reward_scale,
             obj.jitter_strength) >= 0,
         "objective.free_nats, kl_scale, nce_scale, image_scale, reward_scale and jitter_strength must be ≥ 0"),
    ]
    for ok, message in checks:
        if not ok:
            raise ConfigError(message)
