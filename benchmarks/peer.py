"""The peer's training update, timed in its own subprocess beside ours (never its code in ours).

The peer is yusukeurakami/dreamer-pytorch, unmodified, with a script of its own (`update.py`)
that times its update on synthetic data at its default arguments; it lives outside the
repository, in `../shared/peers/` (its README says how it was set up). This module finds it,
runs it at a batch size, sequence length and thread count, and reads its one line back.
"""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

NAME = "yusukeurakami-dreamer-pytorch"
DEFAULT = Path(__file__).resolve().parents[1].parent / "shared" / "peers" / NAME
_LINE = re.compile(r"median ([\d.]+) s, min ([\d.]+), max ([\d.]+), peak RSS ([\d.]+) GB")


class PeerMissing(RuntimeError):
    pass


def find(path: Path | None = None) -> Path:
    where = Path(path) if path is not None else DEFAULT
    if not (where / "update.py").is_file():
        raise PeerMissing(f"no peer at {where} (its update.py); pass --peer DIR or --skip peer")
    return where


def run_peer(where: Path, *, batch: int, length: int, threads: int, repeats: int) -> dict:
    """The median, min and max seconds of the peer's update after its 2 warm-up updates, and its
    peak RSS; float32, glibc's default allocator (what the peer runs with)."""
    cmd = [sys.executable, str(where / "update.py"), "--batch", str(batch), "--chunk", str(length),
           "--threads", str(threads), "--repeats", str(repeats)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    match = _LINE.search(out)
    if match is None:
        raise RuntimeError(f"the peer printed no timing line: {out!r}")
    median, low, high, rss = map(float, match.groups())
    return {"peer": NAME, "batch": batch, "length": length, "threads": threads, "repeats": repeats,
            "update_s": median, "min_s": low, "max_s": high, "peak_rss_gb": rss}
