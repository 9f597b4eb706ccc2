"""Which reacher targets a run's episodes reach, and whether its latent state knows the target.

    python -m diagnostics.reacher_targets RUN [--checkpoint CKPT] [--context 5]

Reacher's target is drawn anew for every episode (radius and angle around the arm's base), and
its reward is 1 only inside the target: an agent that has not learned to aim at the target
still scores on the episodes whose target lies where its fixed posture puts the fingertip. This
prints, for every episode in RUN's replay, the target's place read off the episode's first
frame (the centroid of the red target pixels, relative to the image centre, where the arm's
base is) beside the episode's return and mean action. With a checkpoint (default: the run's
latest) it also fits a ridge regression from the posterior features (after `--context` filtered
frames) to the target's (x, y) on half of the episodes and reports R² on the other half: ~1
where the representation holds the target's position, ~0 where it does not (ridge α = 100 on
standardised features: with a few dozen targets a weaker penalty fits noise). `--play N` plays
N fresh episodes of the checkpoint's evaluation policy (seeds 0..N−1) and prints each target's
distance from the base as the physics has it, beside the return and where the fingertip ended.
A diagnostic of docs/results.md.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from dreaming_cli.training.restore import restore_agent


def target_offset(image: np.ndarray) -> tuple[float, float] | None:
    """(x, y) of the red target's centroid from the image centre, in half-widths (y up)."""
    rgb = image.astype(np.int16)
    mask = (rgb[..., 0] > 150) & (rgb[..., 1] < 120) & (rgb[..., 2] < 120)
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return None
    half = image.shape[0] / 2
    return float((xs.mean() + 0.5 - half) / half), float((half - ys.mean() - 0.5) / half)


def fit_ridge(x_train, y_train, alpha: float = 100.0):
    """A ridge regression on features standardised on the train split, as a predictor."""
    mu, sd = x_train.mean(0), x_train.std(0) + 1e-6
    a1 = np.c_[(x_train - mu) / sd, np.ones(len(x_train))]
    w = np.linalg.solve(a1.T @ a1 + alpha * np.eye(a1.shape[1]), a1.T @ y_train)
    return lambda x: np.c_[(x - mu) / sd, np.ones(len(x))] @ w


def ridge_r2(x_train, y_train, x_test, y_test, alpha: float = 100.0) -> float:
    """R² on the test split of a ridge regression (features standardised on the train split)."""
    residual = ((fit_ridge(x_train, y_train, alpha)(x_test) - y_test) ** 2).sum()
    return float(1 - residual / ((y_test - y_test.mean(0)) ** 2).sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--context", type=int, default=5, help="frames filtered before the features are read")
    parser.add_argument("--play", type=int, default=0, help="fresh evaluation episodes to play and report")
    args = parser.parse_args()
    torch.set_num_threads(1)
    files = sorted((args.run / "episodes").glob("*.npz"))
    episodes = []
    print(f"{args.run}: {len(files)} episodes")
    print(" episode  return  target radius  target angle  mean action")
    for path in files:
        with np.load(path) as data:
            ep = {k: data[k] for k in ("image", "action", "reward")}
        offset = target_offset(ep["image"][0])
        if offset is None:
            continue
        ep["target"] = np.array(offset)
        episodes.append(ep)
        radius, angle = np.hypot(*offset), np.degrees(np.arctan2(offset[1], offset[0]))
        print(f" {path.stem[:6]}  {ep['reward'].sum():6.0f}  {radius:13.2f}  {angle:12.0f}  "
              f"{np.array2string(ep['action'][1:].mean(0), precision=2)}")
    checkpoint = args.checkpoint or args.run / "checkpoints" / "latest.pt"
    if not checkpoint.exists() or len(episodes) < 4:
        return
    restored = restore_agent(checkpoint, device=torch.device("cpu"))
    agent, cfg, ckpt = restored.agent, restored.cfg, restored.checkpoint
    wm = agent.world_model
    feats, targets = [], []  # every frame from `context` on; the target does not move
    with torch.no_grad():
        for ep in episodes:
            image = torch.as_tensor(ep["image"][None])
            action = torch.as_tensor(ep["action"][None], dtype=torch.float32)
            post, _ = wm.rssm.observe(wm.encoder(agent.objective.act_view(image)), action)
            feat = post.feat[0, args.context:].numpy()
            feats.append(feat)
            targets.append(np.repeat(ep["target"][None], len(feat), 0))
    folds = [list(range(0, len(episodes), 2)), list(range(1, len(episodes), 2))]
    scores = []
    for train, test in (folds, folds[::-1]):  # split by episode: no target is in both halves
        scores.append(ridge_r2(np.concatenate([feats[i] for i in train]), np.concatenate([targets[i] for i in train]),
                               np.concatenate([feats[i] for i in test]), np.concatenate([targets[i] for i in test])))
    print(f"{checkpoint} (step {int(ckpt['counters']['step'])}): target (x, y) from the posterior features "
          f"(frames {args.context}+ of every episode), ridge regression, R² on held-out episodes "
          f"(two folds): {np.mean(scores):.2f}")
    if args.play:
        play(agent, cfg, args.play)


def play(agent, cfg, episodes: int) -> None:
    """Fresh episodes of the evaluation policy; the target's and fingertip's places from the physics."""
    from dreaming_cli.envs import gl

    gl.select_gl_backend()
    from dreaming_cli.parts import env_from_config
    from dreaming_cli.training.episode import agent_policy, run_episode

    print(f"{episodes} fresh episodes, action {cfg.train.eval_action!r} (distances in metres; the arm "
          "reaches 0.24 from its base (two 0.12 links), the target counts within 0.06 of the fingertip)")
    print(" seed  return  target from base  fingertip from base  fingertip from target (end)")
    for seed in range(episodes):
        torch.manual_seed(seed)
        env = env_from_config(cfg, seed=seed)
        score = run_episode(env, agent_policy(agent, explore=False)).score
        physics = env.physics
        target = physics.named.data.geom_xpos["target", :2]
        finger = physics.named.data.geom_xpos["finger", :2]
        base = physics.named.data.xpos["arm", :2]  # the shoulder body
        print(f" {seed:4d}  {score:6.0f}  {np.linalg.norm(target - base):16.3f}  "
              f"{np.linalg.norm(finger - base):19.3f}  {np.linalg.norm(finger - target):27.3f}")


if __name__ == "__main__":
    main()
