"""A rich progress bar of env steps, steps/s, last returns and key losses.

Off a terminal (CI, `nohup`, pipes) it prints one plain line per update instead, at most every
`quiet_every` seconds, so logs stay readable.
"""
from __future__ import annotations

import math
import time

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn
from rich.progress import Progress as RichProgress

SHORT = {"train/return": "train", "eval/return": "eval", "loss/model": "model",
         "loss/nce_0": "nce0", "loss/image": "img", "loss/actor": "actor"}


def _format(info: dict[str, float]) -> str:
    parts = [f"{SHORT.get(k, k)} {v:.1f}" for k, v in info.items() if not math.isnan(v)]
    return "  ".join(parts)


class Progress:
    def __init__(self, *, total: int, start: int, console: Console | None = None, quiet_every: float = 30.0):
        self.console = console or Console(stderr=True)
        self.total, self.step = total, start
        self.live = self.console.is_terminal
        self.quiet_every, self._last_print = quiet_every, 0.0
        self._t0, self._s0 = time.perf_counter(), start
        self._last_text = ""
        self._bar = RichProgress(
            TextColumn("[bold]env steps"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[rate]:>6.0f} steps/s"), TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"), console=self.console, disable=not self.live)
        self._task = self._bar.add_task("train", total=total, completed=start, rate=0.0, info="")

    def __enter__(self) -> "Progress":
        self._bar.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self._bar.__exit__(*exc)
        if not self.live and self._last_text:
            self.console.print(f"step {self.step}/{self.total}  {self._last_text}", highlight=False)

    @property
    def rate(self) -> float:
        elapsed = time.perf_counter() - self._t0
        return (self.step - self._s0) / elapsed if elapsed > 0 else 0.0

    def advance(self, step: int) -> None:
        self.step = step
        if self.live:
            self._bar.update(self._task, completed=step, rate=self.rate)

    def update_info(self, info: dict[str, float]) -> None:
        text = self._last_text = _format(info)
        if self.live:
            self._bar.update(self._task, info=text, rate=self.rate)
        elif time.perf_counter() - self._last_print >= self.quiet_every:
            self._last_print = time.perf_counter()
            self.console.print(f"step {self.step}/{self.total}  {self.rate:.0f} steps/s  {text}",
                               highlight=False)
