"""What `make_env` promises, on a DMC task and both custom tasks with real physics and rendering:
dm_env's contract, checked by dm_env's own conformance suite (`EnvironmentTestMixin`), and what a
bad action or a nonsense argument does (one clear error; the env goes on as if it never came).

Episodes are 10 env steps at action repeat 3, which does not divide them: agent steps of 3, 3, 3
and 1 env steps. Images are 16 px, without shadows, to keep the suite fast.
"""
from __future__ import annotations

from dreaming_cli.envs.gl import select_gl_backend

select_gl_backend()  # before anything imports dm_control: its renderer fixes the backend

import math  # noqa: E402

import dm_env  # noqa: E402
import numpy as np  # noqa: E402
from absl.testing import absltest  # noqa: E402
from dm_env import test_utils  # noqa: E402

from dreaming_cli.envs.factory import make_env  # noqa: E402
from dreaming_cli.envs.wrappers import InvalidActionError  # noqa: E402

TIME_LIMIT, REPEAT, SIZE = 10, 3, 16
AGENT_STEPS = math.ceil(TIME_LIMIT / REPEAT)  # 4 per episode


def short_env(task: str, **overrides) -> dm_env.Environment:
    kwargs = dict(seed=0, action_repeat=REPEAT, time_limit=TIME_LIMIT, image_size=SIZE,
                  fast_render=True, include_state=True)
    return make_env(task, **{**kwargs, **overrides})


