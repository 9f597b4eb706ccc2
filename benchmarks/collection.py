"""Env steps per second: the full pipeline (random actions, and with the agent acting) against
raw dm_control stepping + rendering at the same image size, the floor the pipeline can reach."""
from __future__ import annotations

import time

import numpy as np


def raw_floor(name: str, *, size: int, agent_steps: int, repeat: int = 2) -> float:
    """dm_control alone: `repeat` physics steps and one render per agent step."""
    from dreaming_cli.envs import registry
    from dreaming_cli.envs.factory import make_env

    info = registry.resolve(name)
    env = make_env(name, seed=0, image_size=size)  # builds the same task; we bypass the wrappers
    inner = env
    while hasattr(inner, "_env"):
        inner = inner._env
    physics = inner.physics
    spec = inner.action_spec()
    rng = np.random.default_rng(0)
    inner.reset()
    camera = info.cameras
    start = time.perf_counter()
    for _ in range(agent_steps):
        low, high = (np.broadcast_to(b, spec.shape) for b in (spec.minimum, spec.maximum))
        action = rng.uniform(low, high).astype(np.float32)
        for _ in range(repeat):
            ts = inner.step(action)
            if ts.last():
                inner.reset()
        views = [physics.render(size, size, camera_id=c) for c in camera]
        if len(views) > 1:
            np.mean(views, axis=0).astype(np.uint8)
    return agent_steps * repeat / (time.perf_counter() - start)


def pipeline(name: str, *, size: int, agent_steps: int, agent=None) -> float:
    """make_env's pipeline; with `agent`, its policy picks every action as in training."""
    from dreaming_cli.envs.factory import make_env
    from dreaming_cli.training.episode import agent_policy

    env = make_env(name, seed=0, image_size=size)
    spec = env.action_spec()
    rng = np.random.default_rng(0)
    policy = agent_policy(agent, explore=True) if agent is not None else None
    time_step, first = env.reset(), True
    start = time.perf_counter()
    for _ in range(agent_steps):
        if policy is None:
            action = rng.uniform(-1, 1, spec.shape).astype(np.float32)
        else:
            action = policy(time_step, first)
        first = False
        time_step = env.step(action)
        if time_step.last():
            time_step, first = env.reset(), True
    return agent_steps * 2 / (time.perf_counter() - start)
