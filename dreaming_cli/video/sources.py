"""Episodes to predict: the last ones of a run's replay (its own or another run's of the same
task), or fresh rollouts of the policy."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import dm_env
import numpy as np
import torch
import torch.nn.functional as F

from dreaming_cli.agent.agent import Agent
from dreaming_cli.errors import UserError
from dreaming_cli.replay import Replay
from dreaming_cli.training.episode import agent_policy, run_episode
from dreaming_cli.training.run_dir import RunDir

Episode = dict[str, np.ndarray]


def load_replay(run: RunDir | None, *, action_dim: int) -> Replay:
    """Every episode of the run's `episodes/` folder, in memory."""
    if run is None or not run.episodes.is_dir():
        where = run.episodes if run is not None else "<run>/episodes (the checkpoint is not in a run)"
        raise UserError(f"No replay episodes at {where}")
    replay = Replay(run.episodes, action_dim=action_dim)
    replay.load()
    if replay.num_episodes == 0:
        raise UserError(f"No readable episodes in {run.episodes}")
    return replay


def other_replay(path: Path, *, task: str, action_dim: int) -> Replay:
    """The episodes of another run of `task`: its run directory, or a folder of episode files.

    For open-loop predictions of several checkpoints on the same frames (`--episodes-from`)."""
    folder = path / "episodes" if (path / "episodes").is_dir() else path
    if not folder.is_dir():
        raise UserError(f"--episodes-from: {path} is not a run directory or a folder of episodes")
    config = (folder.parent if folder.name == "episodes" else folder) / "config.json"
    if config.is_file():
        try:
            other = json.loads(config.read_text()).get("task")
        except (OSError, ValueError) as exc:
            raise UserError(f"--episodes-from: cannot read {config}: {exc}") from exc
        if other and other != task:
            raise UserError(f"--episodes-from: {path} is a run of {other}; the checkpoint's task is {task}")
    replay = Replay(folder, action_dim=action_dim)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        replay.load()
    if replay.num_episodes == 0:
        why = f" ({caught[0].message})" if caught else ""
        raise UserError(f"--episodes-from: no readable episode of this task in {folder}{why}")
    return replay


def fit_frames(images: np.ndarray, size: int) -> np.ndarray:
    """uint8 frames (T, H, W, C) at `size`², antialiased; as they are when already that size.

    Another method's replay may hold other sizes: a cropping objective stores its renders at
    image_size + crop_pad (72²), the others at image_size (64²), of the same camera view."""
    if images.shape[1:3] == (size, size):
        return images
    frames = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float()
    resized = F.interpolate(frames, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return resized.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy()


def recorded_episodes(replay: Replay, count: int, *, min_frames: int) -> list[Episode]:
    """The last `count` episodes of the replay that have at least `min_frames` frames."""
    chosen = []
    for index in reversed(range(replay.num_episodes)):
        episode = replay.episode(index)
        if len(episode["image"]) >= min_frames:
            chosen.append(episode)
            if len(chosen) == count:
                break
    if not chosen:
        raise UserError(f"No episode in {replay.directory} has context + horizon = {min_frames} frames; "
                        "pass a smaller --context/--horizon")
    return chosen[::-1]


def fresh_episodes(agent: Agent, env: dm_env.Environment, count: int, *, min_frames: int) -> list[Episode]:
    """`count` new episodes of the policy's mean action."""
    episodes = [run_episode(env, agent_policy(agent, explore=False)).finish() for _ in range(count)]
    short = min(len(e["image"]) for e in episodes)
    if short < min_frames:
        raise UserError(f"An episode of this task has {short} frames, fewer than context + horizon = "
                        f"{min_frames}; pass a smaller --context/--horizon")
    return episodes
