"""What a run costs: the work its config schedules and the seconds each unit of it takes.

The work is counted from the config (`remaining_work`): prefill env steps, env steps with the
agent acting, evaluation env steps, updates. The seconds per unit come from a measurement before
the run starts (`timing.measure`: an update, a few env steps) and then from the run itself
(`CostTracker`). The estimate `dreaming train` prints before a long CPU run and the progress
bar's ETA are both `seconds(work, rates)`, so the updates count from the first env step on: the
prefill's speed alone promised "33 h" for a paper-preset run whose updates take weeks.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from dreaming_cli.training.schedule import Schedule

LONG_S = 6 * 3600.0
"""An estimate above this suggests `--preset cpu`."""


@dataclass(frozen=True)
class Work:
    """What a run has left to do."""

    random_steps: int
    """Env steps of the prefill (uniform random actions)."""
    policy_steps: int
    """Env steps of training episodes with the agent acting."""
    eval_steps: int
    """Env steps of evaluation episodes (the final ones included)."""
    updates: int

    @property
    def env_steps(self) -> int:
        return self.random_steps + self.policy_steps + self.eval_steps


def scheduled_updates(t: Schedule) -> int:
    """Updates of a whole run: a phase when the prefill ends, then one every `train_every` env
    steps up to `steps`; the first phase has `pretrain` updates where that is set."""
    if t.steps < t.prefill:
        return 0
    phases = (t.steps - t.prefill) // t.train_every + 1
    return (t.pretrain or t.train_steps) + (phases - 1) * t.train_steps


def remaining_work(t: Schedule, *, step: int, updates: int, finished: bool = False) -> Work:
    """The work left once a run of schedule `t` is at env step `step` with `updates` done."""
    if finished:
        return Work(0, 0, 0, 0)
    evals = t.steps // t.eval_every - min(step, t.steps) // t.eval_every
    eval_episodes = evals * t.eval_episodes + t.final_eval_episodes
    return Work(
        random_steps=max(0, min(t.prefill, t.steps) - step),
        policy_steps=max(0, t.steps - max(step, t.prefill)),
        eval_steps=eval_episodes * t.time_limit,
        updates=max(0, scheduled_updates(t) - updates),
    )


@dataclass(frozen=True)
class Rates:
    """Seconds per unit of work; None where not known (yet)."""

    random_step_s: float | None = None
    policy_step_s: float | None = None
    """Per env step with the agent acting: its forward pass, the env step, the render."""
    update_s: float | None = None


def seconds(work: Work, rates: Rates) -> float | None:
    """Wall clock of `work` at `rates`; None while a rate that some of the work needs is unknown."""
    terms = [(work.random_steps, rates.random_step_s),
             (work.policy_steps + work.eval_steps, rates.policy_step_s),
             (work.updates, rates.update_s)]
    if any(count and rate is None for count, rate in terms):
        return None
    return float(sum(count * rate for count, rate in terms if count))


class CostTracker:
    """Rates from what this process has timed, each falling back on `prior` until timed."""

    def __init__(self, prior: Rates | None = None):
        self.prior = prior or Rates()
        self._sums = {"random": [0.0, 0], "policy": [0.0, 0], "update": [0.0, 0]}

    def add(self, kind: str, count: int, seconds: float) -> None:
        """`count` env steps (kind random or policy) or updates took `seconds`."""
        total = self._sums[kind]
        total[0] += seconds
        total[1] += count

    def _rate(self, kind: str, prior: float | None) -> float | None:
        spent, count = self._sums[kind]
        return spent / count if count else prior

    @property
    def rates(self) -> Rates:
        p = self.prior
        return Rates(self._rate("random", p.random_step_s), self._rate("policy", p.policy_step_s),
                     self._rate("update", p.update_s))


def describe(work: Work, rates: Rates, *, envs: int = 1) -> list[str]:
    """The lines `dreaming train` prints before a measured run (every rate known). The
    collection was timed on one env; with `envs` > 1 the line says so, and the progress bar's
    ETA uses the run's own rates once it has them."""
    updates_s = work.updates * rates.update_s
    collection_s = seconds(dataclasses.replace(work, updates=0), rates)
    total = updates_s + collection_s
    lines = [f"estimated wall clock: {duration(total)} = {count(work.updates)} updates × "
             f"{duration(rates.update_s)} (measured now) + {count(work.env_steps)} env steps "
             f"of collection and evaluation ({duration(collection_s)}"
             + (f" with one env; less with train.envs={envs})" if envs > 1 else ")")]
    if total > LONG_S:
        lines.append("that is long for a CPU: `--preset cpu` learns on 2 CPU cores in 1-3 h (by "
                     "the CPU: docs/results.md); the paper's preset is meant for a GPU")
    return lines


def count(n: int) -> str:
    return f"{n:,}".replace(",", " ")


def duration(s: float | None) -> str:
    """3.2 ms, 9.8 s, 12 min, 5 h 03 min, 2.5 days, 23 days; `?` for None."""
    if s is None:
        return "?"
    if s < 1:
        return f"{s * 1000:.1f} ms"
    if s < 60:
        return f"{s:.1f} s"
    if s < 3600:
        return f"{s / 60:.0f} min"
    if s < 48 * 3600:
        return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"
    days = s / 86400
    return f"{days:.1f} days" if days < 10 else f"{days:.0f} days"
