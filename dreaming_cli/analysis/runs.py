"""Finding run directories and reading them into `RunRecord`s: task, column, seed, evaluations.

A run directory holds `config.json` (the merged config) and `metrics.jsonl` (one row per
episode; eval rows carry "eval/returns", every evaluation episode's return). A path given to
`load_runs` is such a directory, or a folder searched recursively for them.

Columns: a run's column is its method plus the config values that set it apart (`Column`):
the paper's ablation keys whenever they differ from the defaults ("Dreaming (shared)",
"Dreaming (augment=none)", "Dreaming (K=5)"), any other experiment key only where the runs
being compared disagree on it (so a report of `cpu`-preset runs gets no labels).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import warnings
from collections import Counter
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from dreaming_cli import provenance
from dreaming_cli import methods as objectives
from dreaming_cli.config import ABSENT_MEANS, RETIRED, Config, flatten, to_dict
from dreaming_cli.errors import UserError
from dreaming_cli.training.metrics import METRICS_FILE, read_metrics
from dreaming_cli.training.run_dir import CONFIG_FILE, RunDir

ABLATION_KEYS = ("objective.contrast_dynamics", "objective.augment", "objective.overshoot")
"""Tables II–IV: labelled whenever they differ from the defaults."""

IGNORED_KEYS = frozenset({
    "task", "seed", "device", "train.steps", "train.threads", "train.eval_every",
    "train.eval_episodes", "train.final_eval_episodes", "train.checkpoint_every",
    "train.keep_checkpoints", "objective.probe_decoder",
})
"""Not part of the experiment: where, how long (each row reports its own step), how it is
evaluated and logged. The probe decoder sends no gradient into the model."""

_NO_REFERENCE = object()
"""The reference value of a key the runs split evenly on: equal to no run's value."""

_SKIP_DIRS = {"episodes", "checkpoints", "tensorboard", "videos", "__pycache__"}


@dataclasses.dataclass(frozen=True)
class EvalPoint:
    """One evaluation row: the env step and every episode's return."""

    step: int
    returns: tuple[float, ...]
    final: bool = False


@dataclasses.dataclass(frozen=True)
class Column:
    """A table column: a method, and the config values that make it a variant of it."""

    method_rank: int
    variant: tuple[tuple[str, Any], ...] = ()

    @property
    def method(self) -> str:
        return objectives.names()[self.method_rank]

    @property
    def sort_key(self) -> tuple:
        """Paper order of the methods; each method's own column first, then its variants by
        key (the ablation keys in Table II–IV order) and value (numbers numerically)."""
        def rank(key: str) -> int:
            return ABLATION_KEYS.index(key) if key in ABLATION_KEYS else len(ABLATION_KEYS)

        def sortable(value: Any) -> tuple:
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            return (0, float(value), "") if number else (1, 0.0, str(value))

        return self.method_rank, tuple((rank(k), k, sortable(v)) for k, v in self.variant)

    @property
    def parts(self) -> list[str]:
        return [_short(key, value) for key, value in self.variant]

    @property
    def label(self) -> str:
        parts = self.parts
        if len(parts) > 3:
            parts = parts[:3] + [f"+{len(parts) - 3} more"]
        name = objectives.get(self.method).label
        return f"{name} ({', '.join(parts)})" if parts else name

    @property
    def variant_text(self) -> str:
        return ", ".join(self.parts)


def _short(key: str, value: Any) -> str:
    if key == "objective.contrast_dynamics":
        return str(value)
    if key == "objective.overshoot":
        return f"K={value}"
    text = json.dumps(value) if isinstance(value, bool) else str(value)
    return f"{key.rsplit('.', 1)[-1]}={text}"


@dataclasses.dataclass(frozen=True)
class Episodes:
    """The evaluation episodes a table cell takes from one run."""

    run: RunRecord
    returns: tuple[float, ...]
    step: int
    """Step of the newest evaluation row used."""


