"""Bytes the replay holds per stored env step, against the raw uint8 image bytes."""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from dreaming_cli.replay import Replay


def replay_memory(*, episodes: int = 20, length: int = 500, size: int = 64, action_dim: int = 6) -> dict:
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        replay = Replay(Path(tmp), action_dim=action_dim)
        for _ in range(episodes):
            replay.add_episode({
                "image": rng.integers(0, 256, (length + 1, size, size, 3), dtype=np.uint8),
                "action": rng.uniform(-1, 1, (length + 1, action_dim)).astype(np.float32),
                "reward": rng.random(length + 1).astype(np.float32),
                "discount": np.ones(length + 1, np.float32),
            })
        frames = episodes * (length + 1)
        image_bytes = frames * size * size * 3
        return {"episodes": episodes, "frames": frames, "image_size": size,
                "held_bytes": replay.total_bytes, "image_bytes": image_bytes,
                "ratio": replay.total_bytes / image_bytes,
                "bytes_per_env_step": replay.total_bytes / (episodes * length * 2)}
