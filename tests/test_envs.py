"""The env pipeline against real MuJoCo and real rendering: names, rewards, repeats, pixels."""
from __future__ import annotations

from dreaming_cli.envs.gl import select_gl_backend

select_gl_backend()  # before anything imports dm_control: its renderer fixes the backend

import importlib  # noqa: E402
import importlib.metadata  # noqa: E402

import dm_env  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from dm_control import suite  # noqa: E402
from dm_env import specs  # noqa: E402

from dreaming_cli.envs import registry  # noqa: E402
from dreaming_cli.envs.factory import make_env  # noqa: E402
from dreaming_cli.envs.wrappers import (  # noqa: E402
    ActionRepeat,
    NormalizeActions,
    Pixels,
    TimeLimit,
)
from dreaming_cli.errors import UnknownTaskError  # noqa: E402

PAPER_NAMES = [
    "cup-catch", "reacher-hard", "finger-turn-hard", "ur5-reach", "connector-insert",
    "reacher-easy", "finger-turn-easy", "finger-spin", "pendulum-swingup", "acrobot-swingup",
    "cartpole-swingup-sparse", "quadruped-walk", "walker-walk", "cheetah-run", "hopper-hop",
]
CUSTOM_NAMES = {"ur5-reach", "connector-insert"}


def _needs_custom(name: str) -> None:
    """Custom tasks are written beside this file; until `dreaming_cli.tasks.TASKS` lists a name,
    its cases skip (they run as soon as it does)."""
    if name in CUSTOM_NAMES:
        tasks = pytest.importorskip("dreaming_cli.tasks")
        if name not in getattr(tasks, "TASKS", {}):
            pytest.skip(f"custom task {name} not written yet")


def _actions(dim: int, count: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (count, dim)).astype(np.float32)


def _raw_dmc(name: str, seed: int):
    info = registry.resolve(name)
    return suite.load(info.domain, info.task, task_kwargs={"random": seed})


# ---------------------------------------------------------------------------------- registry


def test_paper_tasks_are_the_15_of_the_spec():
    _needs_custom("ur5-reach"), _needs_custom("connector-insert")
    infos = registry.paper_tasks()
    assert [info.name for info in infos] == PAPER_NAMES
    assert all(info.action_repeat == 2 and info.time_limit == 1000 for info in infos)
    assert registry.resolve("quadruped-walk").cameras == (2,)
    assert registry.resolve("ur5-reach").cameras and len(registry.resolve("ur5-reach").cameras) == 2


@pytest.mark.parametrize(
    "alias, domain, task, name",
    [
        ("cup-catch", "ball_in_cup", "catch", "cup-catch"),
        ("ball_in_cup-catch", "ball_in_cup", "catch", "cup-catch"),
        ("finger-turn-easy", "finger", "turn_easy", "finger-turn-easy"),
        ("finger-turn_easy", "finger", "turn_easy", "finger-turn-easy"),
        ("point_mass-easy", "point_mass", "easy", "point_mass-easy"),
        ("point-mass-easy", "point_mass", "easy", "point_mass-easy"),
        ("cartpole-balance", "cartpole", "balance", "cartpole-balance"),
        ("walker-run", "walker", "run", "walker-run"),
        ("Cartpole-Swingup-Sparse", "cartpole", "swingup_sparse", "cartpole-swingup-sparse"),
    ],
)
def test_names_resolve(alias, domain, task, name):
    info = registry.resolve(alias)
    assert (info.suite, info.domain, info.task, info.name) == ("dmc", domain, task, name)


def test_unknown_name_suggests_close_ones_in_one_line():
    with pytest.raises(UnknownTaskError) as error:
        registry.resolve("cartpole-swing")
    message = str(error.value)
    assert "\n" not in message and "'cartpole-swing'" in message
    assert "Did you mean: cartpole-swingup, cartpole-swingup-sparse" in message
    assert "dreaming tasks list" in message
    with pytest.raises(UnknownTaskError, match="^Unknown task 'zzz'. See"):
        registry.resolve("zzz")


def test_registry_covers_every_dmc_task_and_its_table_matches_the_envs():
    """The static action sizes (so `tasks list` loads nothing) equal the real ones; every DMC
    task has one name that resolves back to it; DMC's own limit is the registry's 1000 steps."""
    infos = {(i.domain, i.task): i for i in registry.dmc_tasks()}
    assert set(infos) == set(suite.ALL_TASKS)
    assert len({i.name for i in infos.values()}) == len(infos)
    for (domain, task), info in infos.items():
        env = suite.load(domain, task, task_kwargs={"random": 0})
        assert info.action_dim == env.action_spec().shape[0], info.name
        assert info.cameras[0] < env.physics.model.ncam, info.name
        assert registry.resolve(info.name) == info
        assert info.version == importlib.metadata.version("dm_control")
        steps = 1000 if domain != "lqr" else float("inf")  # lqr has no limit; ours applies
        assert env._step_limit == steps, info.name


