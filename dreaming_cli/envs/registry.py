"""Task names -> `TaskInfo`: the paper's 15 tasks, every other DMC `domain-task`, and lookup.

Names: a DMC task is `domain-task` with the task's underscores hyphenated (`finger-turn-easy` for
`('finger', 'turn_easy')`); the spelling with underscores and a domain with hyphens resolve too
(`finger-turn_easy`, `point-mass-easy`), and so does `ball_in_cup-catch` for the paper's
`cup-catch`.

Nothing here imports dm_control or mujoco at module import (importing them selects the GL
backend, see `gl.py`): the paper's DMC tasks are static data, `dm_control.suite` is imported only
to enumerate or resolve the other DMC tasks, and the custom tasks only when asked for, each time
after `gl.ensure_gl_selected()`.
"""
from __future__ import annotations

import dataclasses
import difflib
import functools
import importlib
import importlib.metadata
from typing import Literal

from dreaming_cli.config import ACTION_REPEAT, IMAGE_SIZE, TIME_LIMIT  # noqa: F401 - the tasks' defaults
from dreaming_cli.envs import gl, user_tasks
from dreaming_cli.errors import UnknownTaskError



@dataclasses.dataclass(frozen=True)
class TaskInfo:
    """What the env factory and `dreaming tasks list` need to know about one task."""

    name: str
    suite: Literal["dmc", "custom", "user"]
    """dmc: dm_control's suite; custom: this project's MJCF tasks; user: a task of the user's
    own (`user_tasks`)."""
    cameras: tuple[int | str, ...]
    """Camera ids (DMC) or names (custom); several are averaged into the one agent image."""
    action_dim: int
    description: str
    version: str
    domain: str | None = None
    """DMC domain, e.g. 'ball_in_cup'; None for custom tasks."""
    task: str | None = None
    """DMC task, e.g. 'turn_easy'; None for custom tasks."""
    module: str | None = None
    """Import path of a custom or user task's module (it has `make(random=None, **kwargs)`)."""
    time_limit: int = TIME_LIMIT
    """Env steps per episode."""
    action_repeat: int = ACTION_REPEAT


# DMC action sizes, by domain or by (domain, task) where tasks of one domain differ; a test
# checks this table against the real environments so `tasks list` need not load them.
_DMC_ACTION_DIM: dict[str | tuple[str, str], int] = {
    "acrobot": 1, "ball_in_cup": 2, "cartpole": 1, "cheetah": 6, "dog": 38, "finger": 2,
    "fish": 5, "hopper": 4, "humanoid": 21, "humanoid_CMU": 56, "manipulator": 5,
    "pendulum": 1, "point_mass": 2, "quadruped": 12, "reacher": 2, "stacker": 5, "walker": 6,
    ("lqr", "lqr_2_1"): 1, ("lqr", "lqr_6_2"): 2,
    ("swimmer", "swimmer6"): 5, ("swimmer", "swimmer15"): 14,
}

# The paper's 13 DMC tasks (docs/method.md §7): name -> (domain, task, description).
_PAPER_DMC: dict[str, tuple[str, str, str]] = {
    "cup-catch": ("ball_in_cup", "catch", "Swing a ball on a string up and catch it in a cup."),
    "reacher-easy": ("reacher", "easy", "Two-link arm touches a large random target."),
    "reacher-hard": ("reacher", "hard", "Two-link arm touches a small random target."),
    "finger-spin": ("finger", "spin", "Planar finger spins a hinged body fast."),
    "finger-turn-easy": ("finger", "turn_easy", "Finger turns a body to a wide target angle."),
    "finger-turn-hard": ("finger", "turn_hard", "Finger turns a body to a narrow target angle."),
    "pendulum-swingup": ("pendulum", "swingup", "Swing a torque-limited pendulum up; sparse."),
    "acrobot-swingup": ("acrobot", "swingup", "Swing an underactuated double pendulum up."),
    "cartpole-swingup-sparse": (
        "cartpole", "swingup_sparse", "Swing a pole up and balance it; reward only when upright."
    ),
    "quadruped-walk": ("quadruped", "walk", "Four-legged body walks forward (camera 2)."),
    "walker-walk": ("walker", "walk", "Planar biped walks forward."),
    "cheetah-run": ("cheetah", "run", "Planar half-cheetah runs forward fast."),
    "hopper-hop": ("hopper", "hop", "Planar one-legged hopper hops forward."),
}
_PAPER_CUSTOM = ("ur5-reach", "connector-insert")
# Table I's order: (A) object vanishing critical, (B) not critical, (C) swing-up, (D) locomotion.
_PAPER_ORDER = (
    "cup-catch", "reacher-hard", "finger-turn-hard", "ur5-reach", "connector-insert",
    "reacher-easy", "finger-turn-easy", "finger-spin",
    "pendulum-swingup", "acrobot-swingup", "cartpole-swingup-sparse",
    "quadruped-walk", "walker-walk", "cheetah-run", "hopper-hop",
)


def _dmc_version() -> str:
    return importlib.metadata.version("dm_control")


def dmc_name(domain: str, task: str) -> str:
    """Canonical name of a DMC task: the paper's where it has one, else `domain-task-hyphenated`."""
    for name, (d, t, _) in _PAPER_DMC.items():
        if (d, t) == (domain, task):
            return name
    return f"{domain}-{task.replace('_', '-')}"


