"""A sweep file (TOML) -> the runs it asks for, each a `dreaming train` command and a run directory.

    preset = "paper"                        # config preset of every run
    steps = 500000                          # env steps (default: the preset's train.steps)
    tasks = ["cup-catch", "reacher-hard"]
    methods = ["dreaming", "dreamer"]       # each with its defaults: runs/TASK/METHOD/seedS
    seeds = [0, 1, 2, 3]
    set = {"train.batch_size" = 50}         # --set overrides of every run (optional)
    device = "auto"                         # optional
    cpus_per_run = 1                        # resources of one run (Ray; and torch threads)
    gpus_per_run = 0

    [task_steps]                            # per-task steps (optional)
    cup-catch = 100000

    [[variants]]                            # runs/TASK/METHOD-NAME/seedS (optional, repeatable)
    name = "shared"
    method = "dreaming"                     # default "dreaming"
    contrast_dynamics = "shared"            # or augment = "none", overshoot = 5, and/or
    set = {"objective.kl_shift" = 1}        # any --set override
    tasks = ["cup-catch"]                   # optional: other tasks or seeds than the top level's
    seeds = [0, 1]

    [[variants]]                            # no name, no config change: the method's own runs
    method = "dreamer"                      # (runs/TASK/dreamer/seedS) on other tasks or seeds
    seeds = [0]

The grid is tasks × (methods + variants) × seeds, listed seed by seed and within a seed task by
task, so that a sweep stopped part-way has every method of the first seeds, not every seed of
the first method (`launch.to_run` then puts partial runs first). Every run's config is built
(and so checked) before anything starts; an unknown key anywhere is an error, not a silently
ignored typo.
"""
from __future__ import annotations

import dataclasses
import fnmatch
import math
import re
import sys
from pathlib import Path
from typing import Any, Iterable

from dreaming_cli import methods as objectives
from dreaming_cli.config import build_config
from dreaming_cli.errors import ConfigError, UserError
from dreaming_cli.presets import PRESETS
from dreaming_cli.training.run_dir import default_run_dir

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

TOP_KEYS = {"preset", "steps", "tasks", "methods", "seeds", "set", "device", "cpus_per_run",
            "gpus_per_run", "task_steps", "variants"}
VARIANT_KEYS = {"name", "method", "set", "contrast_dynamics", "augment", "overshoot", "tasks", "seeds"}
ABLATION_OPTIONS = {"contrast_dynamics": "objective.contrast_dynamics", "augment": "objective.augment",
                    "overshoot": "objective.overshoot"}
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+=-]*$")


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run of the sweep."""

    task: str
    method: str
    variant: str
    """'' for the method's defaults."""
    seed: int
    steps: int
    preset: str
    overrides: tuple[tuple[str, str], ...]
    device: str | None
    logdir: Path

    @property
    def name(self) -> str:
        method = f"{self.method}-{self.variant}" if self.variant else self.method
        return f"{self.task}/{method}/seed{self.seed}"

    def train_args(self) -> list[str]:
        """Arguments of `dreaming train` for this run (rerunning them resumes it)."""
        args = ["train", self.task, "--method", self.method, "--seed", str(self.seed), "--steps", str(self.steps),
                "--preset", self.preset, "--logdir", str(self.logdir)]
        for key, value in self.overrides:
            args += ["--set", f"{key}={value}"]
        if self.device:
            args += ["--device", self.device]
        return args


@dataclasses.dataclass(frozen=True)
class Sweep:
    runs: list[RunSpec]
    cpus_per_run: float | None
    """CPUs of one run; None where the file does not say."""
    gpus_per_run: float
    source: Path

    def select(self, patterns: Iterable[str]) -> "Sweep":
        """The runs whose name matches one of the shell-style `patterns`; none matching is an error
        (a typo would otherwise run nothing and say nothing)."""
        patterns = list(patterns)
        runs = [r for r in self.runs if any(fnmatch.fnmatchcase(r.name, p) for p in patterns)]
        if not runs:
            names = ", ".join(r.name for r in self.runs[:3]) + (", ..." if len(self.runs) > 3 else "")
            raise UserError(f"--only {' '.join(patterns)} matches no run of {self.source} (its runs: {names})")
        return dataclasses.replace(self, runs=runs)


