"""Small dm_env wrappers, each one preprocessing step that rewrites the spec it changes.

The pipeline `factory.make_env` stacks, innermost first:

    task env -> TimeLimit -> ActionRepeat -> Pixels -> NormalizeActions -> FloatRewards
             -> CheckActions

`TimeLimit` sits under `ActionRepeat` because it counts env steps, so an episode may end in the
middle of a repeat; `Pixels` sits over it so that one frame is rendered per agent step.
`CheckActions` is outermost, so a refused action touches nothing underneath. The stack keeps
dm_env's contract (FIRST steps carry reward and discount None); the replay's 0 and 1 for them
are `training.episode`'s business.
Attributes a wrapper lacks (`physics`, `render`, `task`) are looked up on the env it wraps.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import dm_env
import numpy as np
from dm_env import specs

# dm_control reports an actuator without a control range as bounded by ±mujoco.mjMAXVAL.
_UNBOUNDED = 1e10


def positive_int(what: str, value: Any) -> int:
    """`value` if it is an integer ≥ 1 (not a bool, not a float), else a ValueError naming `what`."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{what} must be a positive integer, got {value!r}")
    return int(value)


class Wrapper(dm_env.Environment):
    """Forwards every call to the wrapped env; subclasses override what they change."""

    def __init__(self, env: dm_env.Environment):
        self._env = env

    def reset(self) -> dm_env.TimeStep:
        return self._env.reset()

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        return self._env.step(action)

    def observation_spec(self) -> Any:
        return self._env.observation_spec()

    def action_spec(self) -> specs.BoundedArray:
        return self._env.action_spec()

    def close(self) -> None:
        self._env.close()

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name == "_env":  # no recursion while unpickling / in __init__
            raise AttributeError(name)
        return getattr(self._env, name)


class TimeLimit(Wrapper):
    """Ends an episode after `env_steps` steps of the wrapped env: a truncation (LAST with the
    discount the env gave, as DMC's own time limit does). Stepping after LAST starts a new one."""

    def __init__(self, env: dm_env.Environment, env_steps: int):
        super().__init__(env)
        self._limit = positive_int("time limit (env steps)", env_steps)
        self._steps, self._ended = 0, True

    def reset(self) -> dm_env.TimeStep:
        self._steps, self._ended = 0, False
        return self._env.reset()

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        if self._ended:
            return self.reset()
        time_step = self._env.step(action)
        self._steps += 1
        if self._steps >= self._limit and not time_step.last():
            time_step = time_step._replace(step_type=dm_env.StepType.LAST)
        self._ended = time_step.last()
        return time_step


class ActionRepeat(Wrapper):
    """Repeats each action `repeat` times: rewards summed, discounts multiplied, and the repeat
    cut short when the episode ends."""

    def __init__(self, env: dm_env.Environment, repeat: int):
        super().__init__(env)
        self._repeat = positive_int("action repeat", repeat)

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        reward, discount = 0.0, 1.0
        for _ in range(self._repeat):
            time_step = self._env.step(action)
            if time_step.first():  # stepped past LAST: the env began a new episode
                return time_step
            reward += time_step.reward
            discount *= time_step.discount
            if time_step.last():
                break
        return time_step._replace(reward=reward, discount=discount)


class NormalizeActions(Wrapper):
    """The agent acts in [-1, 1]^n (float32, clipped); each action is mapped affinely onto the
    env's bounds. Dimensions without a control range are passed through as they are."""

    def __init__(self, env: dm_env.Environment):
        super().__init__(env)
        spec = env.action_spec()
        low = np.broadcast_to(spec.minimum, spec.shape).astype(np.float64)
        high = np.broadcast_to(spec.maximum, spec.shape).astype(np.float64)
        bounded = (np.abs(low) < _UNBOUNDED) & (np.abs(high) < _UNBOUNDED)
        # centre + half * a, so that bounds of [-1, 1] map every action onto itself exactly.
        self._centre = np.where(bounded, (high + low) / 2, 0.0)
        self._half = np.where(bounded, (high - low) / 2, 1.0)
        self._dtype = spec.dtype
        self._spec = specs.BoundedArray(spec.shape, np.float32, -1.0, 1.0, name=spec.name)

    def action_spec(self) -> specs.BoundedArray:
        return self._spec

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        action = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        return self._env.step((self._centre + self._half * action).astype(self._dtype))


