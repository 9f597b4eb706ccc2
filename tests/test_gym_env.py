"""Every task as a gymnasium env: gymnasium's own checker on a DMC task and both custom tasks, the
ids, seeding against `make_env`, time-limit truncation, bad actions and arguments refused, and
an import without side effects."""
from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from dreaming_cli.envs import registry
from dreaming_cli.envs.factory import make_env
from dreaming_cli.envs.gym_env import DreamingEnv, env_id, register_all
from dreaming_cli.envs.wrappers import InvalidActionError


@pytest.fixture(autouse=True, scope="module")
def registered():
    register_all()


def test_importing_gym_env_registers_nothing_and_leaves_gl_alone():
    probe = ("import os, sys, gymnasium; import dreaming_cli.envs.gym_env; "
             "print(os.environ.get('MUJOCO_GL'), 'dm_control' in sys.modules, "
             "any(i.startswith('dreaming/') for i in gymnasium.registry))")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env,
                         check=True, timeout=120).stdout.split()
    assert out == ["None", "False", "False"]


@pytest.mark.parametrize("task", ["cartpole-swingup", "ur5-reach", "connector-insert"])
def test_gymnasium_env_checker_passes(task):
    env = gym.make(f"dreaming/{task}-v1", render_mode="rgb_array")
    try:
        check_env(env.unwrapped)
        assert env.observation_space == gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
        info = registry.resolve(task)
        assert env.action_space == gym.spaces.Box(-1, 1, (info.action_dim,), np.float32)
        env.reset(seed=0)
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.shape == (256, 256 * len(info.cameras), 3)
    finally:
        env.close()


def test_every_task_has_an_id():
    ids = register_all()
    names = [info.name for info in registry.all_tasks()]
    assert ids == [f"dreaming/{name}-v{registry.resolve(name).version.split('.')[0]}" for name in names]
    assert "dreaming/cup-catch-v1" in ids and "dreaming/ur5-reach-v1" in ids
    assert all(i in gym.registry for i in ids)
    assert env_id(registry.resolve("walker-run")) == "dreaming/walker-run-v1"


def test_reset_seed_gives_make_envs_episodes():
    env = DreamingEnv("reacher-easy")
    reference = make_env("reacher-easy", seed=7).reset().observation["image"]
    first, _ = env.reset(seed=7)
    env.step(env.action_space.sample())
    other, _ = env.reset(seed=8)
    again, _ = env.reset(seed=7)
    np.testing.assert_array_equal(first, reference)
    np.testing.assert_array_equal(again, reference)
    assert not np.array_equal(other, reference)  # another goal
    env.close()


def test_the_time_limit_truncates_and_never_terminates():
    env = gym.make("dreaming_cli.envs.gym_register:dreaming/cartpole-swingup-v1", time_limit=10)
    env.reset(seed=0)
    ends = [env.step(np.zeros(1, np.float32))[2:4] for _ in range(5)]  # 10 env steps, repeat 2
    assert ends == [(False, False)] * 4 + [(False, True)]
    env.close()


def test_bad_actions_are_refused_and_the_episode_goes_on():
    """Through a gymnasium id as through `make_env`: a (1,), scalar or NaN action for a 3-dim
    task is one clear error, and the next valid step is the step of an env that never saw it."""
    env = gym.make("dreaming/ur5-reach-v1", time_limit=20, image_size=16, fast_render=True)
    twin = gym.make("dreaming/ur5-reach-v1", time_limit=20, image_size=16, fast_render=True)
    env.reset(seed=3), twin.reset(seed=3)
    for bad, message in ((np.zeros(1, np.float32), r"got shape \(1,\)"), (0.5, r"got shape \(\)"),
                         (np.array([0, np.nan, 0], np.float32), r"got nan at index 1")):
        with pytest.raises(InvalidActionError, match=r"^Invalid action for ur5-reach: expected "
                           r"finite numbers of shape \(3,\), " + message):
            env.step(bad)
    action = np.array([0.5, -0.5, 0.25], np.float32)
    got, expected = env.step(action), twin.step(action)
    np.testing.assert_array_equal(got[0], expected[0])
    assert got[1:4] == expected[1:4] == (got[1], False, False)
    env.close(), twin.close()


def test_nonsense_arguments_are_refused():
    with pytest.raises(ValueError, match="^image size must be a positive integer, got 0$"):
        gym.make("dreaming/cartpole-swingup-v1", image_size=0)
    with pytest.raises(ValueError, match="^render size must be a positive integer, got -1$"):
        gym.make("dreaming/cartpole-swingup-v1", render_size=-1)


def test_stepping_past_the_end_asks_for_a_reset():
    env = DreamingEnv("cartpole-swingup", time_limit=4, image_size=16, fast_render=True)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(1, np.float32))
    env.reset(seed=0)
    assert [env.step(np.zeros(1, np.float32))[3] for _ in range(2)] == [False, True]
    with pytest.raises(gym.error.ResetNeeded, match="call reset"):
        env.step(np.zeros(1, np.float32))
    env.reset()
    assert env.step(np.zeros(1, np.float32))[1] >= 0.0
    env.close()