def load_sweep(path: Path, root: Path) -> Sweep:
    """Parse and check the sweep file; the run directories go under `root`."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"Sweep file not found: {path}") from None
    except OSError as exc:
        raise UserError(f"{path} could not be read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path} is not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise UserError(f"{path} is not a text file (TOML is UTF-8)") from None
    where = str(path)
    _check_keys(data, TOP_KEYS, where)
    preset = _get(data, "preset", str, where, "paper")
    if preset not in PRESETS:
        raise UserError(f"{where}: unknown preset {preset!r}; presets: {', '.join(PRESETS)}")
    tasks = [_task(t, where) for t in _list(data, "tasks", str, where, required=True)]
    methods = _list(data, "methods", str, where, default=[])
    for method in methods:
        _method(method, where)
    seeds = _list(data, "seeds", int, where, required=True)
    default_steps = _get(data, "steps", int, where, None)
    task_steps = {_task(k, f"{where} [task_steps]"): _positive(v, f"{where} [task_steps] {k}")
                  for k, v in _table(data, "task_steps", where).items()}
    common = _overrides(_table(data, "set", where), where)
    device = _get(data, "device", str, where, None)
    groups = [("", method, {}, tasks, seeds) for method in methods]
    for i, variant in enumerate(_variants(data, where)):
        vwhere = f"{where} [[variants]] #{i + 1}"
        _check_keys(variant, VARIANT_KEYS, vwhere)
        name = _get(variant, "name", str, vwhere, "")
        if name and not _NAME_RE.match(name):
            raise UserError(f"{vwhere}: 'name' must be a short name for the run directory (letters, digits, "
                            f"'_.+=-'), got {name!r}")
        method = _method(_get(variant, "method", str, vwhere, objectives.DEFAULT), vwhere)
        overrides = {ABLATION_OPTIONS[k]: variant[k] for k in ABLATION_OPTIONS if k in variant}
        overrides.update(_overrides(_table(variant, "set", vwhere), vwhere))
        if overrides and not name:
            raise UserError(f"{vwhere}: a variant that changes the config needs a 'name' (its run directory is "
                            f"{method}-NAME); one without a name runs the method's defaults")
        vtasks = [_task(t, vwhere) for t in _list(variant, "tasks", str, vwhere, default=tasks)]
        vseeds = _list(variant, "seeds", int, vwhere, default=seeds)
        groups.append((name, method, overrides, vtasks, vseeds))
    if not groups:
        raise UserError(f"{where}: no runs: give 'methods' or [[variants]]")
    runs = []
    for variant, method, overrides, group_tasks, group_seeds in groups:
        for task in group_tasks:
            for seed in group_seeds:
                runs.append(_spec(task, method, variant, seed, preset, {**common, **overrides}, device,
                                  task_steps.get(task, default_steps), root, where))
    _check_unique(runs, where)
    task_rank = {task: i for i, task in enumerate(dict.fromkeys(r.task for r in runs))}
    runs.sort(key=lambda r: (r.seed, task_rank[r.task]))  # stable: methods, then variants
    return Sweep(runs, _number(data, "cpus_per_run", where, None), _number(data, "gpus_per_run", where, 0), path)


def _spec(task, method, variant, seed, preset, overrides, device, steps, root, where) -> RunSpec:
    method_dir = f"{method}-{variant}" if variant else method
    text = {key: _text(value) for key, value in overrides.items()}
    name = f"{task}/{method_dir}/seed{seed}"
    try:
        cfg = build_config(preset, text, task=task, seed=seed, **{"objective.method": method, "train.steps": steps})
    except ConfigError as exc:
        raise UserError(f"{where}: run {name}: {exc}") from None
    return RunSpec(task=task, method=method, variant=variant, seed=seed, steps=cfg.train.steps, preset=preset,
                   overrides=tuple(sorted(text.items())), device=device,
                   logdir=default_run_dir(Path(root), task, method_dir, seed))


def _check_unique(runs: list[RunSpec], where: str) -> None:
    seen: dict[Path, RunSpec] = {}
    for run in runs:
        if run.logdir in seen:
            raise UserError(f"{where}: run {run.name} is listed twice (two variants with one name, or a task "
                            "or seed given twice)")
        seen[run.logdir] = run


# ------------------------------------------------------------------------ checked reading
def _check_keys(data: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise UserError(f"{where}: unknown key{'s' * (len(unknown) > 1)} {', '.join(unknown)}; "
                        f"known: {', '.join(sorted(allowed))}")


def _get(data: dict, key: str, kind: type, where: str, default: Any) -> Any:
    if key not in data:
        return default
    value = data[key]
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise UserError(f"{where}: '{key}' must be {kind.__name__}, got {value!r}")
    if kind is int and key == "steps":
        _positive(value, f"{where}: 'steps'")
    return value


def _number(data: dict, key: str, where: str, default: float | None) -> float | None:
    value = data.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < math.inf:
        raise UserError(f"{where}: '{key}' must be a finite number ≥ 0, got {value!r}")
    return value


def _positive(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise UserError(f"{where} must be a positive integer, got {value!r}")
    return value


def _list(data: dict, key: str, kind: type, where: str, *, required: bool = False, default: Any = None) -> list:
    if key not in data:
        if required:
            raise UserError(f"{where}: '{key}' is required")
        return list(default)
    values = data[key]
    if not isinstance(values, list) or not all(isinstance(v, kind) and not isinstance(v, bool) for v in values):
        raise UserError(f"{where}: '{key}' must be a list of {kind.__name__}, got {values!r}")
    if required and not values:
        raise UserError(f"{where}: '{key}' is empty")
    return values


def _table(data: dict, key: str, where: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise UserError(f"{where}: '{key}' must be a table, got {value!r}")
    return value


def _variants(data: dict, where: str) -> list[dict]:
    value = data.get("variants", [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise UserError(f"{where}: 'variants' must be [[variants]] tables")
    return value


def _overrides(table: dict, where: str, prefix: str = "") -> dict[str, Any]:
    """{"objective.overshoot": 5} and {objective = {overshoot = 5}} alike -> flat keys."""
    out = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_overrides(value, where, f"{prefix}{key}."))
        elif isinstance(value, (bool, int, float, str)):
            out[prefix + key] = value
        else:
            raise UserError(f"{where}: set.{prefix}{key} must be a number, string or boolean, got {value!r}")
    return out


def _text(value: Any) -> str:
    """A TOML value as `--set` text (what `dreaming train` parses back)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def _task(name: str, where: str) -> str:
    from dreaming_cli.envs import registry

    try:
        return registry.resolve(name).name
    except UserError as exc:
        raise UserError(f"{where}: {exc}") from None


def _method(name: str, where: str) -> str:
    if name not in objectives.names():
        raise UserError(f"{where}: unknown method {name!r}; methods: {', '.join(objectives.names())}")
    return name
