"""What a Connector-insert policy does with the plug, read from the physics, episode by episode.

    python -m diagnostics.connector_play CKPT [--episodes 10] [--seed 0] [--explore]
    python -m diagnostics.connector_play CKPT --policy oracle   # the ceiling at the run's repeat
    python -m diagnostics.connector_play --preset cpu --policy random   # no checkpoint: a preset's env

The return alone does not say whether a policy aligns and fails to descend, descends off the hole
onto the rim, or inserts late. This plays fresh episodes through the run's own env pipeline
(action repeat, image size and time limit of the checkpoint's config) and prints, per episode:
the socket's offset from the plug's start, the misalignment at the end and its minimum, the
deepest insertion while aligned with the hole, and the share of agent steps with the plug fully
in. Distances in mm; the clearance is 0.5 mm per side, the hole 4 mm deep, full insertion 3.8 mm,
a plug on the rim 0. Depth counts only while aligned because a plug far off the socket can go
down beside it to the board (depth ~5 mm), which the reward's alignment factor zeroes.

`--policy oracle` plays the task's scripted expert (true state) told the action repeat, so
that one action held for R env steps lands the servo target on its goal: about what a policy
that decides every R env steps can reach. `--policy random`: uniform
actions, seeded per episode. Episode i uses env seed `--seed` + i for every policy, so the
sockets are the same for all three. A diagnostic of docs/results.md.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dreaming_cli.config import build_config
from dreaming_cli.tasks import connector_insert as task
from dreaming_cli.training.restore import restore_agent

MM = 1000.0


@dataclass
class EpisodeReport:
    seed: int
    score: float
    socket_offset_mm: float
    """Distance of the hole's axis from the plug's start, in the board's plane."""
    final_misalignment_mm: float
    min_misalignment_mm: float
    max_depth_mm: float
    """Deepest while within the alignment tolerance of the hole's axis; NaN if never aligned."""
    inserted_share: float
    """Agent steps with the plug aligned and at full insertion depth, over all agent steps."""


def play_episode(env, policy, seed: int) -> EpisodeReport:
    """One episode of `policy(time_step, first) -> action`, the plug read after every agent step."""
    from dreaming_cli.training.episode import run_episode

    misalignment, depth = [], []

    def on_step(time_step, action) -> None:
        misalignment.append(env.physics.misalignment())
        depth.append(env.physics.insertion_depth())

    episode = run_episode(env, policy, on_step=on_step)
    hole = env.physics.hole()[:2]  # the socket does not move within an episode
    depth, misalignment = np.array(depth), np.array(misalignment)
    aligned = misalignment <= task.ALIGN_TOLERANCE
    return EpisodeReport(
        seed=seed, score=episode.score, socket_offset_mm=float(np.linalg.norm(hole)) * MM,
        final_misalignment_mm=float(misalignment[-1]) * MM, min_misalignment_mm=float(misalignment.min()) * MM,
        max_depth_mm=float(depth[aligned].max()) * MM if aligned.any() else float("nan"),
        inserted_share=float(np.mean(aligned & (depth >= task.FULL_INSERTION))))


def scripted_policy(name: str, env, seed: int, action_repeat: int):
    if name == "oracle":
        return lambda time_step, first: task.oracle_policy(env.physics, action_repeat)
    rng = np.random.default_rng(seed)
    return lambda time_step, first: rng.uniform(-1.0, 1.0, size=task.ACTION_DIM)


def summary(reports: list[EpisodeReport]) -> str:
    scores = np.array([r.score for r in reports])
    inserted = sum(r.inserted_share > 0 for r in reports)
    aligned = sum(r.min_misalignment_mm <= task.ALIGN_TOLERANCE * MM for r in reports)
    return (f"return {scores.mean():.1f} ± {scores.std():.1f} over {len(reports)} episodes; "
            f"aligned with the hole at some step in {aligned}, fully inserted at some step in "
            f"{inserted}; mean final misalignment "
            f"{np.mean([r.final_misalignment_mm for r in reports]):.2f} mm")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path, nargs="?", help="a connector-insert checkpoint; its config's env")
    parser.add_argument("--preset", default=None, help="without a checkpoint: this preset's env (scripted policies)")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0, help="env seed of the first episode")
    parser.add_argument("--policy", choices=("agent", "oracle", "random"), default="agent")
    parser.add_argument("--explore", action="store_true", help="the agent's training policy, not its eval action")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from dreaming_cli.envs import gl

    gl.select_gl_backend()
    from dreaming_cli.parts import env_from_config
    from dreaming_cli.training.episode import agent_policy

    if (args.checkpoint is None) == (args.preset is None) or (args.preset and args.policy == "agent"):
        parser.error("give a checkpoint, or --preset with --policy oracle or random")
    if args.checkpoint is not None:
        restored = restore_agent(args.checkpoint, device=torch.device("cpu"))
        cfg, source = restored.cfg, str(args.checkpoint)
        if cfg.task != "connector-insert":
            parser.error(f"{args.checkpoint} is a {cfg.task} checkpoint, not connector-insert")
    else:
        cfg, source = build_config(args.preset, task="connector-insert"), f"preset {args.preset}"
    repeat = cfg.env.action_repeat
    what = (f"the agent at step {int(restored.checkpoint['counters']['step'])}"
            f"{' (exploring)' if args.explore else ''}" if args.policy == "agent" else args.policy)
    print(f"{source}: {what}, action repeat {repeat}, env seeds {args.seed}..{args.seed + args.episodes - 1}")
    print(" seed  return  socket offset  misalignment end / min  depth aligned  steps fully in")
    reports = []
    for seed in range(args.seed, args.seed + args.episodes):
        torch.manual_seed(seed)
        env = env_from_config(cfg, seed=seed)
        if args.policy == "agent":
            policy = agent_policy(restored.agent, explore=args.explore)
        else:
            policy = scripted_policy(args.policy, env, seed, repeat)
        r = play_episode(env, policy, seed)
        reports.append(r)
        depth = "never" if np.isnan(r.max_depth_mm) else f"{r.max_depth_mm:.2f} mm"
        print(f" {r.seed:4d}  {r.score:6.1f}  {r.socket_offset_mm:10.2f} mm  "
              f"{r.final_misalignment_mm:9.2f} / {r.min_misalignment_mm:.2f} mm  "
              f"{depth:>13}  {r.inserted_share:14.0%}")
    print(summary(reports))


if __name__ == "__main__":
    main()
