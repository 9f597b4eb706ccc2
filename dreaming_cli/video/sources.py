"""Episodes to predict: the last ones of a run's replay, or fresh rollouts of the policy."""
from __future__ import annotations

import dm_env
import numpy as np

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
