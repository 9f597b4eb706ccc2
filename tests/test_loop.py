"""The training loop on an env of this file's own, drawn with numpy (no MuJoCo, no rendering):
the loop is handed built parts and owns the schedule only. Also: its schedule follows the
checkpointed counters, so a resumed run keeps the probe decoder's phase, and a checkpoint of the
old code resumes in it."""
from __future__ import annotations

import shutil
from pathlib import Path

import dm_env
import numpy as np
import pytest
import torch
from dm_env import specs

from dreaming_cli.parts import build_agent, schedule_from_config
from dreaming_cli.config import build_config, from_dict, to_dict
from dreaming_cli.replay import Replay
from dreaming_cli.training.checkpoint import CheckpointDir, load_checkpoint
from dreaming_cli.training.metrics import MetricsLogger, read_metrics
from dreaming_cli.training.run_dir import RunDir
from dreaming_cli.training.schedule import Schedule
from dreaming_cli.training.trainer import Counters, Trainer

FIXTURES = Path(__file__).parent / "fixtures" / "legacy"


class DotEnv(dm_env.Environment):
    """A white dot on a black line that the action pushes; reward 1 − |position|. 20 steps."""

    LENGTH = 20

    def __init__(self, seed: int, size: int):
        self.size, self.rng = size, np.random.default_rng(seed)
        self.position, self.t = 0.0, 0

    def _image(self) -> np.ndarray:
        image = np.zeros((self.size, self.size, 3), np.uint8)
        column = int((self.position + 1) / 2 * (self.size - 1))
        image[self.size // 2 - 2 : self.size // 2 + 2, column] = 255
        return image

    def reset(self) -> dm_env.TimeStep:
        self.position, self.t = float(self.rng.uniform(-1, 1)), 0
        return dm_env.restart({"image": self._image()})

    def step(self, action) -> dm_env.TimeStep:
        self.position = float(np.clip(self.position + 0.2 * float(action[0]), -1, 1))
        self.t += 1
        reward = 1.0 - abs(self.position)
        if self.t == self.LENGTH:
            return dm_env.truncation(reward, {"image": self._image()})
        return dm_env.transition(reward, {"image": self._image()})

    def observation_spec(self):
        return {"image": specs.BoundedArray((self.size, self.size, 3), np.uint8, 0, 255, name="image")}

    def action_spec(self):
        return specs.BoundedArray((1,), np.float32, -1.0, 1.0, name="action")


# Episodes of 20 agent steps = 40 counted env steps; phases of 2 updates from the second episode on.
SCHEDULE = Schedule(
    steps=160, prefill=40, train_every=40, train_steps=2, phase_after_episode=True, pretrain=0, actor_warmup=0,
    probe_every=3, batch_size=3, seq_len=6, cover_edges=False,
    action_repeat=2, eval_every=80, eval_episodes=1, final_eval_episodes=2, checkpoint_every=40,
    time_limit=40)


def run_loop(root: Path, cfg, schedule: Schedule, *, action_dim: int = 1, spy: list | None = None,
             **parts):
    torch.manual_seed(0)
    agent = build_agent(cfg, action_dim=action_dim, device="cpu")
    if spy is not None:
        update = agent.update

        def recording(batch, **flags):
            spy.append(flags)
            return update(batch, **flags)

        agent.update = recording
    run = RunDir(root)
    with MetricsLogger(run.root, tensorboard=False) as logger:
        trainer = Trainer(
            agent=agent, make_env=lambda seed: DotEnv(seed, cfg.render_size),
            replay=Replay(run.episodes, action_dim=action_dim), checkpoints=CheckpointDir(run.checkpoints),
            logger=logger, schedule=schedule, seed=cfg.seed, metadata={"config": to_dict(cfg)}, **parts)
        before = [p.detach().clone() for p in agent.world_model.parameters()]
        counters = trainer.run_training()
    moved = any(not torch.equal(a, p) for a, p in zip(before, agent.world_model.parameters()))
    return counters, moved


@pytest.fixture(scope="module")
def cfg():
    return build_config("smoke")


def test_the_loop_trains_on_an_env_that_mujoco_never_rendered(cfg, tmp_path):
    calls: list[dict] = []
    counters, moved = run_loop(tmp_path, cfg, SCHEDULE, spy=calls)
    assert (counters.step, counters.episodes, counters.finished) == (160, 4, True)
    assert counters.updates == len(calls) == 8 and moved  # phases at env steps 40, 80, 120, 160
    assert len(list((tmp_path / "episodes").glob("*.npz"))) == 4
    rows = read_metrics(tmp_path / "metrics.jsonl")
    assert [r["step"] for r in rows] == [40, 80, 120, 160, 160]
    assert all(np.isfinite(r["loss/model"]) for r in rows[1:4])
    assert rows[-1]["final"] == 1.0 and len(rows[-1]["eval/returns"]) == 2
    assert 0 < rows[-1]["eval/return"] <= DotEnv.LENGTH
    final = load_checkpoint(tmp_path / "checkpoints" / "latest.pt")
    assert final["counters"] == vars(counters) and final["config"] == to_dict(cfg)


@pytest.mark.parametrize("after, seen", [(True, [1, 2, 3, 4]), (False, [1, 1, 2, 3])])
def test_a_phase_due_at_an_episodes_end_trains_on_that_episode(cfg, tmp_path, monkeypatch, after, seen):
    """`train.phase_after_episode`: the phases due at env steps 40, 80, 120 and 160, each an
    episode's last step, run with that episode in the replay, as Dreamer v1's updates do. Off
    (the `cpu` preset's order), each runs before its episode's file: the first waits for the
    next episode's first step (the replay is empty at 40), and every later one lacks the newest."""
    replay_sizes: list[int] = []
    sample = Replay.sample_into

    def recording(self, *args, **kwargs):
        replay_sizes.append(self.num_episodes)
        return sample(self, *args, **kwargs)

    monkeypatch.setattr(Replay, "sample_into", recording)
    counters, _ = run_loop(tmp_path, cfg, Schedule(**{**vars(SCHEDULE), "phase_after_episode": after}))
    assert counters.updates == 8 and replay_sizes[::2] == replay_sizes[1::2] == seen  # 2 updates a phase
    rows = read_metrics(tmp_path / "metrics.jsonl")
    # A row is written as its episode ends: after its phase when that runs first, before it when after.
    assert [r["train/updates"] for r in rows[:4]] == ([0, 2, 4, 6] if after else [0, 4, 6, 8])


def test_a_resumed_run_keeps_the_probe_decoders_phase(cfg, tmp_path):
    """Every `probe_every`-th update of the run's count, not of the process's: 8 updates before
    the resume, so the next probe update is the 9th, not the first after it."""
    run_loop(tmp_path, cfg, SCHEDULE)
    calls: list[dict] = []
    counters, _ = run_loop(tmp_path, cfg, Schedule(**{**vars(SCHEDULE), "steps": 240}), spy=calls)
    assert counters.updates == 12
    assert [c["train_probe"] for c in calls] == [i % 3 == 0 for i in range(8, 12)]
    assert all(c["train_actor"] for c in calls)


def test_the_updates_sample_as_the_schedule_says(cfg, tmp_path, monkeypatch):
    """`train.cover_edges` reaches every batch the updates draw (the `cpu` preset has it on)."""
    asked: list[bool] = []
    sample = Replay.sample_into

    def recording(self, out, rng, *, cover_edges=False):
        asked.append(cover_edges)
        return sample(self, out, rng, cover_edges=cover_edges)

    monkeypatch.setattr(Replay, "sample_into", recording)
    counters, _ = run_loop(tmp_path, cfg, Schedule(**{**vars(SCHEDULE), "cover_edges": True}))
    assert len(asked) == counters.updates == 8 and all(asked)
    assert schedule_from_config(build_config("cpu")).cover_edges
    assert not schedule_from_config(build_config("paper")).cover_edges


def test_after_the_prefill_the_exploring_agent_collects_before_its_actor_trains(cfg, tmp_path, monkeypatch):
    """Past the prefill every episode is the exploring agent's, the actor's warm-up included
    (as in Dreamer v1, which has no warm-up but collects with its actor from the prefill on)."""
    schedule = Schedule(**{**vars(SCHEDULE), "actor_warmup": 4})
    asked: list[int] = []  # the updates done when the exploring agent was asked for an action
    init = Trainer.__post_init__

    def spying(self):
        init(self)
        act = self.agent.act

        def recording(images, state, *, explore):
            if explore:
                asked.append(self.counters.updates)
            return act(images, state, explore=explore)

        self.agent.act = recording

    monkeypatch.setattr(Trainer, "__post_init__", spying)
    counters, _ = run_loop(tmp_path, cfg, schedule)
    assert counters.finished and counters.updates == 8
    # episodes at env steps 0 (prefill), 40 (2 updates done: the actor not yet training), 80, 120
    assert len(asked) == 60 and min(asked) == 2  # the first phase came at the prefill's end
    rows = read_metrics(tmp_path / "metrics.jsonl")
    assert all(np.isfinite(r["train/return"]) for r in rows[:4])


def test_the_schedule_counts_updates_of_the_run():
    s = Schedule(**{**vars(SCHEDULE), "pretrain": 5, "actor_warmup": 4})
    assert [s.phase_updates(done) for done in (0, 5, 7)] == [5, 2, 2]
    assert [s.trains_actor(i) for i in range(3, 6)] == [False, True, True]
    assert [s.trains_probe(i) for i in range(7)] == [True, False, False, True, False, False, True]
    assert Counters.start(s) == Counters(next_train=40, next_eval=80, next_checkpoint=40)


def test_a_checkpoint_of_the_old_code_resumes_in_the_loop(tmp_path):
    """dreamer-nce's fixture (64-pixel images, one action): its counters, optimiser states and
    RNG states load, and the run goes on from its step, training at its next phase (300)."""
    shutil.copytree(FIXTURES, tmp_path / "checkpoints", ignore=lambda d, names: [
        n for n in names if n != "dreamer-nce.pt"])
    (tmp_path / "checkpoints" / "dreamer-nce.pt").rename(tmp_path / "checkpoints" / "step_000000200.pt")
    old = load_checkpoint(tmp_path / "checkpoints" / "step_000000200.pt")
    old_cfg = from_dict(old["config"])
    schedule = schedule_from_config(old_cfg)
    schedule = Schedule(**{**vars(schedule), "steps": 300, "final_eval_episodes": 1})
    counters, _ = run_loop(tmp_path, old_cfg, schedule)
    assert old["counters"]["step"] == 200 and old["counters"]["updates"] == 2
    # three episodes of 40 counted env steps; the old counters' next phase, at 300, trains twice
    assert (counters.step, counters.updates, counters.finished) == (320, 4, True)
