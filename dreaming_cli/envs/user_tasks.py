"""Tasks of the user's own, outside this package: one Python file (or module) each, which
`dreaming` trains, evaluates, renders and lists like UR5-reach.

A task module has what `tasks/ur5_reach.py` has:
    make(random=None, **kwargs) -> dm_control.rl.control.Environment
    CAMERAS       the cameras (names or ids) whose mean image the agent sees
    DESCRIPTION   one line
    VERSION       bump it when the task changes, so that scores stop being compared
    ACTION_DIM    optional (else one env is built to read it)
    NAME          optional: the task's name (default: the file's stem, '_' as '-')

Where they come from, read at every lookup so that subprocesses (env workers, sweeps) see them:
- `DREAMING_TASKS`: task files or importable module names, separated by os.pathsep (`:`);
  `dreaming --tasks-from FILE.py` adds to it for the command and everything it starts;
- the entry point group `dreaming.tasks` of installed packages: `name = "package.module"`.

A checkpoint names its task but never its file: loading code because a file said so would let
a downloaded checkpoint run anything, so `dreaming eval` of a user task's run needs
`--tasks-from` (or the variable) again.
"""
from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.metadata
import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

from dreaming_cli.errors import UserError

ENV_VAR = "DREAMING_TASKS"
ENTRY_POINT_GROUP = "dreaming.tasks"
REQUIRED = ("make", "CAMERAS", "DESCRIPTION", "VERSION")


class TaskFileError(UserError):
    """A user task that cannot be loaded or does not have what a task needs."""


def add_sources(sources: list[str]) -> None:
    """Put task files on `DREAMING_TASKS` for this process and the ones it starts (absolute
    paths: a subprocess may run elsewhere)."""
    current = [s for s in os.environ.get(ENV_VAR, "").split(os.pathsep) if s]
    for source in sources:
        path = Path(source)
        entry = str(path.resolve()) if source.endswith(".py") else source
        if source.endswith(".py") and not path.is_file():
            raise TaskFileError(f"--tasks-from {source}: no such file")
        if entry not in current:
            current.append(entry)
    os.environ[ENV_VAR] = os.pathsep.join(current)


def user_tasks() -> dict[str, ModuleType]:
    """Every user task: name -> its module, checked (TaskFileError names the fault)."""
    out: dict[str, ModuleType] = {}
    sources = [(s, None) for s in os.environ.get(ENV_VAR, "").split(os.pathsep) if s]
    sources += [(ep.value, ep.name) for ep in _entry_points()]
    for source, name in sources:
        module = _load(source)
        task = name or str(getattr(module, "NAME", "") or _default_name(source))
        if task in out and out[task] is not module:
            raise TaskFileError(f"two user tasks are called {task!r} ({out[task].__name__} and {module.__name__})")
        out[task] = module
    return out


def _entry_points():
    return importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)


def _default_name(source: str) -> str:
    stem = Path(source).stem if source.endswith(".py") else source.rsplit(".", 1)[-1]
    return stem.replace("_", "-").lower()


def module_name(path: Path) -> str:
    """A stable module name for a task file, the same in every process that loads it."""
    digest = hashlib.sha1(str(path).encode()).hexdigest()[:10]
    return f"dreaming_user_task_{path.stem}_{digest}"


@functools.cache
def _load(source: str) -> ModuleType:
    if source.endswith(".py"):
        path = Path(source).resolve()
        if not path.is_file():
            raise TaskFileError(f"task file {source} ({ENV_VAR}) does not exist")
        name = module_name(path)
        if name in sys.modules:
            return _checked(sys.modules[name], source)
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except Exception as exc:  # noqa: BLE001 - the user's file: one line says what broke
            del sys.modules[name]
            raise TaskFileError(f"task file {source} failed to import: {type(exc).__name__}: {exc}") from exc
        return _checked(module, source)
    try:
        module = importlib.import_module(source)
    except Exception as exc:  # noqa: BLE001
        raise TaskFileError(f"task module {source} failed to import: {type(exc).__name__}: {exc}") from exc
    return _checked(module, source)


def _checked(module: ModuleType, source: str) -> ModuleType:
    missing = [name for name in REQUIRED if not hasattr(module, name)]
    if missing:
        raise TaskFileError(f"task {source} lacks {', '.join(missing)} (a task module needs "
                            f"{', '.join(REQUIRED)}; see docs/tasks.md)")
    if not callable(module.make):
        raise TaskFileError(f"task {source}: make is not a function")
    cameras = module.CAMERAS
    if isinstance(cameras, (str, int)) or not cameras or not all(isinstance(c, (str, int)) for c in cameras):
        raise TaskFileError(f"task {source}: CAMERAS must be a non-empty list of camera names or ids, got {cameras!r}")
    for name in ("DESCRIPTION", "VERSION"):
        if not isinstance(getattr(module, name), str):
            raise TaskFileError(f"task {source}: {name} must be a string")
    return module


def module_for(name: str) -> ModuleType:
    """The module of user task `name`, loaded in this process if it is not yet (a worker)."""
    tasks = user_tasks()
    if name not in tasks:
        raise TaskFileError(f"user task {name!r} is not on {ENV_VAR} in this process")
    return tasks[name]
