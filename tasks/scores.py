"""Measure the random and oracle scores of the custom tasks (the numbers in docs/tasks.md).

    python -m dreaming_cli.tasks.scores [--episodes 10]

Random: actions uniform in [-1, 1] each env step. Oracle: the task's `oracle_policy`. Each
episode is 1000 env steps; episode i uses environment seed i, and the random policy its own
generator seeded with i, so the numbers reproduce exactly.
"""

from __future__ import annotations

import argparse

import numpy as np

from dreaming_cli.envs.gl import select_gl_backend


def episode_return(module, policy: str, seed: int) -> float:
    env = module.make(random=seed)
    action_spec = env.action_spec()
    rng = np.random.default_rng(seed)
    time_step, total = env.reset(), 0.0
    while not time_step.last():
        if policy == "oracle":
            action = module.oracle_policy(env.physics)
        else:
            action = rng.uniform(action_spec.minimum, action_spec.maximum, action_spec.shape)
        time_step = env.step(action)
        total += time_step.reward
    return total


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    args = parser.parse_args(argv)
    select_gl_backend()  # before dm_control is imported: its renderer fixes the backend
    from dreaming_cli.tasks import TASKS

    print("| task | version | random | oracle |")
    print("|---|---|---|---|")
    for name, module in TASKS.items():
        cells = []
        for policy in ("random", "oracle"):
            returns = [episode_return(module, policy, seed) for seed in range(args.episodes)]
            cells.append(f"{np.mean(returns):.1f} ± {np.std(returns):.1f} "
                         f"(min {np.min(returns):.1f}, max {np.max(returns):.1f})")
        print(f"| {name} | {module.VERSION} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
