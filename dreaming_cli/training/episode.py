"""Turning dm_env time steps into the replay's episode arrays, and running whole episodes."""
from __future__ import annotations

from typing import Callable

import dm_env
import numpy as np


class EpisodeBuilder:
    """Accumulates one episode in the replay's convention: action[t] led into image[t].

    Entry 0 is the FIRST step: a zero action, reward 0 and discount 1 (dm_env gives None for
    both, and the replay's arrays need numbers).
    """

    def __init__(self, first: dm_env.TimeStep, action_dim: int):
        if not first.first():
            raise ValueError(f"an episode starts with a FIRST step, got {first.step_type}")
        self.images = [first.observation["image"]]
        self.actions = [np.zeros(action_dim, np.float32)]
        self.rewards = [0.0]
        self.discounts = [1.0]

    def add(self, action: np.ndarray, time_step: dm_env.TimeStep) -> None:
        self.images.append(time_step.observation["image"])
        self.actions.append(np.asarray(action, np.float32))
        self.rewards.append(float(time_step.reward))
        self.discounts.append(float(time_step.discount))

    @property
    def score(self) -> float:
        return float(sum(self.rewards))

    @property
    def length(self) -> int:
        """Agent steps taken (transitions), not frames."""
        return len(self.images) - 1

    def finish(self) -> dict[str, np.ndarray]:
        return {
            "image": np.stack(self.images),
            "action": np.stack(self.actions),
            "reward": np.asarray(self.rewards, np.float32),
            "discount": np.asarray(self.discounts, np.float32),
        }


Policy = Callable[[dm_env.TimeStep, bool], np.ndarray]
"""(time_step, first) -> action; `first` resets the policy's recurrent state."""


def run_episode(
    env: dm_env.Environment, policy: Policy, *, on_step: Callable[[dm_env.TimeStep, np.ndarray], None] | None = None,
) -> EpisodeBuilder:
    """One whole episode; `on_step(time_step, action)` sees every step (for videos)."""
    time_step = env.reset()
    episode = EpisodeBuilder(time_step, env.action_spec().shape[0])
    first = True
    while not time_step.last():
        action = policy(time_step, first)
        first = False
        time_step = env.step(action)
        episode.add(action, time_step)
        if on_step is not None:
            on_step(time_step, action)
    return episode


BatchPolicy = Callable[[np.ndarray, bool], np.ndarray]
"""(images uint8 (N, H, W, 3), first) -> actions (N, A); `first` starts a round: the policy
forgets its recurrent state."""


def batch_agent_policy(agent, *, explore: bool) -> BatchPolicy:
    """The agent's policy over a batch of observations, holding their recurrent state."""
    state = None

    def policy(images: np.ndarray, first: bool) -> np.ndarray:
        nonlocal state
        if first:
            state = None
        actions, state = agent.act(images, state, explore=explore)
        return actions

    return policy


def agent_policy(agent, *, explore: bool) -> Policy:
    """The agent's policy as a `Policy` of one env: a batch of one."""
    batch = batch_agent_policy(agent, explore=explore)
    return lambda time_step, first: batch(time_step.observation["image"][None], first)[0]


def evaluate(agent, env: dm_env.Environment, episodes: int, *, explore: bool = False) -> list[float]:
    """Undiscounted returns of the evaluation action, no noise (docs/method.md §5); with
    `explore`, of the training episodes' policy instead (a sample plus exploration noise)."""
    policy = agent_policy(agent, explore=explore)
    return [run_episode(env, policy).score for _ in range(episodes)]
