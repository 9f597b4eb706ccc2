"""Train a checkpoint's world model further under other objective settings, and save the result.

    python -m diagnostics.refit_model CKPT OUT.pt --updates 600 [--set objective.free_nats=0.5]...

Only the world model's optimiser steps (actor, value and probe untouched), on batches of the
episodes the checkpoint had seen, so `diagnostics.model_ranking OUT.pt` then says whether the
setting changes what the model predicts, before a whole training run is spent on it. A
diagnostic of docs/results.md.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from dreaming_cli.agent.batch import Batch
from dreaming_cli.parts import build_agent
from dreaming_cli.config import from_dict, parse_overrides, set_value, to_dict
from dreaming_cli.training.checkpoint import METADATA_KEYS, load_checkpoint, save_checkpoint

from diagnostics.actor_only import replay_as_seen


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--updates", type=int, default=600)
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    ckpt = load_checkpoint(args.checkpoint)
    cfg = from_dict(ckpt["config"])
    for key, value in parse_overrides(args.overrides).items():
        set_value(cfg, key, value)
    torch.manual_seed(args.seed)
    action_dim = int(ckpt["action_dim"])
    agent = build_agent(cfg, action_dim=action_dim, device="cpu")
    agent.load_state_dict(ckpt["agent"])
    agent.load_optimizer_state(ckpt["optimizers"])
    replay = replay_as_seen(args.checkpoint, int(ckpt["counters"]["episodes"]), action_dim)
    rng = np.random.default_rng(args.seed)
    for update in range(args.updates):
        batch = Batch.from_numpy(replay.sample(cfg.train.batch_size, cfg.train.seq_len, rng,
                                                  cover_edges=cfg.train.cover_edges), "cpu")
        loss = agent.objective.loss(agent.world_model, batch)
        agent._step("model", loss.total)
        if update % 100 == 0 or update == args.updates - 1:
            terms = {k.split("/")[-1]: round(float(v.detach()), 2) for k, v in loss.metrics.items()
                     if k.startswith("loss/kl") or k == "loss/reward"}
            print(f"update {update}: {terms}", flush=True)
    payload = {k: v for k, v in ckpt.items() if k not in METADATA_KEYS}
    payload.update(agent=agent.state_dict(), optimizers=agent.optimizer_state(), config=to_dict(cfg))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(args.out, payload)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
