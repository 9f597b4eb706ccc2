"""Episodes on N envs at once (`train.envs` > 1; docs/method.md §5).

A round starts one episode on each of the first `count` envs of a `BatchEnv`, then, step after
step, asks one policy for the actions of all N observations at once and steps every env whose
episode is still under way; it ends when every episode has ended. Every task's episodes end at
its time limit, so the envs of a round finish together; an env whose episode ends early waits
for the round's end, which keeps the rounds, and so the checkpoints between them, in step.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dreaming_cli.envs.parallel import BatchEnv
from dreaming_cli.training.episode import BatchPolicy, EpisodeBuilder, batch_agent_policy

OnStep = Callable[[int, list[EpisodeBuilder], bool], None]
"""(envs stepped, the episodes that ended at this step, whether the round is over)."""


def run_round(envs: BatchEnv, count: int, policy: BatchPolicy, *,
              on_step: OnStep | None = None) -> list[EpisodeBuilder]:
    """One episode on each of envs 0 .. count-1, all started together; their builders, by env."""
    indices = list(range(count))
    latest = envs.reset(indices)
    episodes = [EpisodeBuilder(time_step, envs.action_dim) for time_step in latest]
    active, first = list(indices), True
    while active:
        actions = np.asarray(policy(np.stack([ts.observation["image"] for ts in latest]), first))
        first = False
        results = envs.step({i: actions[i] for i in active})
        ended = []
        for i in active:
            latest[i] = results[i]
            episodes[i].add(actions[i], results[i])
            if results[i].last():
                ended.append(episodes[i])
        stepped = len(active)
        active = [i for i in active if not results[i].last()]
        if on_step is not None:
            on_step(stepped, ended, not active)
    return episodes


def evaluate_batched(agent, envs: BatchEnv, episodes: int) -> list[float]:
    """`episode.evaluate` on the `size` envs at once: rounds of up to `size` episodes, until
    `episodes` have run; their returns, round by round, in env order."""
    policy = batch_agent_policy(agent, explore=False)
    returns: list[float] = []
    while len(returns) < episodes:
        count = min(envs.size, episodes - len(returns))
        returns += [episode.score for episode in run_round(envs, count, policy)]
    return returns
