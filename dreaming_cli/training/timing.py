"""Timing a run before it starts: an update and a few env steps at the run's own config, on an
agent and an env of their own, for `cost.describe` and the progress ETA (`cost.Rates`)."""
from __future__ import annotations

import time
from collections.abc import Callable

import dm_env
import numpy as np
import torch

from dreaming_cli.agent.agent import Agent
from dreaming_cli.agent.batch import Batch
from dreaming_cli.training.cost import Rates, Work
from dreaming_cli.training.episode import Policy, agent_policy

MEASURE_MIN_UPDATES = 1000
"""On the CPU, a run with at least this many updates to go is measured before its first episode
and its estimate printed. Shorter runs (the smoke preset, tests) start at once; their ETA shows
once the run has timed an update and some env steps itself."""
AGENT_STEPS = 8
"""Agent steps timed with random actions, and as many with the agent acting."""


def should_measure(device: torch.device, work: Work) -> bool:
    return device.type == "cpu" and work.updates >= MEASURE_MIN_UPDATES


def measure(agent_factory: Callable[[], Agent], env_factory: Callable[[], dm_env.Environment],
            *, batch_size: int, seq_len: int, action_repeat: int) -> Rates:
    """The second of two updates of a fresh agent on a synthetic batch of the run's size (its
    cost does not depend on the pixels; the first pays for first-time allocations, and the
    probe decoder's turn, which comes every `probe_every` updates), then `AGENT_STEPS`
    steps of a fresh env with random actions and as many with the agent acting. Inside
    `fork_rng`, on an agent and an env of their own: the run's parameters and random streams are
    untouched, and it trains as if unmeasured."""
    with torch.random.fork_rng(devices=[]):
        agent, env = agent_factory(), env_factory()
        spec = env.action_spec()
        size = env.observation_spec()["image"].shape[0]
        update_s = _time_update(agent, _synthetic_batch(batch_size, seq_len, size, spec.shape[0]))
        rng = np.random.default_rng(0)
        random_s = _time_steps(env, lambda ts, first: rng.uniform(-1, 1, spec.shape).astype(np.float32))
        policy_s = _time_steps(env, agent_policy(agent, explore=True))
        env.close()
    per_env_step = 1.0 / (AGENT_STEPS * action_repeat)
    return Rates(random_s * per_env_step, policy_s * per_env_step, update_s)


def _synthetic_batch(batch: int, length: int, size: int, action_dim: int) -> dict:
    rng = np.random.default_rng(0)
    return {"image": rng.integers(0, 256, (batch, length, size, size, 3), np.uint8),
            "action": rng.uniform(-1, 1, (batch, length, action_dim)).astype(np.float32),
            "reward": rng.uniform(0, 1, (batch, length)).astype(np.float32)}


def _time_update(agent: Agent, data: dict) -> float:
    batch = Batch.from_numpy(data, agent.device)
    agent.update(batch)  # warm-up, not timed
    started = time.perf_counter()
    agent.update(batch)
    return time.perf_counter() - started


def _time_steps(env: dm_env.Environment, policy: Policy) -> float:
    """Seconds of `AGENT_STEPS` agent steps after a reset (not timed)."""
    time_step, first = env.reset(), True
    started = time.perf_counter()
    for _ in range(AGENT_STEPS):
        time_step = env.step(policy(time_step, first))
        first = False
        if time_step.last():
            time_step, first = env.reset(), True
    return time.perf_counter() - started
