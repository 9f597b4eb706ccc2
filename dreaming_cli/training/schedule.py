"""When the training loop does what (docs/method.md §5)."""
from __future__ import annotations

from dataclasses import dataclass

from dreaming_cli.config import Config


@dataclass(frozen=True)
class Schedule:
    """In env steps (action repeat included) and in updates; see `TrainConfig` for each field."""

    steps: int
    prefill: int
    train_every: int
    train_steps: int
    phase_after_episode: bool
    pretrain: int
    actor_warmup: int
    probe_every: int
    batch_size: int
    seq_len: int
    cover_edges: bool
    action_repeat: int
    eval_every: int
    eval_episodes: int
    final_eval_episodes: int
    checkpoint_every: int
    time_limit: int
    """Env steps of an episode (evaluation episodes included)."""

    @classmethod
    def from_config(cls, cfg: Config) -> "Schedule":
        t = cfg.train
        return cls(
            steps=t.steps, prefill=t.prefill, train_every=t.train_every, train_steps=t.train_steps,
            phase_after_episode=t.phase_after_episode,
            pretrain=t.pretrain, actor_warmup=t.actor_warmup,
            probe_every=cfg.objective.probe_every,
            batch_size=t.batch_size, seq_len=t.seq_len, cover_edges=t.cover_edges,
            action_repeat=cfg.env.action_repeat,
            eval_every=t.eval_every, eval_episodes=t.eval_episodes,
            final_eval_episodes=t.final_eval_episodes, checkpoint_every=t.checkpoint_every,
            time_limit=cfg.env.time_limit)

    def phase_updates(self, updates_done: int) -> int:
        """Updates of the training phase that starts after `updates_done` updates: `pretrain` for
        the first phase where it is set, else `train_steps`."""
        return self.pretrain if updates_done == 0 and self.pretrain > 0 else self.train_steps

    def trains_actor(self, update: int) -> bool:
        """Update `update` (the run's count, from 0) steps the actor: after the warm-up."""
        return update >= self.actor_warmup

    def trains_probe(self, update: int) -> bool:
        """Update `update` steps the probe decoder: every `probe_every`-th of the run's updates,
        so a resumed run keeps the phase."""
        return update % self.probe_every == 0

