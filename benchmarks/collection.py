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


def prefill(name: str, *, envs: int, rounds: int, time_limit: int, size: int = 64,
            fast_render: bool = False, seed: int = 0) -> dict:
    """Env steps/s of the training loop's prefill with `envs` envs: uniform random actions
    through the loop's own episode code (one env in this process: `run_episode`; N > 1 in
    worker processes: `run_round`), `rounds` episodes per env, action repeat 2. The episodes'
    arrays are built (`EpisodeBuilder.finish`), not written to disk. Starting the workers
    (spawn, imports, building the envs) is timed apart, as `start_s`."""
    from dreaming_cli.config import EnvConfig
    from dreaming_cli.envs import registry
    from dreaming_cli.envs.factory import EnvFactory
    from dreaming_cli.envs.parallel import EnvWorkers
    from dreaming_cli.parts import task_options
    from dreaming_cli.training.episode import run_episode
    from dreaming_cli.training.rounds import run_round

    info = registry.resolve(name)
    factory = EnvFactory(info.name, action_repeat=2, image_size=size, time_limit=time_limit,
                         fast_render=fast_render, task_kwargs=task_options(info, EnvConfig()))
    rng = np.random.default_rng(seed)
    started = time.perf_counter()
    steps = 0
    if envs == 1:
        env = factory(seed)
        shape = env.action_spec().shape
        start_s = time.perf_counter() - started
        begin, cpu = time.perf_counter(), cpu_seconds([])
        for _ in range(rounds):
            episode = run_episode(env, lambda ts, first: rng.uniform(-1, 1, shape).astype(np.float32))
            episode.finish()
            steps += episode.length * 2
        elapsed, cpu = time.perf_counter() - begin, cpu_seconds([]) - cpu
        env.close()
    else:
        with EnvWorkers(factory, [seed + i for i in range(envs)], [seed + 100 + i for i in range(envs)]) as workers:
            start_s = time.perf_counter() - started
            dim = workers.info.action_dim
            policy = lambda images, first: rng.uniform(-1, 1, (len(images), dim)).astype(np.float32)  # noqa: E731
            begin, cpu = time.perf_counter(), cpu_seconds(workers.pids)
            for _ in range(rounds):
                for episode in run_round(workers.train, envs, policy):
                    episode.finish()
                    steps += episode.length * 2
            elapsed, cpu = time.perf_counter() - begin, cpu_seconds(workers.pids) - cpu
    return {"task": info.name, "envs": envs, "env_steps": steps, "seconds": elapsed,
            "env_steps_per_s": steps / elapsed, "cpu_ms_per_env_step": 1000 * cpu / steps,
            "cores_used": cpu / elapsed,
            "start_s": start_s, "time_limit": time_limit, "size": size, "fast_render": fast_render}


def cpu_seconds(pids: list[int]) -> float:
    """CPU time (user + system) of this process and of the processes `pids` so far."""
    import os
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    total = own.ru_utime + own.ru_stime
    for pid in pids:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def prefill_side_by_side(name: str, *, envs: tuple[int, ...] = (1, 2), repeats: int = 3,
                         rounds: int = 2, time_limit: int = 200, size: int = 64,
                         fast_render: bool = False) -> dict:
    """`prefill` for each count of `envs`, interleaved `repeats` times (1, 2, 1, 2, ...), so that
    a load that comes and goes falls on each alike; the median rate of each, and each one's
    speed-up over the first."""
    import statistics

    runs: dict[int, list[dict]] = {n: [] for n in envs}
    for _ in range(repeats):
        for n in envs:
            runs[n].append(prefill(name, envs=n, rounds=rounds, time_limit=time_limit, size=size,
                                   fast_render=fast_render))
    rates = {n: statistics.median(r["env_steps_per_s"] for r in runs[n]) for n in envs}
    return {"task": name, "time_limit": time_limit, "size": size, "fast_render": fast_render,
            "repeats": repeats, "rates": rates,
            "speedup": {n: rates[n] / rates[envs[0]] for n in envs},
            "cpu_ms_per_env_step": {n: statistics.median(r["cpu_ms_per_env_step"] for r in runs[n])
                                    for n in envs},
            "cores_used": {n: statistics.median(r["cores_used"] for r in runs[n]) for n in envs},
            "start_s": {n: statistics.median(r["start_s"] for r in runs[n]) for n in envs},
            "runs": runs}
