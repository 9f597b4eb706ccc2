"""What the actor learns on a frozen world model, under an entropy weight and an initial std.

    python -m diagnostics.actor_only CKPT --entropy 1e-2 [--init-std 1] [--updates 300] [--seed 0]
        [--set model.actor_mean_scale=2 --set behavior.return_norm=false ...] [--keep-actor]

From a checkpoint (best one taken before the actor trained: its model and value have learned,
the actor is as initialised), a fresh actor with `behavior.actor_entropy` = `--entropy`, return
scaling on and, with `--init-std`, that `model.actor_init_std` (else the checkpoint's), trains for
`--updates` updates with the world model frozen and the value learning, on batches of the run's
own replay (the episodes the checkpoint had seen), drawn as the run drew them
(`train.cover_edges`). `--set KEY=VALUE` overrides any other setting of the checkpoint's config
(after the two above). `--keep-actor` trains the checkpoint's own actor instead (a run's
untrained actor, from a checkpoint before its warm-up ended: the weights the run's first actor
updates started from), so that the frozen model is the one difference from the run. Every 50
updates: the actor's std (pre-tanh), mean |action|, the fraction of saturated actions
(|a| > 0.99), the entropy estimate and the imagined return. If the actions it settles on do not
depend on the regulariser, the model, not the actor, decides the policy.
A diagnostic of docs/results.md.
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from dreaming_cli.agent.batch import Batch
from dreaming_cli.agent.behavior import frozen
from dreaming_cli.parts import build_agent
from dreaming_cli.config import from_dict, parse_overrides, set_value, validate
from dreaming_cli.replay import Replay
from dreaming_cli.training.checkpoint import load_checkpoint


def replay_as_seen(checkpoint: Path, episodes: int, action_dim: int) -> Replay:
    """The first `episodes` episode files of the checkpoint's run, in a folder of their own."""
    folder = Path(tempfile.mkdtemp(prefix="actor_only_"))
    for path in sorted((checkpoint.parents[1] / "episodes").glob("*.npz"))[:episodes]:
        shutil.copy(path, folder)
    replay = Replay(folder, action_dim=action_dim)
    replay.load()
    return replay


def agent_from_checkpoint(ckpt: dict, cfg, *, keep_actor: bool):
    """An agent of `cfg` with the checkpoint's world model and value, and its actor with
    `keep_actor`, else a fresh one (drawn from torch's generator as it stands)."""
    agent = build_agent(cfg, action_dim=int(ckpt["action_dim"]), device="cpu")
    kept = {k: v for k, v in ckpt["agent"].items() if "return_scale" not in k
            and (keep_actor or not k.startswith("behavior.actor."))}
    agent.load_state_dict(kept, strict=False)
    return agent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--entropy", type=float, required=True)
    parser.add_argument("--init-std", type=float, default=None,
                        help="the fresh actor's initial std (default: the checkpoint's)")
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep-actor", action="store_true",
                        help="the checkpoint's actor, not a fresh one")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    if args.keep_actor and args.init_std is not None:
        parser.error("--keep-actor keeps the checkpoint's actor and its initial std: no --init-std")
    torch.set_num_threads(1)
    ckpt = load_checkpoint(args.checkpoint)
    config = ckpt["config"]
    config["behavior"].update(actor_entropy=args.entropy, return_norm=True)
    if args.init_std is not None:
        config["model"]["actor_init_std"] = args.init_std
    cfg = from_dict(config)
    for key, value in parse_overrides(args.overrides).items():
        set_value(cfg, key, value)
    validate(cfg)
    label = " ".join([f"entropy {args.entropy:g}",
                      "the run's actor" if args.keep_actor else f"init std {cfg.model.actor_init_std:g}",
                      *args.overrides])
    torch.manual_seed(args.seed)
    agent = agent_from_checkpoint(ckpt, cfg, keep_actor=args.keep_actor)
    replay = replay_as_seen(args.checkpoint, int(ckpt["counters"]["episodes"]), int(ckpt["action_dim"]))
    rng, t = np.random.default_rng(args.seed), cfg.train
    rssm, reward = agent.world_model.rssm, agent.world_model.reward
    for update in range(args.updates + 1):
        batch = Batch.from_numpy(replay.sample(t.batch_size, t.seq_len, rng, cover_edges=t.cover_edges), "cpu")
        with torch.no_grad():
            post = agent.objective.loss(agent.world_model, batch).post
        start = post.map(lambda x: x.reshape(-1, x.shape[-1]))
        with frozen(agent.world_model, agent.behavior.value):
            imagined = agent.behavior.actor_loss(rssm, reward, start)
        agent._step("actor", imagined.loss)
        agent._step("value", agent.behavior.value_loss(imagined.feat, imagined.returns, imagined.weight))
        if update % 50 == 0:
            m = {k: float(v) for k, v in imagined.metrics.items()}
            std = float(agent._action_std(imagined.feat.detach()))
            print(f"{label} update {update:4d}: std {std:.3f} "
                  f"|a| {m['imagine/action_abs']:.2f} saturated {m['imagine/action_saturated']:.2f} "
                  f"entropy est. {m.get('imagine/entropy', float('nan')):.2f} "
                  f"imagined return {float(imagined.returns.mean()):.1f}", flush=True)


if __name__ == "__main__":
    main()
