"""Every task of `dreaming tasks list --all` as a gymnasium environment: the same pixel pipeline.

    import gymnasium as gym
    from dreaming_cli.envs.gym_env import register_all
    register_all()                                      # registers the ids
    env = gym.make("dreaming/cup-catch-v1", render_mode="rgb_array")
    # or, importing and registering on the fly:
    #     gym.make("dreaming_cli.envs.gym_register:dreaming/cup-catch-v1")

Ids: `dreaming/<task name>-v<N>`, the name as `dreaming tasks list` spells it and N the major
number of the task's version (a custom task's `VERSION`, dm_control's version for DMC tasks), so
a change that makes scores incomparable gets a new id. Observation: the agent's image, uint8
(64, 64, 3) (the multi-camera tasks' blend); action: float32 in [-1, 1]^A; reward: the sum over
the action repeat (2); an episode is 1000 env steps (500 agent steps) and ends with
`truncated=True` (a time limit, not a terminal state; a LAST step with discount 0 would be
`terminated`). `reset(seed=s)` reseeds the task's random state in place, so it gives the episodes
`make_env(task, seed=s)` gives. `render()` is the pipeline's large view (256 px per camera).
Bad actions and constructor arguments are refused as `make_env` refuses them; `step()` after the
episode ended raises `gymnasium.error.ResetNeeded`.

Importing this module does nothing else: `register_all()` registers the ids, which lists the DMC
tasks, which imports dm_control after choosing the headless GL backend as the CLI does (a
`MUJOCO_GL` you set wins). Gymnasium ≥ 1.0 has no plugin entry points; `gym_register` is the
module whose import registers, for gymnasium's "module:id" spelling.
"""
from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from dreaming_cli.envs import registry
from dreaming_cli.envs.factory import make_env
from dreaming_cli.envs.wrappers import positive_int

NAMESPACE = "dreaming"


def env_id(info: registry.TaskInfo) -> str:
    major = int(info.version.split(".")[0])
    return f"{NAMESPACE}/{info.name}-v{major}"


class DreamingEnv(gymnasium.Env):
    """A `make_env` pipeline behind the gymnasium API (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, task: str, *, render_mode: str | None = None, image_size: int = registry.IMAGE_SIZE,
                 action_repeat: int = registry.ACTION_REPEAT, time_limit: int = registry.TIME_LIMIT,
                 fast_render: bool = False, render_size: int = 256, task_kwargs: dict[str, Any] | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.render_size = positive_int("render size", render_size)
        self._env = make_env(task, seed=0, action_repeat=action_repeat, image_size=image_size,
                             time_limit=time_limit, fast_render=fast_render, task_kwargs=task_kwargs)
        spec = self._env.action_spec()
        self.action_space = spaces.Box(-1.0, 1.0, spec.shape, np.float32)
        self.observation_space = spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        control_dt = float(self._env.control_timestep()) * action_repeat
        self.metadata = {**self.metadata, "render_fps": round(1.0 / control_dt)}
        self._needs_seed, self._ended = True, True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None or self._needs_seed:  # first reset without a seed: from np_random
            task_seed = seed if seed is not None else int(self.np_random.integers(2**31))
            self._env.task.random.seed(task_seed)
            self._needs_seed = False
        time_step = self._env.reset()
        self._ended = False
        return time_step.observation["image"], {}

    def step(self, action):
        if self._ended:  # the dm_env below would silently start a new episode
            raise gymnasium.error.ResetNeeded("step() after the episode ended: call reset() first")
        time_step = self._env.step(action)  # refuses a bad action, as make_env's envs do
        last = self._ended = time_step.last()
        terminated = bool(last and time_step.discount == 0.0)
        observation = time_step.observation["image"]
        return observation, time_step.reward, terminated, bool(last and not terminated), \
            {"discount": time_step.discount}

    def render(self):
        if self.render_mode == "rgb_array":
            return self._env.render(self.render_size)
        return None

    def close(self) -> None:
        self._env.close()


def register_all() -> list[str]:
    """Register every task (the paper's 15, then every other DMC task); returns the ids."""
    ids = []
    for info in registry.all_tasks():
        ident = env_id(info)
        if ident not in gymnasium.registry:
            gymnasium.register(id=ident, entry_point=f"{__name__}:DreamingEnv", kwargs={"task": info.name})
        ids.append(ident)
    return ids
