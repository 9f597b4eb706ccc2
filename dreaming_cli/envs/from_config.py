"""The env a run's config describes: `make_env` with the config's values, filled here once.

`env_factory(cfg)` is those values as a picklable callable, seed -> env, so that a worker
process (`envs/parallel.py`, `train.envs` > 1) can build the same env as the training process.
"""
from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass, field
from typing import Any

import dm_env

from dreaming_cli.config import Config, EnvConfig
from dreaming_cli.envs import registry
from dreaming_cli.envs.factory import make_env


@dataclass(frozen=True)
class EnvFactory:
    """seed -> `make_env(task, seed=seed, ...)` with these arguments; plain values, so it pickles."""

    task: str
    """The task's registry name."""
    action_repeat: int
    """Env steps per agent action."""
    image_size: int
    """Side of the rendered square image."""
    time_limit: int
    """Env steps per episode."""
    fast_render: bool
    """No shadows or reflections."""
    task_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra keyword arguments of the task's `make` (`robot` for the UR5 tasks)."""

    def __call__(self, seed: int) -> dm_env.Environment:
        return make_env(
            self.task, seed=seed, action_repeat=self.action_repeat, image_size=self.image_size,
            time_limit=self.time_limit, fast_render=self.fast_render,
            task_kwargs=dict(self.task_kwargs))


def env_factory(cfg: Config) -> EnvFactory:
    info = registry.resolve(cfg.task)
    return EnvFactory(
        info.name, action_repeat=cfg.env.action_repeat, image_size=cfg.render_size,
        time_limit=cfg.env.time_limit, fast_render=cfg.env.fast_render,
        task_kwargs=task_options(info, cfg.env))


def env_from_config(cfg: Config, *, seed: int) -> dm_env.Environment:
    return env_factory(cfg)(seed)


def task_options(info: registry.TaskInfo, env: EnvConfig) -> dict:
    """The config's task options that this task's `make` takes: `env.robot` for the tasks with a
    UR5 arm; nothing for DMC tasks."""
    if info.suite != "custom":
        return {}
    accepted = inspect.signature(importlib.import_module(info.module).make).parameters
    return {"robot": env.robot} if "robot" in accepted else {}
