"""Scores of scripted policies on the bare tasks: the random and oracle numbers in docs/tasks.md.

    dreaming tasks score ur5-reach --policy oracle --episodes 20 [--action-repeat 8]
    python -m dreaming_cli.tasks.scores [--episodes 10] [--action-repeat 1]  # the docs' table

Random: actions uniform in the task's bounds. Oracle: the custom task's `oracle_policy`, from
the true state, told the action repeat. Each episode is 1000 env steps of the bare task (no
pixels); with action repeat R a policy decides every R env steps and its action is held in
between, as an agent's is. Episode i uses environment seed `seed + i`, and the random policy its
own generator seeded with the same number, so the numbers reproduce exactly.
"""

from __future__ import annotations

import argparse
import importlib

import numpy as np

from dreaming_cli.envs import registry
from dreaming_cli.envs.factory import load_task
from dreaming_cli.envs.gl import select_gl_backend
from dreaming_cli.errors import UserError

POLICIES = ("random", "oracle")


def score(name: str, policy: str, *, episodes: int, seed: int = 0,
          action_repeat: int = 1) -> list[float]:
    """Returns of `episodes` episodes of `policy` on task `name` (see the module docstring)."""
    info = registry.resolve(name)
    if policy not in POLICIES:
        raise UserError(f"Unknown policy {policy!r}. Policies: {', '.join(POLICIES)}")
    if policy == "oracle" and info.suite != "custom":
        raise UserError(f"{info.name} has no scripted oracle; ur5-reach and connector-insert have "
                        "one. Use --policy random")
    if action_repeat <= 0:
        raise UserError(f"--action-repeat must be positive, got {action_repeat}")
    return [episode_return(info, policy, seed + i, action_repeat) for i in range(episodes)]


def episode_return(info: registry.TaskInfo, policy: str, seed: int,
                   action_repeat: int = 1) -> float:
    env = load_task(info.name, seed=seed)
    spec = env.action_spec()
    oracle = importlib.import_module(info.module).oracle_policy if policy == "oracle" else None
    rng = np.random.default_rng(seed)
    time_step, total, env_steps = env.reset(), 0.0, 0
    while not time_step.last():
        if env_steps % action_repeat == 0:
            if oracle is not None:
                action = oracle(env.physics, action_repeat=action_repeat)
            else:
                action = rng.uniform(spec.minimum, spec.maximum, spec.shape)
        time_step = env.step(action)
        total += time_step.reward
        env_steps += 1
    return float(total)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--action-repeat", type=int, default=1)
    args = parser.parse_args(argv)
    select_gl_backend()  # before dm_control is imported: its renderer fixes the backend

    print("| task | version | random | oracle |")
    print("|---|---|---|---|")
    for name in ("ur5-reach", "connector-insert"):
        cells = []
        for policy in POLICIES:
            returns = score(name, policy, episodes=args.episodes,
                            action_repeat=args.action_repeat)
            cells.append(f"{np.mean(returns):.1f} ± {np.std(returns):.1f} "
                         f"(min {np.min(returns):.1f}, max {np.max(returns):.1f})")
        print(f"| {name} | {registry.resolve(name).version} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
