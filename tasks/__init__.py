"""Custom MJCF tasks of this project: UR5-reach and Connector-insert.

Each task module offers `make(random=None, **kwargs) -> dm_control.rl.control.Environment`,
`VERSION`, `DESCRIPTION`, `CAMERAS` (the views the agent's pixels are made of), `ACTION_DIM` and
a scripted `oracle_policy(physics)`. Both refuse a non-finite action (`refuse_non_finite`)
before it reaches their servo targets.

`TASKS` (name -> module) is built on first access: importing this package imports neither
dm_control, whose renderer fixes the GL backend when imported (so a program can choose one
first), nor `robot_descriptions`, which clones MuJoCo Menagerie when imported (only
`ur5_reach.make(robot="menagerie")` does that).
"""

from __future__ import annotations

import numpy as np


def __getattr__(name: str):
    if name == "TASKS":
        from dreaming_cli.tasks import connector_insert, ur5_reach

        tasks = {"ur5-reach": ur5_reach, "connector-insert": connector_insert}
        globals()["TASKS"] = tasks
        return tasks
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def refuse_non_finite(task: str, action) -> None:
    """A ValueError for a NaN or inf action, raised before the task touches its servo targets."""
    values = np.asarray(action, np.float64)
    if not np.isfinite(values).all():
        raise ValueError(f"{task} refuses a non-finite action {values}; nothing was changed")