def _dmc_info(domain: str, task: str) -> TaskInfo:
    name = dmc_name(domain, task)
    other = f"DeepMind Control {domain}/{task}; not in the paper."
    description = _PAPER_DMC[name][2] if name in _PAPER_DMC else other
    action_dim = _DMC_ACTION_DIM.get((domain, task), _DMC_ACTION_DIM.get(domain))
    if action_dim is None:
        raise KeyError(f"no action size recorded for DMC task {domain}-{task}; add it to the table")
    return TaskInfo(
        name=name, suite="dmc", domain=domain, task=task,
        cameras=(2,) if domain == "quadruped" else (0,),
        action_dim=action_dim, description=description, version=_dmc_version(),
    )


@functools.cache
def _custom_info(name: str) -> TaskInfo:
    gl.ensure_gl_selected()
    from dreaming_cli.tasks import TASKS  # imports dm_control: deferred until now

    return _module_info(name, TASKS[name], "custom")


def _module_info(name: str, module, suite: Literal["custom", "user"]) -> TaskInfo:
    """A task module's info; builds the task once for its action size unless it says `ACTION_DIM`."""
    action_dim = getattr(module, "ACTION_DIM", None)
    if action_dim is None:
        action_dim = int(module.make(random=0).action_spec().shape[0])
    return TaskInfo(
        name=name, suite=suite, module=module.__name__, cameras=tuple(module.CAMERAS),
        action_dim=int(action_dim), description=module.DESCRIPTION, version=module.VERSION,
    )


def _user_infos() -> dict[str, TaskInfo]:
    """The user's own tasks (`user_tasks`), none of them named as a built-in task."""
    found = user_tasks.user_tasks()
    if not found:
        return {}
    gl.ensure_gl_selected()  # a task module imports dm_control
    builtin = set(_PAPER_CUSTOM) | {n for d, t in _all_dmc() for n in _aliases(d, t)}
    out = {}
    for name, module in found.items():
        if name.lower() in builtin:
            raise user_tasks.TaskFileError(
                f"user task {name!r} ({module.__name__}) has the name of a built-in task; give it "
                "another NAME")
        out[name.lower()] = _user_info(name.lower(), module)
    return out


@functools.cache
def _user_info(name: str, module) -> TaskInfo:
    """Once per process: a task without `ACTION_DIM` is built to read it, and every lookup asks."""
    return _module_info(name, module, "user")


@functools.cache
def _all_dmc() -> tuple[tuple[str, str], ...]:
    gl.ensure_gl_selected()
    from dm_control import suite  # imports dm_control's renderer: deferred until now

    return tuple(suite.ALL_TASKS)


def _aliases(domain: str, task: str) -> set[str]:
    names = {dmc_name(domain, task), f"{domain}-{task}", f"{domain}-{task.replace('_', '-')}"}
    names |= {n.replace("_", "-") for n in names}
    return {n.lower() for n in names}


def _lookup(name: str, dmc_tasks: tuple[tuple[str, str], ...]) -> TaskInfo | None:
    key = name.strip().lower()
    if key.replace("_", "-") in _PAPER_CUSTOM:
        return _custom_info(key.replace("_", "-"))
    user = _user_infos()
    if key in user:
        return user[key]
    for domain, task in dmc_tasks:
        if key in _aliases(domain, task):
            return _dmc_info(domain, task)
    return None


def resolve(name: str) -> TaskInfo:
    """The task called `name`, or `UnknownTaskError` with the closest names."""
    paper_dmc = tuple((d, t) for d, t, _ in _PAPER_DMC.values())
    info = _lookup(name, paper_dmc) or _lookup(name, _all_dmc())
    if info is not None:
        return info
    known = [*_PAPER_CUSTOM, *_user_infos(), *(dmc_name(d, t) for d, t in _all_dmc())]
    close = difflib.get_close_matches(name.lower(), known, n=3, cutoff=0.7)
    prefixed = [k for k in known if k.startswith(name.lower()) and k not in close]
    hint = f" Did you mean: {', '.join((close + prefixed)[:5])}?" if close or prefixed else ""
    raise UnknownTaskError(f"Unknown task {name!r}.{hint} See 'dreaming tasks list'; a task of "
                           f"your own: 'dreaming --tasks-from FILE.py ...' (docs/tasks.md).")


def user_task_infos() -> list[TaskInfo]:
    """The user's own tasks (`DREAMING_TASKS`, `--tasks-from`, entry points), by name."""
    return [info for _, info in sorted(_user_infos().items())]


def paper_task_names() -> tuple[str, ...]:
    """The paper's 15 task names in the order of its Table I, without loading any task."""
    return _PAPER_ORDER


def paper_tasks() -> list[TaskInfo]:
    """The paper's 15 tasks (13 DMC, 2 custom) in the order of its Table I."""
    return [
        _custom_info(name) if name in _PAPER_CUSTOM else _dmc_info(*_PAPER_DMC[name][:2])
        for name in _PAPER_ORDER
    ]


def dmc_tasks() -> list[TaskInfo]:
    """Every task of `dm_control.suite.ALL_TASKS`, in its order."""
    return [_dmc_info(d, t) for d, t in _all_dmc()]


def all_tasks() -> list[TaskInfo]:
    """The paper's tasks, then every other DMC task in `dm_control.suite.ALL_TASKS` order."""
    paper = paper_tasks()
    names = {info.name for info in paper}
    return paper + [info for info in dmc_tasks() if info.name not in names] + user_task_infos()
