"""`make_env`: a task name -> the pixel pipeline the agent trains and is evaluated on.

A command that renders calls `gl.select_gl_backend()` first, for its clear error where no GL
works; `make_env` itself chooses a backend (`gl.ensure_gl_selected`) before importing dm_control.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any

import dm_env
import numpy as np

from dreaming_cli.envs import gl, registry, user_tasks
from dreaming_cli.envs.wrappers import (
    ActionRepeat,
    CheckActions,
    FloatRewards,
    NormalizeActions,
    Pixels,
    TimeLimit,
    positive_int,
)


def make_env(
    name: str,
    *,
    seed: int,
    action_repeat: int = registry.ACTION_REPEAT,
    image_size: int = registry.IMAGE_SIZE,
    time_limit: int = registry.TIME_LIMIT,
    fast_render: bool = False,
    include_state: bool = False,
    task_kwargs: dict[str, Any] | None = None,
) -> dm_env.Environment:
    """The task `name` behind the wrapper stack of `wrappers.py`: a dm_env-conformant env.

    seed: the task's random state (initial states, goals); same seed, same episodes.
    image_size: side of the square image, 64 for the agent, 72 when the agent random-crops.
    time_limit: env steps per episode (not agent steps). DMC tasks are loaded without their own
        limit so this one governs; custom tasks end at their own 1000 steps at the latest.
    fast_render: no shadows or reflections; changes the images, so never for reported runs.
    include_state: also put the task's flat state vector in the observation, as "state".
    task_kwargs: extra keyword arguments of the task (e.g. robot="menagerie" for ur5-reach).

    Nonsense arguments raise ValueError (or TypeError) before anything is built; a bad action
    raises `wrappers.InvalidActionError` and leaves the env as it was.
    """
    if task_kwargs is not None and not isinstance(task_kwargs, dict):
        raise TypeError(f"task_kwargs must be a dict, got {task_kwargs!r}")
    positive_int("action repeat", action_repeat)
    positive_int("time limit (env steps)", time_limit)
    positive_int("image size", image_size)
    info = _resolve(name)
    env = _load(info, _seed(seed), time_limit, dict(task_kwargs or {}))
    env = TimeLimit(env, time_limit)
    env = ActionRepeat(env, action_repeat)
    env = Pixels(
        env, info.cameras, image_size, fast_render=fast_render, include_state=include_state
    )
    return CheckActions(FloatRewards(NormalizeActions(env)), info.name)


def robot_model(env: dm_env.Environment) -> str | None:
    """The arm model a UR5 task was built with (`env.robot`), None for the other tasks."""
    task = getattr(env, "task", None)
    return getattr(task, "robot_model", None)


def load_task(name: str, *, seed: int) -> dm_env.Environment:
    """The bare task, for scripted policies and scores: its own action bounds, its true state
    as the observation, nothing rendered, no action repeat; episodes of 1000 env steps (a DMC
    task under `TimeLimit`, since lqr has no limit of its own)."""
    info = _resolve(name)
    env = _load(info, _seed(seed), registry.TIME_LIMIT, {})
    return TimeLimit(env, registry.TIME_LIMIT) if info.suite == "dmc" else env


def _resolve(name: Any) -> registry.TaskInfo:
    if not isinstance(name, str):
        raise TypeError(f"task name must be a string, got {name!r}")
    return registry.resolve(name)


def _seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
        raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")
    return int(seed)


def _load(info: registry.TaskInfo, seed: int, time_limit: int, kwargs: dict[str, Any]):
    for key, argument in (("random", "seed"), ("time_limit", "time_limit")):
        if key in kwargs:
            raise ValueError(f"pass task_kwargs[{key!r}] as make_env({argument}=...)")
    if info.suite in ("custom", "user"):
        if time_limit > info.time_limit:
            raise ValueError(
                f"{info.name} ends its episodes after {info.time_limit} env steps; "
                f"a time limit of {time_limit} cannot be reached"
            )
        module = user_tasks.module_for(info.name) if info.suite == "user" else importlib.import_module(info.module)
        return module.make(random=seed, **kwargs)
    gl.ensure_gl_selected()
    from dm_control import suite  # imports dm_control's renderer: deferred until now

    return suite.load(
        info.domain,
        info.task,
        task_kwargs={"random": seed, "time_limit": float("inf"), **kwargs},
        environment_kwargs={"flat_observation": False},
    )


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
