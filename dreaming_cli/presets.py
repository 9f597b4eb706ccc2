"""Named presets: the config values each one changes from the defaults (`paper`), with the reason
for each value beside it. `build_config` (dreaming_cli/config/overrides.py) applies them; a preset names
dotted keys, so a typo in one fails the first build (tests/test_config_cli.py builds every preset)."""
from __future__ import annotations

from typing import Any

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "cpu": {
        # A small model that learns on 2 CPU cores in 1-3 h, by the CPU (docs/results.md). The probe
        # decoder is off to halve the update; `dreaming video --openloop` fits one afterwards.
        "model.cnn_depth": 16,
        "model.deter": 100,
        "model.stoch": 20,
        "model.hidden": 100,
        "model.reward_units": 200,
        "model.value_units": 200,
        "model.actor_units": 200,
        "model.value_layers": 2,
        "model.actor_layers": 3,
        "objective.probe_decoder": False,
        # Action repeat 8 (PlaNet's for cartpole), not the paper's 2: one imagined step spans
        # 8 env steps, so H = 15 sees 1.2 s of physics instead of 0.3 s, and an hour's budget
        # goes to updates rather than rendering. Scores compare with random at the same repeat.
        "env.action_repeat": 8,
        "train.steps": 40_000,
        # 150 updates on the prefill data (the first phase's 50 and 100 more).
        "train.pretrain": 150,
        # The actor waits for 1000 updates (to ~14K env steps). Trained from the first update,
        # it chased the young model's errors to a constant saturated push within 100 updates,
        # at every repeat and discount tried, and tanh saturation made that permanent.
        "train.actor_warmup": 1000,
        "train.train_every": 500,
        "train.train_steps": 50,
        # The order the preset's results ran with: a phase due at an episode's end runs before
        # the episode is in the replay.
        "train.phase_after_episode": False,
        "train.batch_size": 16,
        "train.seq_len": 32,
        # Episodes' first frames in a batch as often as their middle ones: with Dreamer v1's
        # uniform starts, frame 0 was in 1/32 of a middle frame's sequences, and cartpole-balance
        # (decided while the pole is still up) stayed at random; with them it learned (591 against
        # random 273, docs/results.md).
        "train.cover_edges": True,
        "train.eval_every": 5000,
        "train.eval_episodes": 3,
        "train.checkpoint_every": 5000,
        # A young world model's value head extrapolates: with γ = 0.99 it bootstrapped itself to
        # 2.5× the largest true return and the actor chased its input gradient to a constant,
        # saturated action (docs/results.md). γ = 0.95 caps that amplification at 20×, not 100×.
        "behavior.discount": 0.95,
        # The order every cpu-preset result of docs/results.md ran with (the code's only one
        # then): the world model steps before the actor imagines. The paper preset has
        # Dreamer v1's `joint` order.
        "optim.update_order": "sequential",
    },
    "smoke": {
        # The whole loop in seconds, for tests. No shadows: rendering was most of a smoke run.
        "env.fast_render": True,
        "model.cnn_depth": 4,
        "model.deter": 16,
        "model.stoch": 4,
        "model.hidden": 16,
        "model.reward_units": 16,
        "model.value_units": 16,
        "model.actor_units": 16,
        "model.reward_layers": 1,
        "model.value_layers": 1,
        "model.actor_layers": 1,
        "env.time_limit": 100,
        "train.steps": 400,
        "train.prefill": 200,
        "train.train_every": 100,
        "train.train_steps": 2,
        "train.batch_size": 4,
        "train.seq_len": 8,
        "train.eval_every": 200,
        "train.eval_episodes": 1,
        "train.final_eval_episodes": 1,
        "train.checkpoint_every": 200,
        "behavior.horizon": 3,
    },
}
