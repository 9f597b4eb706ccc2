"""The cost model behind `dreaming train`'s estimate and its progress ETA: the work a config
schedules, the rates measured before a run, and an ETA that counts the updates from the start."""
from __future__ import annotations

import dataclasses
import io

import pytest
import torch
from rich.console import Console

from dreaming_cli.parts import build_agent, built_trainer, env_from_config, schedule_from_config
from dreaming_cli.config import build_config
from dreaming_cli.training import cost, timing
from dreaming_cli.training.checkpoint import load_checkpoint
from dreaming_cli.training.progress import Progress
from dreaming_cli.training.run_dir import RunDir


@pytest.mark.parametrize("preset, updates", [("paper", 49_600), ("cpu", 150 + 70 * 50), ("smoke", 6)])
def test_scheduled_updates_of_the_presets(preset, updates):
    # paper: a phase of 100 at 5 000 env steps, then every 1 000 up to 500 000
    assert cost.scheduled_updates(schedule_from_config(build_config(preset))) == updates


def test_remaining_work_counts_prefill_acting_evaluation_and_updates():
    t = schedule_from_config(build_config("smoke"))  # 400 steps, prefill 200, eval every 200, episodes of 100
    assert cost.remaining_work(t, step=0, updates=0) == cost.Work(
        random_steps=200, policy_steps=200, eval_steps=(2 + 1) * 100, updates=6)
    assert cost.remaining_work(t, step=300, updates=4) == cost.Work(
        random_steps=0, policy_steps=100, eval_steps=(1 + 1) * 100, updates=2)
    assert cost.remaining_work(t, step=400, updates=6, finished=True) == cost.Work(0, 0, 0, 0)


def test_the_eta_counts_the_updates_from_the_first_prefill_step():
    """The paper preset on a slow CPU: prefill steps of a millisecond must not make 49 600
    updates of 10 s look like an hour."""
    t = schedule_from_config(build_config("paper"))
    state = {"step": 0, "updates": 0}

    def remaining():
        return cost.remaining_work(t, **state)

    measured = cost.Rates(random_step_s=0.001, policy_step_s=0.004, update_s=10.0)
    progress = Progress(total=t.steps, start=0, remaining=remaining,
                        tracker=cost.CostTracker(measured), console=Console(file=io.StringIO()))
    with progress:
        for step in range(2, 1002, 2):  # fast prefill steps, timed by the bar itself
            state["step"] = step
            progress.advance(step, random=True)
    assert progress.tracker.rates.random_step_s < 0.01
    assert progress.eta >= 49_600 * 10.0
    assert progress.eta_text.endswith(" days")

    unmeasured = Progress(total=t.steps, start=0, remaining=remaining, console=Console(file=io.StringIO()))
    unmeasured.advance(state["step"] + 2, random=True)
    assert unmeasured.eta is None and unmeasured.eta_text == "?"  # not the prefill's speed alone
    unmeasured.spent("update", 100, 600.0)
    unmeasured.spent("policy", 1000, 4.0)
    assert unmeasured.eta == pytest.approx(49_600 * 6.0, rel=0.01)


def test_describe_states_the_terms_and_points_to_the_cpu_preset():
    work = cost.Work(random_steps=5000, policy_steps=495_000, eval_steps=60_000, updates=49_600)
    lines = cost.describe(work, cost.Rates(0.002, 0.004, 9.8))
    assert lines[0] == ("estimated wall clock: 5.7 days = 49 600 updates × 9.8 s (measured now) + "
                        "560 000 env steps of collection and evaluation (37 min)")
    assert "--preset cpu" in lines[1]
    assert cost.describe(cost.Work(0, 1000, 0, 1000), cost.Rates(0.002, 0.004, 0.05)) == [
        "estimated wall clock: 54.0 s = 1 000 updates × 50.0 ms (measured now) + 1 000 env steps "
        "of collection and evaluation (4.0 s)"]
    assert cost.describe(cost.Work(0, 1000, 0, 1000), cost.Rates(0.002, 0.004, 0.05), envs=4)[0].endswith(
        "1 000 env steps of collection and evaluation (4.0 s with one env; less with train.envs=4)")


@pytest.mark.parametrize("seconds, text", [(0.0032, "3.2 ms"), (9.84, "9.8 s"), (725, "12 min"),
                                           (5 * 3600 + 190, "5 h 03 min"), (2.5 * 86400, "2.5 days"),
                                           (23.2 * 86400, "23 days"), (None, "?")])
def test_durations_read_as_people_say_them(seconds, text):
    assert cost.duration(seconds) == text


def test_measuring_leaves_the_runs_random_streams_alone():
    cfg = build_config("smoke")
    before = torch.get_rng_state()
    rates = timing.measure(lambda: build_agent(cfg, action_dim=1, device="cpu"),
                         lambda: env_from_config(cfg, seed=5), batch_size=4, seq_len=8,
                         action_repeat=cfg.env.action_repeat)
    assert torch.equal(torch.get_rng_state(), before)
    assert all(0 < value < 5 for value in dataclasses.astuple(rates))


def test_a_measured_run_trains_as_an_unmeasured_one(tmp_path, monkeypatch):
    """Same config, measured or not: the same updates, the same parameters."""
    cfg = build_config("smoke", {"train.steps": 200})  # the prefill and one phase of updates
    with built_trainer(cfg, RunDir(tmp_path / "plain")) as trainer:
        trainer.run_training(Console(file=io.StringIO()))
    monkeypatch.setattr(timing, "MEASURE_MIN_UPDATES", 1)
    out = io.StringIO()
    with built_trainer(cfg, RunDir(tmp_path / "measured")) as trainer:
        trainer.run_training(Console(file=out))
    assert "estimated wall clock: " in out.getvalue()
    plain, measured = (load_checkpoint(tmp_path / name / "checkpoints" / "latest.pt")
                       for name in ("plain", "measured"))
    assert plain["counters"] == measured["counters"]
    assert measured["counters"]["updates"] == cost.scheduled_updates(schedule_from_config(cfg)) == 2
    for key, value in plain["agent"].items():
        assert torch.equal(value, measured["agent"][key]), key
