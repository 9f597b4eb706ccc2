"""A rich progress bar of env steps, steps/s, the ETA, last returns and key losses.

The ETA is `cost.seconds` of the work left at the rates the run has timed (or measured before
it started): updates count as much as env steps, from the first step on. The bar times env
steps itself, as the wall clock between two steps less what the trainer reports it spent on
updates and evaluations in between.

Off a terminal (CI, `nohup`, pipes) it prints one plain line per update instead, at most every
`quiet_every` seconds, so logs stay readable.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn
from rich.progress import Progress as RichProgress

from dreaming_cli.training import cost

SHORT = {"train/return": "train", "eval/return": "eval", "loss/model": "model",
         "loss/nce_0": "nce0", "loss/image": "img", "loss/actor": "actor"}


def _format(info: dict[str, float]) -> str:
    parts = [f"{SHORT.get(k, k)} {v:.1f}" for k, v in info.items() if not math.isnan(v)]
    return "  ".join(parts)


class Progress:
    def __init__(self, *, total: int, start: int, remaining: Callable[[], cost.Work],
                 tracker: cost.CostTracker | None = None, console: Console | None = None,
                 quiet_every: float = 30.0):
        self.console = console or Console(stderr=True)
        self.total, self.step = total, start
        self.remaining, self.tracker = remaining, tracker or cost.CostTracker()
        self.live = self.console.is_terminal
        self.quiet_every, self._last_print = quiet_every, 0.0
        self._t0, self._s0 = time.perf_counter(), start
        self._tick, self._reported = self._t0, 0.0
        self._last_text = ""
        self._bar = RichProgress(
            TextColumn("[bold]env steps"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[rate]:>6.0f} steps/s"), TextColumn("eta {task.fields[eta]}"),
            TextColumn("{task.fields[info]}"), console=self.console, disable=not self.live)
        self._task = self._bar.add_task("train", total=total, completed=start, rate=0.0,
                                        eta=self.eta_text, info="")

    def __enter__(self) -> "Progress":
        self._bar.__enter__()
        self._tick, self._reported = time.perf_counter(), 0.0
        return self

    def __exit__(self, *exc) -> None:
        self._bar.__exit__(*exc)
        if not self.live and self._last_text:
            self.console.print(f"step {self.step}/{self.total}  {self._last_text}", highlight=False,
                               soft_wrap=True)

    @property
    def rate(self) -> float:
        elapsed = time.perf_counter() - self._t0
        return (self.step - self._s0) / elapsed if elapsed > 0 else 0.0

    @property
    def eta(self) -> float | None:
        """Seconds left, or None until every kind of work left has a rate."""
        return cost.seconds(self.remaining(), self.tracker.rates)

    @property
    def eta_text(self) -> str:
        return cost.duration(self.eta)

    def advance(self, step: int, *, random: bool) -> None:
        """The env is at `step`, reached by random actions (the prefill) or the agent's."""
        now = time.perf_counter()
        collecting = max(0.0, now - self._tick - self._reported)
        self.tracker.add("random" if random else "policy", step - self.step, collecting)
        self._tick, self._reported, self.step = now, 0.0, step
        if self.live:
            self._bar.update(self._task, completed=step, rate=self.rate, eta=self.eta_text)

    def spent(self, kind: str, count: int, seconds: float) -> None:
        """Between two steps, `count` updates (kind "update") or evaluation env steps ("policy")
        took `seconds`; that time is not the next step's."""
        self.tracker.add(kind, count, seconds)
        self._reported += seconds

    def update_info(self, info: dict[str, float]) -> None:
        text = self._last_text = _format(info)
        if self.live:
            self._bar.update(self._task, info=text, rate=self.rate, eta=self.eta_text)
        elif time.perf_counter() - self._last_print >= self.quiet_every:
            self._last_print = time.perf_counter()
            self.console.print(f"step {self.step}/{self.total}  {self.rate:.0f} steps/s  "
                               f"eta {self.eta_text}  {text}", highlight=False, soft_wrap=True)