class Pixels(Wrapper):
    """Replaces the observation with {"image": uint8 (size, size, 3)} rendered from the physics.

    Several cameras are rendered and averaged pixel-wise (UR5-reach blends two views, which
    carries depth). The task's state vector is left out of what the agent sees; with
    `include_state` it is added as a flat float32 "state" entry for logging and debugging.
    `fast_render` turns off shadows and reflections: faster, but it changes what the agent
    sees, so scores obtained with it are not comparable; never the default.
    """

    def __init__(
        self,
        env: dm_env.Environment,
        cameras: Sequence[int | str],
        size: int,
        *,
        fast_render: bool = False,
        include_state: bool = False,
    ):
        super().__init__(env)
        if not cameras:
            raise ValueError("Pixels needs at least one camera")
        self._cameras, self._include_state = tuple(cameras), include_state
        self._size = self._check_size("image size", size)
        self._flags = {"shadow": False, "reflection": False} if fast_render else None
        self._spec: dict[str, specs.Array] = {
            "image": specs.BoundedArray((size, size, 3), np.uint8, 0, 255, name="image")
        }
        if include_state:
            length = sum(int(np.prod(s.shape)) for s in env.observation_spec().values())
            self._spec["state"] = specs.Array((length,), np.float32, name="state")

    def observation_spec(self) -> dict[str, specs.Array]:
        return dict(self._spec)

    def reset(self) -> dm_env.TimeStep:
        return self._observe(self._env.reset())

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        return self._observe(self._env.step(action))

    def render(self, size: int = 256, *, blend: bool = False) -> np.ndarray:
        """A large view for videos, uint8 (size, size·n, 3): the n camera views side by side,
        or with `blend` their average (the agent's view, larger)."""
        size = self._check_size("render size", size)
        views = [self._render_camera(camera, size) for camera in self._cameras]
        return _average(views) if blend else np.concatenate(views, axis=1)

    def _check_size(self, what: str, size: Any) -> int:
        """Refused here rather than as MuJoCo's error at the first render, after the episode began."""
        size = positive_int(what, size)
        visual = self._env.physics.model.vis.global_
        if size > min(visual.offwidth, visual.offheight):
            raise ValueError(f"{what} {size} exceeds the model's offscreen framebuffer "
                             f"({visual.offwidth}×{visual.offheight})")
        return size

    def _render_camera(self, camera: int | str, size: int) -> np.ndarray:
        return self._env.physics.render(
            size, size, camera_id=camera, render_flag_overrides=self._flags
        )

    def _observe(self, time_step: dm_env.TimeStep) -> dm_env.TimeStep:
        views = [self._render_camera(camera, self._size) for camera in self._cameras]
        observation = {"image": _average(views)}
        if self._include_state:
            parts = [np.asarray(v, np.float32).ravel() for v in time_step.observation.values()]
            observation["state"] = np.concatenate(parts)
        return time_step._replace(observation=observation)


def _average(views: list[np.ndarray]) -> np.ndarray:
    if len(views) == 1:
        return views[0]
    return np.rint(np.mean(np.stack(views).astype(np.float32), axis=0)).astype(np.uint8)


class FloatRewards(Wrapper):
    """Reward and discount Python floats on MID and LAST steps; None on FIRST, as dm_env requires
    (code written against dm_env, its conformance tests and acme, relies on it)."""

    def reset(self) -> dm_env.TimeStep:
        return self._fill(self._env.reset())

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        return self._fill(self._env.step(action))

    @staticmethod
    def _fill(time_step: dm_env.TimeStep) -> dm_env.TimeStep:
        if time_step.first():
            return time_step._replace(reward=None, discount=None)
        reward, discount = float(time_step.reward), float(time_step.discount)
        return time_step._replace(reward=reward, discount=discount)


class InvalidActionError(ValueError):
    """An action the env refused; nothing was stepped, the env is as it was before the call."""


class CheckActions(Wrapper):
    """Refuses an action that is not numbers of the spec's exact shape, or not finite, before
    anything underneath sees it. Numpy would broadcast a shape-(1,) or scalar action over every
    dimension, and a NaN would reach the physics (the custom tasks keep it in their servo
    targets). Finite values outside [-1, 1] pass: `NormalizeActions` clips them."""

    def __init__(self, env: dm_env.Environment, name: str):
        super().__init__(env)
        self._name = name

    def step(self, action: Any) -> dm_env.TimeStep:
        return self._env.step(self._checked(action))

    def _checked(self, action: Any) -> np.ndarray:
        shape = self._env.action_spec().shape
        refuse = f"Invalid action for {self._name}: expected finite numbers of shape {shape}, got"
        try:
            array = np.asarray(action)
        except (TypeError, ValueError) as exc:  # ragged nesting: numpy cannot make an array
            raise InvalidActionError(f"{refuse} {type(action).__name__} ({exc})") from None
        if array.dtype.kind not in "iuf":
            raise InvalidActionError(f"{refuse} {type(action).__name__} of dtype {array.dtype}")
        if array.shape != shape:
            raise InvalidActionError(f"{refuse} shape {array.shape}")
        bad = np.flatnonzero(~np.isfinite(array))
        if bad.size:
            raise InvalidActionError(f"{refuse} {array.flat[bad[0]]} at index {bad[0]}")
        return array
