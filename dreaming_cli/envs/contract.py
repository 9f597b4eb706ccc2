"""What every task must do through `make_env`, checked on a real env: `dreaming tasks check NAME`.

The checks the built-in tasks get in the test suite (tests/test_env_contract.py), in a form a
user's own task can be put through: specs, a short episode, seeding, and bad actions.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import dm_env
import numpy as np

from dreaming_cli.envs.factory import make_env
from dreaming_cli.envs.wrappers import InvalidActionError

TIME_LIMIT, REPEAT, SIZE = 12, 3, 16
"""Short episodes (4 agent steps) of small images: the checks take seconds."""


@dataclasses.dataclass(frozen=True)
class Check:
    name: str
    passed: bool
    detail: str = ""


def _env(task: str, seed: int = 0) -> dm_env.Environment:
    return make_env(task, seed=seed, action_repeat=REPEAT, time_limit=TIME_LIMIT, image_size=SIZE,
                    fast_render=True)


def _episode(env: dm_env.Environment, actions: list[np.ndarray]) -> list[dm_env.TimeStep]:
    steps = [env.reset()]
    for action in actions:
        if steps[-1].last():
            break
        steps.append(env.step(action))
    return steps


def _specs(task: str) -> str:
    env = _env(task)
    spec = env.action_spec()
    if spec.dtype != np.float32 or np.any(spec.minimum != -1) or np.any(spec.maximum != 1):
        return f"action spec is {spec}, not float32 in [-1, 1]"
    image = env.observation_spec()["image"]
    if image.shape != (SIZE, SIZE, 3) or image.dtype != np.uint8:
        return f"image spec is {image.shape} {image.dtype}, not ({SIZE}, {SIZE}, 3) uint8"
    first = env.reset()
    image.validate(first.observation["image"])
    return ""


def _one_episode(task: str) -> str:
    env = _env(task)
    rng = np.random.default_rng(0)
    shape = env.action_spec().shape
    steps = _episode(env, [rng.uniform(-1, 1, shape).astype(np.float32) for _ in range(10)])
    if not steps[0].first() or not steps[-1].last():
        return f"an episode of {TIME_LIMIT} env steps did not go FIRST ... LAST"
    if len(steps) - 1 != math.ceil(TIME_LIMIT / REPEAT):
        return f"{len(steps) - 1} agent steps, not {math.ceil(TIME_LIMIT / REPEAT)}"
    bad = [s.reward for s in steps[1:] if not (isinstance(s.reward, float) and math.isfinite(s.reward))]
    return f"rewards that are not finite floats: {bad[:3]}" if bad else ""


def _seeding(task: str) -> str:
    shape = _env(task).action_spec().shape
    actions = list(np.random.default_rng(1).uniform(-1, 1, (5,) + shape).astype(np.float32))
    a, b = (_episode(_env(task, seed=7), actions) for _ in range(2))
    for i, (x, y) in enumerate(zip(a, b)):
        if x.reward != y.reward or not np.array_equal(x.observation["image"], y.observation["image"]):
            return f"two envs of seed 7 differ at agent step {i} under the same actions"
    return ""


def _bad_actions(task: str) -> str:
    env = _env(task)
    shape = env.action_spec().shape
    env.reset()
    for label, action in (("NaN", np.full(shape, np.nan, np.float32)),
                          ("the wrong shape", np.zeros(shape[0] + 1, np.float32))):
        try:
            env.step(action)
        except InvalidActionError:
            continue
        return f"an action of {label} was not refused"
    step = env.step(np.zeros(shape, np.float32))  # the env goes on as if nothing came
    return "" if step.mid() or step.last() else "after a refused action the next step was not MID"


CHECKS: dict[str, Callable[[str], str]] = {
    "specs: float32 actions in [-1, 1], uint8 images": _specs,
    "an episode: FIRST ... LAST at the time limit, finite rewards": _one_episode,
    "seeding: one seed, one episode": _seeding,
    "bad actions: refused, the env unchanged": _bad_actions,
}


def check_task(task: str) -> list[Check]:
    """Every check on `task`; an exception inside one is that check's failure."""
    out = []
    for name, check in CHECKS.items():
        try:
            problem = check(task)
        except Exception as exc:  # noqa: BLE001 - the task's code raised: that is the finding
            problem = f"raised {type(exc).__name__}: {exc}"
        out.append(Check(name, not problem, problem))
    return out
