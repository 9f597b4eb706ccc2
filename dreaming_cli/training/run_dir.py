"""Where a run keeps its files. One place names them, so nothing else hard-codes a path."""
from __future__ import annotations

import dataclasses
from pathlib import Path


def default_run_dir(root: Path, task: str, method: str, seed: int) -> Path:
    return root / task / method / f"seed{seed}"


@dataclasses.dataclass(frozen=True)
class RunDir:
    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.json"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.jsonl"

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
