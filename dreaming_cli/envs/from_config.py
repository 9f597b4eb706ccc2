"""The env a run's config describes: `make_env` with the config's values, filled here once."""
from __future__ import annotations

import importlib
import inspect

import dm_env

from dreaming_cli.config import Config, EnvConfig
from dreaming_cli.envs import registry
from dreaming_cli.envs.factory import make_env


def env_from_config(cfg: Config, *, seed: int) -> dm_env.Environment:
    info = registry.resolve(cfg.task)
    return make_env(
        info.name, seed=seed, action_repeat=cfg.env.action_repeat, image_size=cfg.render_size,
        time_limit=cfg.env.time_limit, fast_render=cfg.env.fast_render,
        task_kwargs=task_options(info, cfg.env))


def task_options(info: registry.TaskInfo, env: EnvConfig) -> dict:
    """The config's task options that this task's `make` takes: `env.robot` for the tasks with a
    UR5 arm; nothing for DMC tasks."""
    if info.suite != "custom":
        return {}
    accepted = inspect.signature(importlib.import_module(info.module).make).parameters
    return {"robot": env.robot} if "robot" in accepted else {}