@dataclasses.dataclass(frozen=True)
class RunRecord:
    path: Path
    task: str
    method: str
    seed: int
    config: Mapping[str, Any]
    """The merged config, flattened: {"objective.overshoot": 3, ...}."""
    evals: tuple[EvalPoint, ...]
    """Evaluation rows in step order (the final evaluation last)."""
    prefill_returns: tuple[float, ...]
    """train/return of the episodes that ended within train.prefill steps: a uniform-random policy."""
    last_step: int
    finished: bool
    column: Column = Column(0)
    commits: tuple[str, ...] = (provenance.UNRECORDED,)
    """The code commits its starts and resumes ran (provenance.jsonl), or UNRECORDED."""
    precisions: tuple[str, ...] = ("float32",)

    @property
    def label(self) -> str:
        return self.column.label

    @property
    def target_steps(self) -> int | None:
        return self.config.get("train.steps")

    def last_episodes(self, step: int | None = None, count: int | None = 10) -> Episodes | None:
        """The last `count` evaluation episodes at or before `step` (None: the run's end),
        counting back through the evaluation rows; `count` None: every episode of the newest
        such row (a finished run's final evaluation, however many episodes it had). None when
        there is none."""
        rows = [e for e in self.evals if (step is None or e.step <= step) and e.returns]
        if count is None:
            return Episodes(self, rows[-1].returns, rows[-1].step) if rows else None
        taken: list[float] = []
        for row in reversed(rows):
            taken[:0] = row.returns[-(count - len(taken)):]
            if len(taken) >= count:
                break
        if not taken:
            return None
        return Episodes(self, tuple(taken), rows[-1].step)

    def curve(self) -> list[tuple[int, float]]:
        """(step, mean return) per evaluated step; rows at one step (a periodic and the final
        evaluation) are pooled."""
        by_step: dict[int, list[float]] = {}
        for e in self.evals:
            by_step.setdefault(e.step, []).extend(e.returns)
        return [(s, sum(v) / len(v)) for s, v in sorted(by_step.items()) if v]


def _finite(values: Iterable[Any]) -> tuple[float, ...]:
    out = []
    for v in values:
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            out.append(float(v))
    return tuple(out)


def _eval_point(row: Mapping[str, Any]) -> EvalPoint | None:
    if "eval/returns" in row and isinstance(row["eval/returns"], list):
        returns = _finite(row["eval/returns"])
    elif "eval/return" in row:  # rows written before per-episode returns were logged: one mean
        returns = _finite([row["eval/return"]])
    else:
        return None
    return EvalPoint(int(row["step"]), returns, bool(row.get("final")))


def read_run(path: Path) -> RunRecord:
    """One run directory; UserError (one line) when its config.json is unusable."""
    run = RunDir(Path(path))
    try:
        config = json.loads(run.config.read_text())
        if not isinstance(config, dict):
            raise TypeError(f"a JSON {type(config).__name__}, not an object")
        flat = {k: v for k, v in flatten(config).items() if k not in RETIRED}
        task, method, seed = str(flat["task"]), str(flat["objective.method"]), int(flat["seed"])
        prefill = int(flat.get("train.prefill", 0))
    except (OSError, ValueError, KeyError, TypeError, OverflowError) as exc:
        raise UserError(f"{run.config} is not a dreaming run config ({type(exc).__name__}: {exc})") from None
    if method not in objectives.names():
        raise UserError(f"{run.config}: unknown method {method!r}")
    rows = []
    if run.metrics.exists():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a torn or bad line is dropped either way
            rows = read_metrics(run.metrics)
        if not rows and run.metrics.stat().st_size > 0:
            raise UserError(f"{run.metrics} holds no readable row (not JSON lines)")
    evals = tuple(p for p in map(_eval_point, rows) if p is not None)
    prefill_returns = _finite(r.get("train/return") for r in rows if r["step"] <= prefill)
    entries = provenance.read(run.root)
    commits = sorted({provenance.short_commit(e) for e in entries}) or [provenance.UNRECORDED]
    precisions = sorted({str(e["precision"]) for e in entries if e.get("precision")}) or [
        provenance.precision_name(bool(flat.get("train.amp", False)))]
    return RunRecord(
        path=run.root, task=task, method=method, seed=seed, config=flat, evals=evals,
        prefill_returns=prefill_returns, last_step=max((r["step"] for r in rows), default=0),
        finished=any(r.get("final") for r in rows), column=Column(objectives.names().index(method)),
        commits=tuple(commits), precisions=tuple(precisions),
    )


