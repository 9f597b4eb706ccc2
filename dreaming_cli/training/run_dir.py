"""Where a run keeps its files. One place names them, so nothing else hard-codes a path."""
from __future__ import annotations

import dataclasses
from pathlib import Path

from dreaming_cli import fileio
from dreaming_cli.training.metrics import METRICS_FILE

CONFIG_FILE = "config.json"


def default_run_dir(root: Path, task: str, method: str, seed: int) -> Path:
    return root / task / method / f"seed{seed}"


@dataclasses.dataclass(frozen=True)
class RunDir:
    root: Path

    @property
    def config(self) -> Path:
        return self.root / CONFIG_FILE

    @property
    def metrics(self) -> Path:
        return self.root / METRICS_FILE

    @property
    def episodes(self) -> Path:
        return self.root / "episodes"

    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    @property
    def lock(self) -> Path:
        """Held (flock) by the `dreaming train` writing this run; no other may write it meanwhile."""
        return self.root / "run.lock"

    def has_progress(self) -> bool:
        """An episode, a checkpoint or a metrics row is on disk: what a rerun must resume, not
        replace. (A start that failed before its first episode leaves only config.json.)"""
        def any_file(folder: Path, pattern: str) -> bool:
            return folder.is_dir() and any(not p.name.startswith(".") for p in folder.glob(pattern))

        metrics = self.metrics.is_file() and self.metrics.stat().st_size > 0
        return metrics or any_file(self.episodes, "*.npz") or any_file(self.checkpoints, "*.pt")

    def remove_stale_temp_files(self) -> None:
        """Temp files of a killed run, whatever their age: under the run's lock none is live.
        (The root's other temp files may be a live `dreaming eval --json`'s: they age out.)"""
        for folder in (self.episodes, self.checkpoints):
            fileio.cleanup_temp_files(folder, min_age_s=0)
        ours = (self.config.name, self.metrics.name, fileio.WRITE_PROBE)
        fileio.cleanup_temp_files(self.root, min_age_s=0, targets=ours)
        fileio.cleanup_temp_files(self.root)
