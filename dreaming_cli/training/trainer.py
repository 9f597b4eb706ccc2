"""The training loop of docs/method.md §5: prefill, collect, train every `train_every` env steps,
evaluate, checkpoint. It is handed its parts (agent, env factory, replay, checkpoint folder,
logger; `commands/train.py` builds them from the config) and owns the schedule only. Run again
on the same parts, it resumes from the newest checkpoint.

Checkpoints are written between episodes, so a kill loses at most the episode under way (with
`envs` = N > 1, the N of a round); the replay keeps every finished episode on disk; metrics rows
after the resumed step are dropped.
"""
from __future__ import annotations

import contextlib
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import dm_env
import numpy as np
import torch
from rich.console import Console

from dreaming_cli.agent.agent import Agent, NonFiniteLossError, check_finite
from dreaming_cli.envs.factory import robot_model
from dreaming_cli.envs.parallel import BatchEnv, EnvSetFactory, EnvWorkers
from dreaming_cli.errors import UserError
from dreaming_cli.replay import Replay
from dreaming_cli.training import cost
from dreaming_cli.training.batches import BatchLoader
from dreaming_cli.training.checkpoint import CheckpointDir, load_checkpoint, restore_rng_states, rng_states
from dreaming_cli.training.episode import EpisodeBuilder, agent_policy, evaluate, run_episode
from dreaming_cli.training.metrics import MetricsLogger
from dreaming_cli.training.progress import SHORT, Progress
from dreaming_cli.training.restore import checkpoint_matches
from dreaming_cli.training.rounds import batch_agent_policy, evaluate_batched, run_round
from dreaming_cli.training.schedule import Schedule

EVAL_SEED_OFFSET = 10_000  # the evaluation env's seed is the run's + this (docs/method.md §8.14)


def worker_seed(*entropy: int) -> int:
    """The seed of a worker's env with `envs` > 1: the first 32-bit word of numpy's
    `SeedSequence(entropy)` (docs/method.md §8.14)."""
    return int(np.random.SeedSequence(list(entropy)).generate_state(1)[0])


class TrainingDiverged(UserError):
    """A loss became NaN/inf; the last good checkpoint is left untouched."""


@dataclass
class Counters:
    """Where the run is; saved in every checkpoint."""

    step: int = 0
    episodes: int = 0
    updates: int = 0
    next_train: int = 0
    next_eval: int = 0
    next_checkpoint: int = 0
    finished: bool = False

    @classmethod
    def start(cls, schedule: Schedule) -> "Counters":
        return cls(next_train=schedule.prefill, next_eval=schedule.eval_every,
                   next_checkpoint=schedule.checkpoint_every)


