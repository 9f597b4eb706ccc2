"""Which checkpoint a `dreaming video` call means, and where its files go by default."""
from __future__ import annotations

from pathlib import Path

from dreaming_cli import fileio
from dreaming_cli.errors import CheckpointError, UserError
from dreaming_cli.training.run_dir import RunDir

DEFAULT_RUNS = Path("runs")


def latest_checkpoint(runs: Path = DEFAULT_RUNS) -> Path:
    """The newest checkpoint (by mtime) of any run under `runs/`: each run's `CheckpointDir.latest()`."""
    from dreaming_cli.training.checkpoint import CheckpointDir  # torch: not for check_output's sake
    found = [c for d in runs.glob("**/checkpoints") if d.is_dir() and (c := CheckpointDir(d).latest())]
    if not found:
        raise CheckpointError(f"No checkpoint found under {runs}/ (no */checkpoints/latest.pt); pass CKPT")
    return max(found, key=lambda p: p.stat().st_mtime)


def resolve_checkpoint(path: Path | None) -> Path:
    """CKPT as given: a checkpoint file, a run directory or its checkpoints/ folder; None: the newest."""
    from dreaming_cli.training.checkpoint import CheckpointDir

    if path is None:
        return latest_checkpoint()
    if path.is_dir():
        for folder in (RunDir(path).checkpoints, path):
            latest = CheckpointDir(folder).latest()
            if latest is not None:
                return latest
        raise CheckpointError(f"{path} is a directory without checkpoints; pass a checkpoint file")
    return path


def run_dir_of(checkpoint: Path) -> RunDir | None:
    """The run a checkpoint belongs to (`<run>/checkpoints/<file>`), or None for a loose file."""
    folder = checkpoint.resolve().parent
    return RunDir(folder.parent) if folder.name == "checkpoints" else None


def default_output(checkpoint: Path, kind: str, step: int) -> tuple[Path, Path | None]:
    """`<run>/videos/<kind>_step<N>.mp4` (`videos/` beside a loose checkpoint), and the folder
    if this call created it (None if it was there): a command that fails removes it if empty."""
    run = run_dir_of(checkpoint)
    folder = (run.root if run else checkpoint.resolve().parent) / "videos"
    made = None if folder.is_dir() else folder
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"Cannot create {folder}: {exc.strerror or exc}; pass --out") from exc
    return folder / f"{kind}_step{step}.mp4", made


def check_output(out: Path) -> Path:
    """A user's --out: an .mp4 in a folder that exists and takes a file."""
    if out.suffix.lower() != ".mp4":
        raise UserError(f"--out must name an .mp4 file, got {out}")
    return fileio.check_output_file(out, "--out")