def metric_curve(path: Path, key: str) -> list[tuple[int, float]]:
    """(step, value) of every metrics.jsonl row of the run at `path` with a finite `key`."""
    run = RunDir(Path(path))
    if not run.metrics.exists():
        return []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rows = read_metrics(run.metrics)
    return [(int(r["step"]), float(v[0])) for r in rows if (v := _finite([r.get(key)]))]


def find_run_dirs(path: Path) -> list[Path]:
    """`path` itself if it is a run directory, else every run directory below it (sorted)."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"No such file or directory: {path}")
    if not path.is_dir():
        raise UserError(f"{path} is not a directory (pass run directories or folders holding them)")
    found = []
    for root, dirs, files in os.walk(path):
        if CONFIG_FILE in files and METRICS_FILE in files:
            found.append(Path(root))
            dirs.clear()  # runs do not nest; do not walk the episodes
            continue
        dirs[:] = sorted(d for d in dirs if d not in _SKIP_DIRS and not d.startswith("."))
    return sorted(found)


def load_runs(paths: Iterable[Path]) -> tuple[list[RunRecord], list[str]]:
    """Every run under `paths`, labelled with its column; and notes about what was skipped."""
    notes: list[str] = []
    records: list[RunRecord] = []
    seen: set[Path] = set()
    for path in paths:
        dirs = find_run_dirs(Path(path))
        if not dirs:
            raise UserError(f"No run directories ({CONFIG_FILE} + {METRICS_FILE}) in {path}")
        for run_dir in dirs:
            if run_dir.resolve() in seen:
                continue
            seen.add(run_dir.resolve())
            try:
                records.append(read_run(run_dir))
            except UserError as exc:
                notes.append(f"skipped {exc}")
    if not records:
        raise UserError("None of the run directories could be read: " + "; ".join(notes))
    return label_runs(records), notes


def label_runs(records: list[RunRecord]) -> list[RunRecord]:
    """Give every run its column (see the module docstring)."""
    defaults = flatten(to_dict(Config()))
    absent = {**defaults, **ABSENT_MEANS}  # what a key missing from a saved config reads as

    def relevant(record: RunRecord, key: str) -> bool:
        """The method is the column; a value of a key that another method reads labels nothing."""
        return (key not in IGNORED_KEYS and key != "objective.method"
                and record.method in objectives.relevant_to(key))

    def value(record: RunRecord, key: str) -> str:
        return json.dumps(record.config.get(key, absent.get(key)), sort_keys=True)

    keys = sorted({k for r in records for k in r.config} | set(defaults))
    reference = {}
    for key in keys:
        if key in ABLATION_KEYS:
            reference[key] = json.dumps(defaults[key])
            continue
        counts = Counter(value(r, key) for r in records if relevant(r, key))
        if counts:  # the most common value; on a tie none, so that every side of it is labelled
            top = max(counts.values())
            leaders = [v for v, n in counts.items() if n == top]
            reference[key] = leaders[0] if len(leaders) == 1 else _NO_REFERENCE
    order = [*ABLATION_KEYS, *(k for k in keys if k not in ABLATION_KEYS)]
    labelled = []
    for record in records:
        variant = tuple(
            (key, record.config.get(key, absent.get(key))) for key in order
            if key in reference and relevant(record, key) and value(record, key) != reference[key]
        )
        column = Column(objectives.names().index(record.method), variant)
        labelled.append(dataclasses.replace(record, column=column))
    return labelled