@dataclass
class Trainer:
    agent: Agent
    make_env: Callable[[int], dm_env.Environment]
    """seed -> a new env of the task: the evaluation env, and one per resumed training stretch."""
    replay: Replay
    checkpoints: CheckpointDir
    logger: MetricsLogger
    schedule: Schedule
    seed: int
    """Of the prefill actions and the replay sampling (numpy), and of the envs."""
    metadata: dict[str, Any] = field(default_factory=dict)
    """Plain values saved in every checkpoint beside the loop's own state (the config, ...)."""
    measure: Callable[[cost.Work, Console], cost.Rates | None] | None = None
    """Times the run before its first episode (and says what it will cost), or returns None
    where it decides not to; None: never measured, the ETA comes from the run's own timings."""
    envs: int = 1
    """Envs stepped together (docs/method.md §5): 1, one training env in this process, built by
    `make_env`, as is the evaluation env; N > 1, N of each kind, built by `make_envs`."""
    make_envs: EnvSetFactory | None = None
    """(training seeds, evaluation seeds) -> the envs of `envs` > 1; None: one worker process per
    env pair (`envs.parallel.EnvWorkers`) over `make_env`, which must then pickle."""
    graph: bool = False
    """Replay the updates as captured CUDA graphs (`train.graph`, agent/graph.py)."""

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.counters = Counters.start(self.schedule)
        self.eval_env: dm_env.Environment | None = None
        self.eval_envs: BatchEnv | None = None
        """The workers' evaluation envs while `run_training` has them (`envs` > 1)."""
        if self.envs == 1:
            self.eval_env = self.make_env(self.seed + EVAL_SEED_OFFSET)
            self.action_dim = self.eval_env.action_spec().shape[0]
            self.robot_model = robot_model(self.eval_env)
        else:  # the envs are the workers', started by `run_training`
            self.action_dim, self.robot_model = self.agent.action_dim, None
        self.pending: dict[str, list[torch.Tensor]] = {}
        self.clock = time.perf_counter()
        """When this process's training started: episode rows say the seconds since (`perf/elapsed_s`)."""
        s = self.schedule
        self.update = self.agent.update
        if self.graph:
            from dreaming_cli.agent.graph import GraphedUpdate

            self.update = GraphedUpdate(self.agent)
        self.batches = BatchLoader(self.replay, batch_size=s.batch_size, seq_len=s.seq_len,
                                   cover_edges=s.cover_edges, device=self.agent.device)
        self.last = {"train/return": float("nan"), "eval/return": float("nan")}

    # ---- state ---------------------------------------------------------------------------
    def payload(self) -> dict:
        return {
            **self.metadata,
            "counters": vars(self.counters).copy(),
            "agent": self.agent.state_dict(),
            "optimizers": self.agent.optimizer_state(),
            "rng": rng_states(self.rng),
            "robot_model": self.robot_model,
        }

    def restore(self, path: Path) -> None:
        ckpt = load_checkpoint(path)
        with checkpoint_matches(path, ckpt):
            self.agent.load_state_dict(ckpt["agent"])
            self.agent.load_optimizer_state(ckpt["optimizers"])
            restore_rng_states(ckpt["rng"], self.rng, cuda=self.agent.device.type == "cuda")
            self.counters = Counters(**ckpt["counters"])

    def save(self) -> Path:
        return self.checkpoints.save(self.counters.step, self.payload())

    def already_finished(self) -> bool:
        """The checkpoints hold a run that reached (at least) the schedule's `steps`."""
        latest = self.checkpoints.latest()
        if latest is None:
            return False
        counters = load_checkpoint(latest)["counters"]
        return bool(counters["finished"]) and counters["step"] >= self.schedule.steps

    # ---- the loop ------------------------------------------------------------------------
    def run_training(self, console=None) -> Counters:
        """Train to the schedule's `steps`, resuming what the checkpoints and the replay hold.
        The caller holds the run's lock (`RunDir.lock`), so no other process writes meanwhile."""
        s, c = self.schedule, self.counters
        self.clock = time.perf_counter()
        latest = self.checkpoints.latest()
        if latest is not None:
            self.restore(latest)
            c = self.counters
        restored_step, restored_finished = c.step, c.finished
        if restored_finished:  # a kill may have come between its save and its final_ link
            self.checkpoints.keep_final(latest, restored_step)
        self.replay.load()
        # Episodes finished after the checkpoint are kept, and the step counter follows them.
        c.step = max(c.step, self.replay.num_steps * s.action_repeat)
        c.episodes = max(c.episodes, self.replay.num_episodes)
        # An evaluation due at a kept episode ran: its row, written before the episode file, stays.
        c.next_eval = _past(c.next_eval, c.step, s.eval_every)
        c.finished = c.finished and c.step >= s.steps  # a larger --steps extends the run
        # Rows after the resumed step are redone; so is a final row whose checkpoint a kill lost.
        final_saved = restored_finished and restored_step == c.step
        self.logger.truncate_after(
            c.step, keep=lambda row: final_saved or row["step"] < c.step or "final" not in row)
        console = console or Console(stderr=True)

        def remaining() -> cost.Work:
            return cost.remaining_work(s, step=c.step, updates=c.updates, finished=c.finished)

        rates = self.measure(remaining(), console) if self.measure is not None else None
        with contextlib.ExitStack() as stack:
            collect = self._collector(stack, work=c.step < s.steps or not c.finished)
            progress = stack.enter_context(Progress(
                total=s.steps, start=c.step, remaining=remaining, tracker=cost.CostTracker(rates),
                console=console))
            while c.step < s.steps:
                collect(progress)
            if not c.finished:
                self._final(progress)
        return c

    def _collector(self, stack: contextlib.ExitStack, *, work: bool) -> Callable[[Progress], None]:
        """One turn of the loop: an episode on the training env, or with `envs` > 1 a round on
        the workers' envs, which are started here (where there is `work`) and stopped with
        `stack`. Training envs are built at every (re)start, seeded from the episodes so far."""
        episodes = self.counters.episodes
        if self.envs == 1:
            env = self.make_env((self.seed * 1_000_003 + episodes) % 2**32)
            return functools.partial(self._episode, env)
        if not work:
            return lambda progress: None
        make = self.make_envs or functools.partial(EnvWorkers, self.make_env)
        envs = stack.enter_context(make(
            [worker_seed(self.seed, i, episodes) for i in range(self.envs)],
            [worker_seed(self.seed + EVAL_SEED_OFFSET, i) for i in range(self.envs)]))
        self.robot_model, self.eval_envs = envs.info.robot_model, envs.eval
        stack.callback(setattr, self, "eval_envs", None)
        return functools.partial(self._round, envs.train)

    def _episode(self, env: dm_env.Environment, progress: Progress) -> None:
        s, c = self.schedule, self.counters
        explore = agent_policy(self.agent, explore=True)
        low = -np.ones(self.action_dim, np.float32)

        def policy(time_step, first):
            if c.step < s.prefill:
                return self.rng.uniform(low, -low).astype(np.float32)
            return explore(time_step, first)

        def on_step(time_step, action):
            random = c.step < s.prefill  # what `policy` decided on
            c.step += s.action_repeat
            progress.advance(c.step, random=random)
            if not (s.phase_after_episode and time_step.last()):
                self._train_due(progress, all_due=False)

        started = time.perf_counter()
        episode = run_episode(env, policy, on_step=on_step)
        fps = episode.length * s.action_repeat / (time.perf_counter() - started)
        self._episode_done(episode, c.step, fps, progress)
        self._train_due(progress, all_due=False)  # one due at the last step, with this episode in the replay
        self._checkpoint_if_due()

    def _round(self, envs: BatchEnv, progress: Progress) -> None:
        """With `envs` > 1: episodes on several envs at once (`rounds.run_round`), as many as
        the run still needs, under the rule of docs/method.md §5. The step counter advances by
        the envs stepped × the action repeat at every batched step; the training phases due
        run after a batched step; an episode's row and file come as it ends, the row at the env
        steps of the episodes ended so far, with the evaluation if that reaches one due; a
        checkpoint, when due, after the round, when no episode is under way."""
        s, c = self.schedule, self.counters
        count = min(envs.size, -(-(s.steps - c.step) // s.time_limit))
        explore = batch_agent_policy(self.agent, explore=True)
        first_step, started = c.step, time.perf_counter()
        ended_steps = c.step  # env steps of the episodes ended so far: no episode is under way

        def policy(images: np.ndarray, first: bool) -> np.ndarray:
            if c.step < s.prefill:
                return self.rng.uniform(-1, 1, (len(images), self.action_dim)).astype(np.float32)
            return explore(images, first)

        def on_step(stepped: int, ended: list[EpisodeBuilder], over: bool) -> None:
            nonlocal ended_steps
            random = c.step < s.prefill  # what `policy` decided on
            c.step += stepped * s.action_repeat
            progress.advance(c.step, random=random)
            fps = (c.step - first_step) / (time.perf_counter() - started)
            for episode in ended:
                ended_steps += episode.length * s.action_repeat
                self._episode_done(episode, ended_steps, fps, progress)
            self._train_due(progress, all_due=True)

        run_round(envs, count, policy, on_step=on_step)
        self._checkpoint_if_due()

    def _train_due(self, progress: Progress, *, all_due: bool) -> None:
        """The training phase due at the step counter, or with `all_due` every one due. One env
        runs one per env step, so that a resumed run whose counter is past several phases
        catches up one per step as the `cpu` preset's runs did; a batched step may pass several."""
        c = self.counters
        while c.step >= c.next_train and self.replay.num_episodes:
            progress.spent("update", *self._train_phase())
            c.next_train += self.schedule.train_every
            progress.update_info(self._info())
            if not all_due:
                return

    def _episode_done(self, episode: EpisodeBuilder, step: int, fps: float, progress: Progress) -> None:
        """An episode ended, at `step` env steps of ended episodes: its metrics row (with an
        evaluation if one is due at it), then its file. The row's `perf/elapsed_s` (seconds of
        this process's training so far) gives steady rates between rows, without the start-up
        (`benchmarks/end_to_end.steady_rate`)."""
        s, c = self.schedule, self.counters
        c.episodes += 1
        self.last["train/return"] = episode.score
        row = {"train/return": episode.score, "train/length": episode.length * s.action_repeat,
               "train/episodes": c.episodes, "replay/steps": self.replay.num_steps + episode.length,
               "perf/fps": fps, "perf/elapsed_s": time.perf_counter() - self.clock,
               "train/updates": c.updates}
        row.update(self._flush_pending())
        if step >= c.next_eval:
            row.update(self._evaluate(s.eval_episodes, progress))
            c.next_eval = _past(c.next_eval, step, s.eval_every)
        # The row before the episode file: a kill between them drops the row on resume (its step
        # is past the episodes on disk) rather than keeping an episode without its row.
        self.logger.log(step, row)
        self.replay.add_episode(episode.finish())
        progress.update_info(self._info())

    def _checkpoint_if_due(self) -> None:
        """Between episodes: the checkpoint holds the next one due, not its own step."""
        s, c = self.schedule, self.counters
        if c.step >= c.next_checkpoint:
            c.next_checkpoint = _past(c.next_checkpoint, c.step, s.checkpoint_every)
            if c.step < s.steps:  # the last one comes with the final evaluation
                self.save()

    def _final(self, progress: Progress) -> None:
        c = self.counters
        row = self._flush_pending()
        row.update(self._evaluate(self.schedule.final_eval_episodes, progress))
        row["final"] = 1.0
        self.logger.log(c.step, row)
        c.finished = True
        self.checkpoints.save(c.step, self.payload(), final=True)

    def _train_phase(self) -> tuple[int, float]:
        """One phase of updates; (how many, seconds). Each batch is sampled as soon as the update
        before it is queued (on CUDA, while it runs); the batches are the replay's draws in the
        same order as one sampled before each update. The phase's losses are checked at its end."""
        s, c = self.schedule, self.counters
        updates = s.phase_updates(c.updates)
        started = time.perf_counter()
        phase = []
        batch = self.batches.sample(self.rng)
        for i in range(updates):
            phase.append(self.update(
                batch, train_actor=s.trains_actor(c.updates), train_probe=s.trains_probe(c.updates)))
            c.updates += 1
            if i + 1 < updates:
                batch = self.batches.sample(self.rng)
        try:
            check_finite(phase)
        except NonFiniteLossError as exc:
            raise TrainingDiverged(
                f"Training diverged at env step {c.step}: {exc}. The last good "
                f"checkpoint was kept ({self.checkpoints.latest() or 'none written yet'})."
            ) from exc
        for metrics in phase:
            for key, value in metrics.items():
                self.pending.setdefault(key, []).append(value)
        elapsed = time.perf_counter() - started
        seconds_t = torch.tensor(elapsed / updates, device=self.agent.device)  # stacked with the metrics
        self.pending.setdefault("perf/update_s", []).append(seconds_t)
        return updates, elapsed

    def _flush_pending(self) -> dict[str, float]:
        """Means of the update metrics since the last row: one device sync per row."""
        if not self.pending:
            return {}
        keys = list(self.pending)
        means = torch.stack([torch.stack(self.pending[k]).mean() for k in keys]).tolist()
        self.pending.clear()
        row = dict(zip(keys, means))
        self.last.update(row)
        return row

    def _evaluate(self, episodes: int, progress: Progress) -> dict[str, float | list[float]]:
        started = time.perf_counter()
        if self.eval_envs is not None:
            returns = evaluate_batched(self.agent, self.eval_envs, episodes)
        else:
            returns = evaluate(self.agent, self.eval_env, episodes)
        progress.spent("policy", episodes * self.schedule.time_limit, time.perf_counter() - started)
        self.last["eval/return"] = float(np.mean(returns))
        return {"eval/return": float(np.mean(returns)), "eval/return_std": float(np.std(returns)),
                "eval/returns": returns}

    def _info(self) -> dict[str, float]:
        """The values the progress line shows."""
        return {k: self.last[k] for k in SHORT if k in self.last}


def _past(due: int, step: int, every: int) -> int:
    """`due` moved on by whole periods `every` until it lies after `step`."""
    while due <= step:
        due += every
    return due
