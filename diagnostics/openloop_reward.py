"""How far ahead a checkpoint's prior still predicts reward, on the episodes it was trained on.

    python -m diagnostics.openloop_reward CKPT [--batches 4] [--mean]

Sequences of the run's own replay are filtered to posteriors; from each posterior the prior is
rolled k = 0..H steps open loop with the actions the episode took, and the reward head's output
at step k is compared with the reward the env gave there: mean |error|, the same for a constant
guess (the batch's mean reward), and the correlation. Where the correlation has fallen to ~0, the
imagination of that many steps tells the actor nothing about its actions. `--mean` rolls the
prior's means instead of samples (what is lost to the prior's noise). A diagnostic of
docs/results.md; `diagnostics.model_ranking` asks the same of action sequences the replay lacks.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from dreaming_cli.parts import build_agent
from dreaming_cli.config import from_dict
from dreaming_cli.training.checkpoint import load_checkpoint

from diagnostics.actor_only import replay_as_seen


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--batches", type=int, default=4)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--mean", action="store_true", help="roll the prior's means, not samples")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    ckpt = load_checkpoint(args.checkpoint)
    cfg = from_dict(ckpt["config"])
    action_dim = int(ckpt["action_dim"])
    agent = build_agent(cfg, action_dim=action_dim, device="cpu")
    agent.load_state_dict(ckpt["agent"])
    agent.eval()
    wm, horizon = agent.world_model, cfg.behavior.horizon
    length = max(cfg.train.seq_len, horizon + 2)
    replay = replay_as_seen(args.checkpoint, int(ckpt["counters"]["episodes"]), action_dim)
    rng = np.random.default_rng(args.seed)
    error, guess, corr = (np.zeros(horizon + 1) for _ in range(3))
    with torch.no_grad():
        for _ in range(args.batches):
            data = replay.sample(args.batch_size, length, rng)
            action = torch.as_tensor(data["action"])
            reward = torch.as_tensor(data["reward"])
            post, _ = wm.rssm.observe(wm.encoder(agent.objective.act_view(torch.as_tensor(data["image"]))), action)
            starts = length - horizon
            state = post.map(lambda x: x[:, :starts].reshape(-1, x.shape[-1]))
            for k in range(horizon + 1):
                if k:
                    state = wm.rssm.img_step(state, action[:, k:k + starts].reshape(-1, action_dim))
                    if args.mean:
                        state = state._replace(stoch=state.mean)
                pred = wm.reward(state.feat).reshape(args.batch_size, starts)
                true = reward[:, k:k + starts]
                error[k] += (pred - true).abs().mean().item()
                guess[k] += (true - true.mean()).abs().mean().item()
                corr[k] += np.corrcoef(pred.flatten().numpy(), true.flatten().numpy())[0, 1]
    n = args.batches
    print(f"{args.checkpoint}: reward of the prior rolled k steps ({'means' if args.mean else 'samples'}), "
          f"{n} × {args.batch_size} sequences of its replay")
    print(" k  |error|  constant guess  correlation")
    for k in range(horizon + 1):
        print(f"{k:2d}  {error[k] / n:7.2f}  {guess[k] / n:14.2f}  {corr[k] / n:11.2f}")


if __name__ == "__main__":
    main()
