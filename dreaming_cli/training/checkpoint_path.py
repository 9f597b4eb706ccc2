"""What a checkpoint path must be, checked without torch: `eval` checks it before importing torch
(seconds on a small machine), so a mistyped path answers at once."""
from __future__ import annotations

from pathlib import Path

from dreaming_cli.errors import CheckpointError


def check_checkpoint_path(path: Path) -> Path:
    """`path` names a file that exists; a run directory gets the name of the file to pass."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"Checkpoint not found: {path}")
    if path.is_dir():
        inside = path / "checkpoints" if (path / "checkpoints").is_dir() else path  # a run directory
        raise CheckpointError(f"{path} is a directory; pass a checkpoint file such as {inside / 'latest.pt'}")
    return path
