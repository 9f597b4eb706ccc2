"""Bytes the replay holds per stored env step, against the raw uint8 image bytes.

    python -m benchmarks.replay_memory [--episodes 20] [--retain]

`--retain` first applies `train.retain_freed_memory` (as CPU training does), to compare the
process's resident growth with the bytes the replay holds under it.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from dreaming_cli.replay import Replay


def replay_memory(*, episodes: int = 20, length: int = 500, size: int = 64, action_dim: int = 6) -> dict:
    rng = np.random.default_rng(0)
    rss_before = resident_bytes()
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
                "bytes_per_env_step": replay.total_bytes / (episodes * length * 2),
                "rss_growth_bytes": resident_bytes() - rss_before}


def resident_bytes() -> int:
    """This process's resident set now (Linux)."""
    return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def main() -> None:
    import argparse
    import json

    from dreaming_cli.heap import retain_freed_memory

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--retain", action="store_true", help="apply train.retain_freed_memory first")
    args = parser.parse_args()
    retained = retain_freed_memory() if args.retain else False
    print(json.dumps({**replay_memory(episodes=args.episodes), "retain_freed_memory": retained}))


if __name__ == "__main__":
    main()