class _Contract(test_utils.EnvironmentTestMixin):
    """The mixin's tests, then ours; a subclass per task names it in `task`."""

    task: str

    def make_object_under_test(self):
        return short_env(self.task)

    def make_action_sequence(self):
        """Three episodes of uniform actions: the mixin then checks FIRST after every LAST."""
        rng = np.random.default_rng(0)
        for _ in range(3 * AGENT_STEPS + 1):
            yield rng.uniform(-1, 1, self.shape).astype(np.float32)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.environment.action_spec().shape

    def valid(self, seed: int = 1) -> np.ndarray:
        return np.random.default_rng(seed).uniform(-1, 1, self.shape).astype(np.float32)

    def assert_same(self, a: dm_env.TimeStep, b: dm_env.TimeStep) -> None:
        self.assertEqual((a.step_type, a.reward, a.discount), (b.step_type, b.reward, b.discount))
        for key in a.observation:
            np.testing.assert_array_equal(a.observation[key], b.observation[key], err_msg=key)

    def assert_refused_then_unchanged(self, bad_actions, message: str) -> None:
        """Each bad action raises `message`; the next valid step is the step of a twin env that
        never saw them, down to the servo targets (ctrl) the physics holds."""
        env, twin = self.environment, short_env(self.task)
        env.reset(), twin.reset()
        self.assert_same(env.step(self.valid(1)), twin.step(self.valid(1)))
        for bad in bad_actions:
            with self.assertRaisesRegex(InvalidActionError, message, msg=repr(bad)):
                env.step(bad)
        self.assert_same(env.step(self.valid(2)), twin.step(self.valid(2)))
        np.testing.assert_array_equal(env.physics.data.ctrl, twin.physics.data.ctrl)
        twin.close()

    # ---- the episode ----------------------------------------------------------------------
    def test_episodes_end_on_the_time_limit_with_rewards_only_after_first(self):
        steps = [self.environment.reset()]
        while len([s for s in steps if s.last()]) < 2:
            steps.append(self.environment.step(self.valid(len(steps))))
        types = [s.step_type for s in steps]
        episode = [dm_env.StepType.FIRST] + [dm_env.StepType.MID] * (AGENT_STEPS - 1)
        self.assertEqual(types, (episode + [dm_env.StepType.LAST]) * 2)
        for step in steps:
            if step.first():
                self.assertEqual((step.reward, step.discount), (None, None))
            else:
                self.assertIsInstance(step.reward, float)
                self.assertEqual(step.discount, 1.0)  # a truncation, never a termination

    # ---- bad actions ----------------------------------------------------------------------
    def test_wrong_shapes_are_refused(self):
        (dim,) = self.shape
        shapes = [(), (dim + 1,), (1, dim), (0,)] + ([(1,)] if dim > 1 else [(2,)])
        bad = [np.zeros(shape, np.float32) for shape in shapes] + [0.5, [0.5] * (dim + 1)]
        self.assert_refused_then_unchanged(
            bad, rf"^Invalid action for {self.task}: expected finite numbers of shape "
                 rf"\({dim},\), got shape \(")

    def test_nan_and_inf_are_refused_before_physics(self):
        bad = []
        for index in range(self.shape[0]):
            for value in (np.nan, np.inf, -np.inf):
                action = self.valid(3)
                action[index] = value
                bad.append(action)
        self.assert_refused_then_unchanged(
            bad, rf"^Invalid action for {self.task}: .* got -?(nan|inf) at index \d+$")

    def test_things_that_are_not_numbers_are_refused(self):
        (dim,) = self.shape
        bad = [None, "0.5", {"a": 1}, np.ones(dim, bool), [[0.1], [0.1, 0.2]] + [[0.0]] * (dim - 2)]
        self.assert_refused_then_unchanged(bad, rf"^Invalid action for {self.task}: .* got ")

    def test_out_of_range_values_are_clipped(self):
        env, twin = self.environment, short_env(self.task)
        env.reset(), twin.reset()
        for seed in range(3):
            wild = self.valid(seed) * 7
            self.assert_same(env.step(wild), twin.step(np.clip(wild, -1, 1)))
        twin.close()

    def test_a_refused_first_action_starts_nothing(self):
        with self.assertRaises(InvalidActionError):
            self.environment.step(np.full(self.shape, np.nan))
        first = self.environment.step(self.valid())  # a fresh env's first step is its reset
        self.assertTrue(first.first())
        self.assert_same(first, short_env(self.task).reset())

    # ---- nonsense arguments ---------------------------------------------------------------
    def test_nonsense_arguments_are_refused(self):
        cases = [
            (dict(image_size=0), r"image size must be a positive integer, got 0"),
            (dict(image_size=-64), r"image size must be a positive integer, got -64"),
            (dict(image_size=64.5), r"image size must be a positive integer, got 64\.5"),
            (dict(image_size=True), r"image size must be a positive integer, got True"),
            (dict(image_size=4096), r"image size 4096 exceeds the model's offscreen framebuffer"),
            (dict(action_repeat=0), r"action repeat must be a positive integer, got 0"),
            (dict(action_repeat=2.5), r"action repeat must be a positive integer, got 2\.5"),
            (dict(time_limit=-1), r"time limit \(env steps\) must be a positive integer, got -1"),
            (dict(seed=-1), r"seed must be an integer in \[0, 2\*\*32\), got -1"),
            (dict(seed=2**32), r"seed must be an integer in \[0, 2\*\*32\), got 4294967296"),
            (dict(seed="0"), r"seed must be an integer in \[0, 2\*\*32\), got '0'"),
            (dict(task_kwargs="robot"), r"task_kwargs must be a dict, got 'robot'"),
        ]
        for overrides, message in cases:
            with self.assertRaisesRegex((ValueError, TypeError), f"^{message}", msg=overrides):
                short_env(self.task, **overrides)
        with self.assertRaisesRegex(ValueError, r"^render size must be a positive integer"):
            self.environment.render(0)


class TestCartpoleSwingup(_Contract, absltest.TestCase):
    task = "cartpole-swingup"


class TestUR5Reach(_Contract, absltest.TestCase):
    task = "ur5-reach"


class TestConnectorInsert(_Contract, absltest.TestCase):
    task = "connector-insert"


if __name__ == "__main__":
    absltest.main()
