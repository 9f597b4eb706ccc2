"""Metrics as JSON lines (`run_dir/metrics.jsonl`, one object per log call) beside TensorBoard.

The JSONL file is the record: appended and flushed a line at a time, so a kill -9 costs at most a
torn last line, which every reader here drops. TensorBoard events go to `run_dir/tensorboard/`,
tagged by metric name ('train/return', 'loss/nce_k1': the '/' makes TensorBoard's groups).

On resume, `truncate_after(checkpoint_step)` drops the rows the killed run logged after its last
checkpoint (they are about to be redone), and tells TensorBoard to purge its events past that step,
so neither record goes backwards or holds a step twice.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from dreaming_cli import fileio

METRICS_FILE = "metrics.jsonl"
TENSORBOARD_DIR = "tensorboard"


def read_metrics(path: Path) -> list[dict[str, Any]]:
    """Rows of a metrics.jsonl file. A torn last line (a kill mid-write) is dropped silently; a bad
    line elsewhere is dropped with a warning."""
    rows, _ = _read_rows(Path(path))
    return rows


def _read_rows(path: Path) -> tuple[list[dict[str, Any]], int]:
    """Parsed rows, and the byte length of the file up to the end of its last complete line."""
    data = path.read_bytes()
    complete = data.rfind(b"\n") + 1  # a last line without its newline was torn by a kill
    rows = []
    lines = data[:complete].split(b"\n")[:-1]
    for number, line in enumerate(lines, 1):
        try:
            row = json.loads(line)
            if not isinstance(row, dict) or not isinstance(row.get("step"), int):
                raise ValueError("not an object with an integer 'step'")
        except (ValueError, UnicodeDecodeError) as exc:
            warnings.warn(f"{path}:{number}: skipping unreadable metrics line ({exc})", stacklevel=3)
            continue
        rows.append(row)
    return rows, complete


def _number_or_list(name: str, value: Any) -> float | list:
    if isinstance(value, (list, tuple)):
        return [_number_or_list(name, item) for item in value]
    try:
        return float(value)
    except (TypeError, ValueError):
        raise TypeError(f"Metric {name!r} must be a number or a list of numbers, got {type(value).__name__}") from None


def _json_safe(value: float | list) -> float | list | None:
    """JSON has no NaN or Infinity: write null there (TensorBoard still gets the real value)."""
    if isinstance(value, list):
        return [_json_safe(item) for item in value]
    return value if math.isfinite(value) else None


class MetricsLogger:
    """Appends `{"step": step, **metrics}` rows to run_dir/metrics.jsonl and scalars to TensorBoard."""

    def __init__(self, run_dir: Path, *, tensorboard: bool = True) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.run_dir / METRICS_FILE
        self.tensorboard = tensorboard
        self._writer = None  # created on first log, so truncate_after can set its purge step
        self._purge_step: int | None = None
        self.last_step: int | None = None
        self._file = self._open_for_append()

    def log(self, step: int, metrics: dict[str, float | Sequence[float]]) -> None:
        """Append one row. Steps may repeat (train and eval rows at one step) but not go back.

        Values are numbers (0-d tensors and numpy scalars too) or lists of numbers, such as the
        returns of each evaluation episode; lists go to the JSONL row only, not to TensorBoard.
        """
        if "step" in metrics:
            raise ValueError("'step' is the row's key; pass it as the step argument")
        if self.last_step is not None and step < self.last_step:
            raise ValueError(f"Metrics step {step} is before the last logged step {self.last_step}")
        values = {name: _number_or_list(name, value) for name, value in metrics.items()}
        row = {"step": int(step), **{name: _json_safe(value) for name, value in values.items()}}
        self._file.write(json.dumps(row, allow_nan=False) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        self.last_step = int(step)
        if self.tensorboard:
            writer = self._tensorboard_writer()
            for name, value in values.items():
                if isinstance(value, float):
                    writer.add_scalar(name, value, global_step=step)

    def truncate_after(self, step: int, *, keep: Callable[[dict[str, Any]], bool] | None = None) -> None:
        """Keep only rows with row step <= `step` (the checkpoint being resumed; -1 keeps none)
        and, if given, `keep(row)`, rewriting the file atomically; purge TensorBoard events after
        `step`."""
        self._file.close()
        rows, _ = _read_rows(self.path)
        kept = [row for row in rows if row["step"] <= step and (keep is None or keep(row))]
        text = "".join(json.dumps(row) + "\n" for row in kept)
        fileio.atomic_write(self.path, lambda f: f.write(text.encode()))
        self._file = self._open_for_append()
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        self._purge_step = step + 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> MetricsLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open_for_append(self):
        """Open metrics.jsonl for appending, first cutting a torn last line so rows never merge."""
        if self.path.exists():
            rows, complete = _read_rows(self.path)
            if complete < self.path.stat().st_size:
                os.truncate(self.path, complete)
            self.last_step = rows[-1]["step"] if rows else None
        else:
            self.last_step = None
        return open(self.path, "a", buffering=1, encoding="utf-8")

    def _tensorboard_writer(self):
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter  # imported here: it is slow to import

            self._writer = SummaryWriter(
                log_dir=str(self.run_dir / TENSORBOARD_DIR), purge_step=self._purge_step, flush_secs=30
            )
        return self._writer