# ---------------------------------------------------------------------- rewards vs dm_control


@pytest.mark.parametrize("repeat", [2, 3])
@pytest.mark.parametrize("name", ["cartpole-swingup", "walker-walk", "quadruped-walk"])
def test_rewards_equal_raw_dm_control_summed_over_the_repeat(name, repeat):
    """Same seed, same actions: each pipeline reward is the sum of raw DMC's over the repeat.
    Quadruped's action bounds are not [-1, 1] (up to 1.1), so this checks the mapping too."""
    seed, steps = 3, 12
    env, raw = make_env(name, seed=seed, action_repeat=repeat), _raw_dmc(name, seed)
    spec = raw.action_spec()
    env.reset(), raw.reset()
    for action in _actions(spec.shape[0], steps):
        time_step = env.step(action)
        low, high = spec.minimum, spec.maximum
        raw_action = low + (action.astype(np.float64) + 1) / 2 * (high - low)
        expected = sum(raw.step(raw_action).reward for _ in range(repeat))
        assert isinstance(time_step.reward, float)
        np.testing.assert_allclose(time_step.reward, expected, rtol=1e-7, atol=1e-10)
        assert time_step.mid()
    camera = registry.resolve(name).cameras[0]
    image = raw.physics.render(64, 64, camera_id=camera)
    assert np.array_equal(time_step.observation["image"], image), "image is not of the last step"


def test_action_repeat_stops_when_the_time_limit_ends_mid_repeat():
    """A 7-env-step episode at repeat 3: agent steps of 3, 3 and 1 env steps."""
    env = make_env("cartpole-swingup", seed=0, action_repeat=3, time_limit=7)
    raw = _raw_dmc("cartpole-swingup", 0)
    raw.reset()
    action = np.array([0.5], np.float32)
    raw_rewards = [raw.step(action.astype(np.float64)).reward for _ in range(7)]
    rewards, time_step = [], env.reset()
    while not time_step.last():
        time_step = env.step(action)
        rewards.append(time_step.reward)
    assert len(rewards) == 3 and time_step.discount == 1.0  # truncation, not termination
    expected = [sum(raw_rewards[:3]), sum(raw_rewards[3:6]), raw_rewards[6]]
    np.testing.assert_allclose(rewards, expected)
    assert env.step(action).first(), "stepping after LAST starts a new episode"


class _Counter(dm_env.Environment):
    """Reward 1 per step; terminates (discount 0) at step `end`; records the actions."""

    def __init__(self, end: int = 100, low=-1.0, high=1.0, shape=(1,)):
        self.end, self.actions, self.t = end, [], 0
        self._spec = specs.BoundedArray(shape, np.float64, low, high)

    def reset(self):
        self.t = 0
        return dm_env.restart({"x": np.zeros(1)})

    def step(self, action):
        self.t += 1
        self.actions.append(np.array(action))
        if self.t >= self.end:
            return dm_env.termination(1.0, {"x": np.zeros(1)})
        return dm_env.transition(1.0, {"x": np.zeros(1)})

    def observation_spec(self):
        return {"x": specs.Array((1,), np.float64)}

    def action_spec(self):
        return self._spec


def test_action_repeat_stops_at_termination_and_multiplies_discounts():
    inner = _Counter(end=5)
    env = ActionRepeat(inner, 4)
    env.reset()
    first, second = env.step(np.zeros(1)), env.step(np.zeros(1))
    assert (first.reward, first.discount, first.mid()) == (4.0, 1.0, True)
    assert (second.reward, second.discount, second.last()) == (1.0, 0.0, True)
    assert inner.t == 5


def test_time_limit_truncates_and_restarts():
    env = TimeLimit(_Counter(), 3)
    env.reset()
    steps = [env.step(np.zeros(1)) for _ in range(4)]
    assert [s.step_type for s in steps] == [
        dm_env.StepType.MID, dm_env.StepType.MID, dm_env.StepType.LAST, dm_env.StepType.FIRST
    ]
    assert steps[2].discount == 1.0


