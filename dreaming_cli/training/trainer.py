"""The training loop of SPEC §5: prefill, collect, train every `train_every` env steps, evaluate,
checkpoint. Rerunning on the same run directory resumes from `checkpoints/latest.pt`.

Checkpoints are written between episodes, so a kill loses at most the episode under way; the
replay keeps every finished episode on disk; metrics rows after the resumed step are dropped.
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import dm_env
import numpy as np
import torch
from rich.console import Console

from dreaming_cli import fileio
from dreaming_cli.agent.agent import Agent, NonFiniteLossError, build_agent
from dreaming_cli.agent.world_model import Batch
from dreaming_cli.config import Config, to_dict
from dreaming_cli.envs.factory import make_env
from dreaming_cli.errors import UserError
from dreaming_cli.heap import retain_freed_memory
from dreaming_cli.replay import Replay
from dreaming_cli.training import cost, timing
from dreaming_cli.training.checkpoint import CheckpointDir, load_checkpoint, restore_rng_states, rng_states
from dreaming_cli.training.episode import agent_policy, run_episode
from dreaming_cli.training.metrics import MetricsLogger
from dreaming_cli.training.progress import Progress
from dreaming_cli.training.restore import checkpoint_matches
from dreaming_cli.training.run_dir import RunDir

EVAL_SEED_OFFSET = 10_000
MEASURE_SEED_OFFSET = 20_000


class TrainingDiverged(UserError):
    """A loss became NaN/inf; the last good checkpoint is left untouched."""


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"--device {name} was asked for but no CUDA device is available")
    return torch.device(name)


def env_from_config(cfg: Config, *, seed: int) -> dm_env.Environment:
    kwargs = {"robot": cfg.env.robot} if cfg.task.startswith("ur5") else {}
    return make_env(
        cfg.task, seed=seed, action_repeat=cfg.env.action_repeat, image_size=cfg.render_size,
        time_limit=cfg.env.time_limit, fast_render=cfg.env.fast_render, task_kwargs=kwargs)


def robot_model(env: dm_env.Environment) -> str | None:
    task = getattr(env, "task", None)
    return getattr(task, "robot_model", None)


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
    def start(cls, cfg: Config) -> "Counters":
        t = cfg.train
        return cls(next_train=t.prefill, next_eval=t.eval_every, next_checkpoint=t.checkpoint_every)


def evaluate(agent: Agent, env: dm_env.Environment, episodes: int) -> list[float]:
    """Undiscounted returns of the mean action, no noise (SPEC §5)."""
    policy = agent_policy(agent, explore=False)
    return [run_episode(env, policy).score for _ in range(episodes)]


@dataclass
class Trainer:
    cfg: Config
    run: RunDir
    agent: Agent = field(init=False)

    def __post_init__(self) -> None:
        cfg = self.cfg
        self.device = resolve_device(cfg.device)
        if cfg.train.threads:
            torch.set_num_threads(cfg.train.threads)
        if cfg.train.retain_freed_memory and self.device.type == "cpu":
            retain_freed_memory()
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.counters = Counters.start(cfg)
        self.eval_env = env_from_config(cfg, seed=cfg.seed + EVAL_SEED_OFFSET)
        self.action_dim = self.eval_env.action_spec().shape[0]
        self.agent = build_agent(cfg, action_dim=self.action_dim, device=self.device)
        self.replay = Replay(self.run.episodes, action_dim=self.action_dim)
        self.checkpoints = CheckpointDir(self.run.checkpoints, keep=cfg.train.keep_checkpoints or None)
        self.pending: dict[str, list[torch.Tensor]] = {}
        self.last = {"train/return": float("nan"), "eval/return": float("nan")}

    # ---- state ---------------------------------------------------------------------------
    def payload(self) -> dict:
        return {
            "counters": vars(self.counters).copy(),
            "agent": self.agent.state_dict(),
            "optimizers": self.agent.optimizer_state(),
            "rng": rng_states(self.rng),
            "config": to_dict(self.cfg),
            "action_dim": self.action_dim,
            "robot_model": robot_model(self.eval_env),
        }

    def restore(self, path: Path) -> None:
        ckpt = load_checkpoint(path)
        with checkpoint_matches(path, ckpt):
            self.agent.load_state_dict(ckpt["agent"])
            self.agent.load_optimizer_state(ckpt["optimizers"])
            restore_rng_states(ckpt["rng"], self.rng)
            self.counters = Counters(**ckpt["counters"])

    def save(self) -> Path:
        return self.checkpoints.save(self.counters.step, self.payload())

    def already_finished(self) -> bool:
        """The run directory holds a run that reached (at least) this config's `train.steps`."""
        latest = self.checkpoints.latest()
        if latest is None:
            return False
        counters = load_checkpoint(latest)["counters"]
        return bool(counters["finished"]) and counters["step"] >= self.cfg.train.steps

    # ---- the loop ------------------------------------------------------------------------
    def run_training(self, console=None) -> Counters:
        """Train to `train.steps`, resuming what the run directory holds. The caller holds the
        run's lock (`RunDir.lock`), so no other process writes these folders meanwhile."""
        cfg, c = self.cfg, self.counters
        self._remove_stale_temp_files()
        latest = self.checkpoints.latest()
        if latest is not None:
            self.restore(latest)
            c = self.counters
        restored_step, restored_finished = c.step, c.finished
        self.replay.load()
        # Episodes finished after the checkpoint are kept, and the step counter follows them.
        c.step = max(c.step, self.replay.num_steps * cfg.env.action_repeat)
        c.episodes = max(c.episodes, self.replay.num_episodes)
        # An evaluation due at a kept episode ran: its row, written before the episode file, stays.
        c.next_eval = _past(c.next_eval, c.step, cfg.train.eval_every)
        c.finished = c.finished and c.step >= cfg.train.steps  # a larger --steps extends the run
        # Rows after the resumed step are redone; so is a final row whose checkpoint a kill lost.
        final_saved = restored_finished and restored_step == c.step
        logger = MetricsLogger(self.run.root)
        logger.truncate_after(
            c.step, keep=lambda row: final_saved or row["step"] < c.step or "final" not in row)
        console = console or Console(stderr=True)

        def remaining() -> cost.Work:
            return cost.remaining_work(cfg.train, time_limit=cfg.env.time_limit, step=c.step,
                                       updates=c.updates, finished=c.finished)

        tracker = cost.CostTracker(self._measure(remaining(), console))
        env = env_from_config(cfg, seed=(cfg.seed * 1_000_003 + c.episodes) % 2**32)
        progress = Progress(total=cfg.train.steps, start=c.step, remaining=remaining,
                            tracker=tracker, console=console)
        try:
            with progress:
                while c.step < cfg.train.steps:
                    self._episode(env, logger, progress)
                if not c.finished:
                    self._final(logger, progress)
        finally:
            logger.close()
        return c

    def _measure(self, work: cost.Work, console: Console) -> cost.Rates | None:
        """On the CPU, a run with `timing.MEASURE_MIN_UPDATES` or more to go first times an
        update and a few env steps (`timing.measure`), and prints what the whole of it will cost."""
        if not timing.should_measure(self.device, work):
            return None
        cfg, t = self.cfg, self.cfg.train
        console.print(f"{cost.count(work.updates)} updates to go on the CPU: timing two, and "
                      f"{2 * timing.AGENT_STEPS} agent steps ...", highlight=False, soft_wrap=True)
        # A compiled update would time the compilation; the CPU runs faster without it anyway.
        plain = dataclasses.replace(cfg, train=dataclasses.replace(t, compile=False))
        rates = timing.measure(
            lambda: build_agent(plain, action_dim=self.action_dim, device=self.device),
            lambda: env_from_config(cfg, seed=cfg.seed + MEASURE_SEED_OFFSET),
            batch_size=t.batch_size, seq_len=t.seq_len, action_repeat=cfg.env.action_repeat)
        for line in cost.describe(work, rates):
            console.print(line, highlight=False, soft_wrap=True)  # one line in a log too
        return rates

    def _remove_stale_temp_files(self) -> None:
        """Temp files of a killed run, whatever their age: under the run's lock none is live.
        (The root's other temp files may be a live `dreaming eval --json`'s: they age out.)"""
        for folder in (self.run.episodes, self.run.checkpoints):
            fileio.cleanup_temp_files(folder, min_age_s=0)
        ours = (self.run.config.name, self.run.metrics.name, fileio.WRITE_PROBE)
        fileio.cleanup_temp_files(self.run.root, min_age_s=0, targets=ours)
        fileio.cleanup_temp_files(self.run.root)

    def _episode(self, env: dm_env.Environment, logger: MetricsLogger, progress: Progress) -> None:
        cfg, c = self.cfg, self.counters
        explore = agent_policy(self.agent, explore=True)
        low = -np.ones(self.action_dim, np.float32)

        def policy(time_step, first):
            if c.step < cfg.train.prefill:
                return self.rng.uniform(low, -low).astype(np.float32)
            return explore(time_step, first)

        def on_step(time_step, action):
            random = c.step < cfg.train.prefill  # what `policy` decided on
            c.step += cfg.env.action_repeat
            progress.advance(c.step, random=random)
            if c.step >= c.next_train and self.replay.num_episodes:
                progress.spent("update", *self._train_phase())
                c.next_train += cfg.train.train_every
                progress.update_info(self._info())

        started = time.perf_counter()
        episode = run_episode(env, policy, on_step=on_step)
        fps = episode.length * cfg.env.action_repeat / (time.perf_counter() - started)
        c.episodes += 1
        self.last["train/return"] = episode.score
        row = {"train/return": episode.score, "train/length": episode.length * cfg.env.action_repeat,
               "train/episodes": c.episodes, "replay/steps": self.replay.num_steps + episode.length,
               "perf/fps": fps, "train/updates": c.updates}
        row.update(self._flush_pending())
        if c.step >= c.next_eval:
            row.update(self._evaluate(cfg.train.eval_episodes, progress))
            c.next_eval = _past(c.next_eval, c.step, cfg.train.eval_every)
        # The row before the episode file: a kill between them drops the row on resume (its step
        # is past the episodes on disk) rather than keeping an episode without its row.
        logger.log(c.step, row)
        self.replay.add_episode(episode.finish())
        progress.update_info(self._info())
        if c.step >= c.next_checkpoint:  # the checkpoint holds the next one due, not its own step
            c.next_checkpoint = _past(c.next_checkpoint, c.step, cfg.train.checkpoint_every)
            if c.step < cfg.train.steps:  # the last one comes with the final evaluation
                self.save()

    def _final(self, logger: MetricsLogger, progress: Progress) -> None:
        c = self.counters
        row = self._flush_pending()
        row.update(self._evaluate(self.cfg.train.final_eval_episodes, progress))
        row["final"] = 1.0
        logger.log(c.step, row)
        c.finished = True
        self.save()

    def _train_phase(self) -> tuple[int, float]:
        """One phase of updates; (how many, seconds)."""
        t = self.cfg.train
        first = self.counters.updates == 0 and t.pretrain > 0
        updates = t.pretrain if first else t.train_steps
        started = time.perf_counter()
        for _ in range(updates):
            data = self.replay.sample(t.batch_size, t.seq_len, self.rng)
            try:
                metrics = self.agent.update(Batch.from_numpy(data, self.device),
                                            train_actor=self.counters.updates >= t.actor_warmup)
            except NonFiniteLossError as exc:
                raise TrainingDiverged(
                    f"Training diverged at env step {self.counters.step}: {exc}. The last good "
                    f"checkpoint was kept ({self.checkpoints.latest() or 'none written yet'})."
                ) from exc
            self.counters.updates += 1
            for key, value in metrics.items():
                self.pending.setdefault(key, []).append(value)
        elapsed = time.perf_counter() - started
        seconds_t = torch.tensor(elapsed / updates, device=self.device)  # stacked with the device's metrics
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
        returns = evaluate(self.agent, self.eval_env, episodes)
        progress.spent("policy", episodes * self.cfg.env.time_limit, time.perf_counter() - started)
        self.last["eval/return"] = float(np.mean(returns))
        return {"eval/return": float(np.mean(returns)), "eval/return_std": float(np.std(returns)),
                "eval/returns": returns}

    def _info(self) -> dict[str, float]:
        keys = ("train/return", "eval/return", "loss/model", "loss/nce_0", "loss/image", "loss/actor")
        return {k: self.last[k] for k in keys if k in self.last}


def _past(due: int, step: int, every: int) -> int:
    """`due` moved on by whole periods `every` until it lies after `step`."""
    while due <= step:
        due += every
    return due


def save_config(cfg: Config, run: RunDir) -> None:
    text = json.dumps(to_dict(cfg), indent=2).encode()
    fileio.atomic_write(run.config, lambda f: f.write(text))
