"""Atomic video and image files: a reader sees the old file or the whole new one, never half.

An mp4 is streamed frame by frame into a hidden temp file beside the target ('.<name>.<hex>.tmp.mp4':
ffmpeg picks the container from the suffix), fsync'd, then renamed over the target. On any error,
Ctrl-C included, the temp file is removed.
"""
from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path

import numpy as np

from dreaming_cli import fileio
from dreaming_cli.video.frames import pad_to_multiple

MACRO_BLOCK = 16
"""H.264 wants sides that are multiples of 16; frames are padded up to them (never scaled)."""


class VideoWriter:
    """`with VideoWriter(path, fps) as video: video.append(frame)`; the file appears on exit.

    Every frame must have the shape of the first (after padding to MACRO_BLOCK).
    """

    def __init__(self, path: str | os.PathLike[str], *, fps: float):
        self.path = Path(path)
        self.fps = fps
        self.frames = 0
        self.shape: tuple[int, ...] | None = None
        self._tmp = self.path.with_name(f".{self.path.name}.{secrets.token_hex(4)}.tmp.mp4")
        self._writer = None

    def __enter__(self) -> "VideoWriter":
        import imageio.v2 as imageio

        self._writer = imageio.get_writer(
            self._tmp, format="FFMPEG", mode="I", fps=self.fps, codec="libx264", quality=8,
            macro_block_size=MACRO_BLOCK, ffmpeg_log_level="error")
        return self

    def append(self, frame: np.ndarray) -> None:
        frame = pad_to_multiple(np.ascontiguousarray(frame, np.uint8), MACRO_BLOCK)
        if self.shape is None:
            self.shape = frame.shape
        elif frame.shape != self.shape:
            raise ValueError(f"frame {self.frames} is {frame.shape}, the video is {self.shape}")
        self._writer.append_data(frame)
        self.frames += 1

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self._writer.close()
            if exc_type is None:
                if self.frames == 0:
                    raise ValueError(f"no frames were written to {self.path}")
                with open(self._tmp, "rb") as f:
                    os.fsync(f.fileno())
                os.replace(self._tmp, self.path)
                fileio.fsync_dir(self.path.parent)
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._tmp)


def write_png(path: str | os.PathLike[str], image: np.ndarray) -> None:
    """Write a uint8 (H, W, 3) image as a PNG, atomically."""
    import imageio.v3 as iio

    data = iio.imwrite("<bytes>", np.ascontiguousarray(image, np.uint8), extension=".png")
    fileio.atomic_write(path, lambda f: f.write(data))