def test_normalize_actions_maps_onto_the_bounds():
    inner = _Counter(low=[-2.0, 0.0, -1e10], high=[4.0, 0.5, 1e10], shape=(3,))
    env = NormalizeActions(inner)
    spec = env.action_spec()
    assert (spec.dtype, spec.shape) == (np.float32, (3,))
    assert (spec.minimum == -1).all() and (spec.maximum == 1).all()
    env.reset()
    for action in ([-1, -1, -1], [1, 1, 1], [0, 0, 0], [5, -5, 0.25]):
        env.step(np.array(action, np.float32))
    sent = np.stack(inner.actions)
    assert sent.dtype == np.float64
    np.testing.assert_allclose(sent, [[-2, 0, -1], [4, 0.5, 1], [1, 0.25, 0], [4, 0, 0.25]])
    identity = NormalizeActions(_Counter())  # DMC's [-1, 1]: every action passes exactly
    identity.reset(), identity.step(np.array([0.1], np.float32))
    assert identity._env.actions[0][0] == np.float64(np.float32(0.1))


# ------------------------------------------------------------------------ every paper task


@pytest.mark.parametrize("name", PAPER_NAMES)
def test_paper_task_runs_through_the_pipeline(name):
    """64 and 72 px, specs, reward range, and seeding: same seed, same images and rewards;
    another seed, another first image (every paper task randomises its initial state)."""
    _needs_custom(name)
    info = registry.resolve(name)
    for size in (64, 72):
        env = make_env(name, seed=0, image_size=size)
        assert env.observation_spec()["image"].shape == (size, size, 3)
        assert env.observation_spec()["image"].dtype == np.uint8
        spec = env.action_spec()
        assert (spec.shape, spec.dtype) == ((info.action_dim,), np.float32)
        assert (spec.minimum == -1).all() and (spec.maximum == 1).all()
        images, rewards = _rollout(env, info.action_dim)
        assert all(image.shape == (size, size, 3) and image.dtype == np.uint8 for image in images)
        assert rewards[0] is None, "dm_env: a FIRST step has no reward"
        assert all(isinstance(r, float) and 0 <= r <= 2 for r in rewards[1:])
    again, again_rewards = _rollout(make_env(name, seed=0, image_size=72), info.action_dim)
    assert again_rewards == rewards, "same seed, other rewards"
    assert all(np.array_equal(a, b) for a, b in zip(images, again, strict=True)), "other images"
    other = make_env(name, seed=1, image_size=72).reset().observation["image"]
    assert not np.array_equal(images[0], other), "another seed, same first image"


def _rollout(env, dim: int, steps: int = 3) -> tuple[list[np.ndarray], list[float]]:
    time_steps = [env.reset()] + [env.step(a) for a in _actions(dim, steps, seed=1)]
    return [t.observation["image"] for t in time_steps], [t.reward for t in time_steps]


# ------------------------------------------------------------------------------- pixels


@pytest.mark.parametrize("name, cameras", [("walker-walk", (0, 1)), ("ur5-reach", None)])
def test_several_cameras_are_averaged(name, cameras):
    _needs_custom(name)
    cameras = cameras or registry.resolve(name).cameras
    env = Pixels(_inner_env(name), cameras, 64)
    image = env.reset().observation["image"]
    views = [env.physics.render(64, 64, camera_id=c).astype(np.float64) for c in cameras]
    assert np.abs(image - np.mean(views, axis=0)).max() <= 1.0
    assert not any(np.array_equal(image, v) for v in views)
    assert env.render(96).shape == (96, 96 * len(cameras), 3)
    assert env.render(96, blend=True).shape == (96, 96, 3)


def _inner_env(name: str):
    info = registry.resolve(name)
    if info.suite == "dmc":
        return _raw_dmc(name, 0)
    return importlib.import_module(info.module).make(random=0)


def test_outer_env_renders_large_views_and_exposes_state_and_physics():
    env = make_env("walker-walk", seed=0, include_state=True)
    time_step = env.reset()
    assert env.render(240).shape == (240, 240, 3) and env.render(240).dtype == np.uint8
    assert env.physics.model.nu == 6
    state_spec = env.observation_spec()["state"]
    assert time_step.observation["state"].shape == state_spec.shape == (24,)
    assert "state" not in make_env("walker-walk", seed=0).reset().observation


def test_fast_render_changes_the_picture_and_is_off_by_default():
    faithful = make_env("walker-walk", seed=0).reset().observation["image"]
    again = make_env("walker-walk", seed=0, fast_render=False).reset().observation["image"]
    fast = make_env("walker-walk", seed=0, fast_render=True).reset().observation["image"]
    assert np.array_equal(faithful, again) and not np.array_equal(faithful, fast)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="seed"):
        make_env("walker-walk", seed=0, task_kwargs={"random": 1})
    with pytest.raises(ValueError, match="action repeat"):
        make_env("walker-walk", seed=0, action_repeat=0)
    with pytest.raises(UnknownTaskError):
        make_env("walker-wlak", seed=0)
