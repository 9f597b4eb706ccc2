"""When the training loop does what (docs/method.md §5)."""
from __future__ import annotations

from dataclasses import dataclass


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

