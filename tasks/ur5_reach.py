"""UR5-reach: bring a UR5's tool tip to a goal placed at random each episode.

The paper (Okada & Taniguchi, ICRA 2021) fixes only the goal and that the agent sees a blend of
two camera views, which gives it depth. Every other choice is this project's, made so that a
pixel-based agent can learn the task in tens of thousands of env steps; change one and bump
`VERSION`, or scores stop being comparable.

Scene (assets/ur5_reach.xml): a UR5 on a table, origin at the robot base on the table top, +x in
front of the robot. Robot: the bundled DH model (default, offline) or Menagerie's UR5e
(`robot="menagerie"`); `task.robot_model` says which.

Action: 3 numbers in [-1, 1] moving the position-servo targets of shoulder pan, shoulder lift and
elbow by at most `MAX_JOINT_STEP` = 0.03 rad per env step (1.5 rad/s). The wrist joints stay at
their start angles, so three joints place the tool tip in 3-D and the agent never deals with
redundancy. Targets accumulate (position-delta control): action 0 holds the arm still, and each
target is clipped to `JOINT_RANGE` around the home pose, which keeps the arm in front of the
robot. Arm bodies are gravity-compensated, as a UR controller does; the arm collides with the
table, not with itself.

Start: the home pose (upper arm up, forearm forward, wrist down) with the shoulder lifted back
0.3 rad and the elbow raised 0.5 rad (`START_OFFSET`): the tool tip starts ~0.35 m above the
goal box, so holding still earns little and every goal needs a real reach.

Goal: uniform in the box `GOAL_LOW`..`GOAL_HIGH` = x 0.30..0.65, y -0.30..0.30, z 0.05..0.40 m
(above the table top, in front of the base), which the tool tip reaches inside `JOINT_RANGE`
(tested at all 8 corners). The marker is a green sphere of radius `GOAL_RADIUS` = 5 cm, about 3
pixels across at 64x64.

Reward per env step: `tolerance(|tip - goal|, bounds=(0, 0.05), margin=0.2, 'long_tail')`: 1
inside the marker, 0.1 at 20 cm outside it, and a gradient (never exactly 0) from anywhere.
Episode: 1000 env steps of `CONTROL_TIMESTEP` = 0.02 s (10 physics steps of 2 ms), as DMC.

Cameras: "front" (looking back at the robot along -x) and "side" (along +y). The env pipeline
renders both at 64x64 and averages them; `get_observation` gives the true state only.
"""

from __future__ import annotations

import collections
import importlib.resources

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.mujoco.wrapper import MjModel
from dm_control.rl import control
from dm_control.suite import base
from dm_control.utils import rewards
from dm_env import specs

from dreaming_cli.tasks import refuse_non_finite, ur5_model

VERSION = "1.0"
DESCRIPTION = "UR5 arm brings its tool tip to a random goal; pixels: mean of front and side views"
CAMERAS = ("front", "side")

ACTION_DIM = 3  # servo-target steps of shoulder pan, shoulder lift, elbow
CONTROL_TIMESTEP = 0.02
TIME_LIMIT = 1000 * CONTROL_TIMESTEP
MAX_JOINT_STEP = 0.03
START_OFFSET = np.array([0.0, -0.3, -0.5])
"""Start pose of the actuated joints relative to the robot's home pose [rad]: arm raised, tool
tip ~0.35 m above the goal box, so no goal is reached by holding still."""
JOINT_RANGE = np.array([[-1.3, 1.3], [-0.9, 1.2], [-1.5, 1.1]])
"""Servo-target limits of the actuated joints, relative to the home pose [rad]."""
GOAL_LOW = np.array([0.30, -0.30, 0.05])
GOAL_HIGH = np.array([0.65, 0.30, 0.40])
GOAL_RADIUS = 0.05
REWARD_MARGIN = 0.2
TOOL_LENGTH = 0.06
ROBOT_PREFIX = "ur5/"


class Physics(dm_mujoco.Physics):
    """UR5-reach physics with named accessors for the quantities the task uses."""

    def tool_tip(self) -> np.ndarray:
        return self.named.data.site_xpos["tool_tip"].copy()

    def goal(self) -> np.ndarray:
        return self.named.data.mocap_pos["goal"].copy()

    def tip_to_goal(self) -> np.ndarray:
        return self.goal() - self.tool_tip()

    def arm_qpos(self) -> np.ndarray:
        return self.named.data.qpos[_arm_joints()[:ACTION_DIM]].copy()

    def arm_qvel(self) -> np.ndarray:
        return self.named.data.qvel[_arm_joints()[:ACTION_DIM]].copy()

    def servo_targets(self) -> np.ndarray:
        return self.named.data.ctrl[_arm_actuators()[:ACTION_DIM]].copy()

    def set_servo_targets(self, targets) -> None:
        self.named.data.ctrl[_arm_actuators()[:len(targets)]] = targets


def _arm_joints() -> list[str]:
    return [ROBOT_PREFIX + name for name in ur5_model.JOINTS]


def _arm_actuators() -> list[str]:
    return [ROBOT_PREFIX + name for name in ur5_model.ACTUATORS]


def build_scene(robot: ur5_model.RobotModel) -> mujoco.MjSpec:
    """The scene spec with `robot` attached at "robot_mount" and a tool on its flange."""
    scene = mujoco.MjSpec.from_file(
        str(importlib.resources.files("dreaming_cli.assets") / "ur5_reach.xml"))
    scene.attach(robot.spec, prefix=ROBOT_PREFIX, frame=scene.frame("robot_mount"))
    for body in scene.bodies:
        if body.name.startswith(ROBOT_PREFIX):
            body.gravcomp = 1.0
    tool = scene.body(ROBOT_PREFIX + robot.tool_body).add_body(
        name="tool", pos=robot.tool_pos, quat=robot.tool_quat)
    tool.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.02, TOOL_LENGTH / 2, 0],
                  pos=[0, 0, TOOL_LENGTH / 2], material="tool", contype=0, conaffinity=0)
    tool.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.025, 0, 0],
                  pos=[0, 0, TOOL_LENGTH], material="tool_tip", contype=0, conaffinity=0)
    tool.add_site(name="tool_tip", pos=[0, 0, TOOL_LENGTH], size=[0.01, 0, 0], group=4)
    return scene


def make_physics(robot: ur5_model.RobotModel) -> Physics:
    return Physics.from_model(MjModel(build_scene(robot).compile()))


class UR5Reach(base.Task):
    """Reach a random goal with the tool tip; see the module docstring for every choice."""

    def __init__(self, robot: ur5_model.RobotModel, random=None):
        super().__init__(random=random)
        self.robot_model = robot.name
        self._home = robot.home

    def action_spec(self, physics):
        return specs.BoundedArray((ACTION_DIM,), np.float64, -1.0, 1.0, name="joint_target_step")

    def initialize_episode(self, physics):
        start = self._home.copy()
        start[:ACTION_DIM] += START_OFFSET
        physics.named.data.qpos[_arm_joints()] = start
        physics.set_servo_targets(start)
        physics.named.data.mocap_pos["goal"] = self.random.uniform(GOAL_LOW, GOAL_HIGH)
        super().initialize_episode(physics)

    def before_step(self, action, physics):
        refuse_non_finite("UR5-reach", action)  # a NaN would stay in the servo targets
        targets = physics.servo_targets() + MAX_JOINT_STEP * np.clip(action, -1.0, 1.0)
        low, high = self._home[:ACTION_DIM] + JOINT_RANGE.T
        physics.set_servo_targets(np.clip(targets, low, high))

    def get_observation(self, physics):
        return collections.OrderedDict(
            joint_angles=physics.arm_qpos(),
            joint_velocities=physics.arm_qvel(),
            tool_tip=physics.tool_tip(),
            goal=physics.goal(),
        )

    def get_reward(self, physics):
        distance = np.linalg.norm(physics.tip_to_goal())
        return float(rewards.tolerance(distance, bounds=(0.0, GOAL_RADIUS),
                                       margin=REWARD_MARGIN, sigmoid="long_tail"))


def make(random=None, robot: str = "bundled", environment_kwargs=None) -> control.Environment:
    """UR5-reach as a dm_control environment; `env.task.robot_model` names the arm used."""
    model = ur5_model.load(robot)
    physics = make_physics(model)
    return control.Environment(
        physics, UR5Reach(model, random=random), time_limit=TIME_LIMIT,
        control_timestep=CONTROL_TIMESTEP, **(environment_kwargs or {}))


def oracle_policy(physics: Physics, action_repeat: int = 1) -> np.ndarray:
    """Scripted expert from the true state: damped least squares on the tool-tip Jacobian.

    Solves for the joint step that closes the tip-to-goal error, aims the servo targets at the
    measured joint angles plus that step (so target lead from servo lag is not compounded), and
    scales to the action range. With `action_repeat` R its action is held for R env steps, so
    it moves the servo targets by up to R steps' worth, landing on the aim instead of R times
    past it.
    """
    jacp = np.zeros((3, physics.model.nv))
    site = physics.model.name2id("tool_tip", "site")
    mujoco.mj_jacSite(physics.model.ptr, physics.data.ptr, jacp, None, site)
    dofs = [physics.model.jnt_dofadr[physics.model.name2id(j, "joint")]
            for j in _arm_joints()[:ACTION_DIM]]
    jac = jacp[:, dofs]
    error = physics.tip_to_goal()
    step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-3 * np.eye(3), error)
    target = physics.arm_qpos() + step
    return np.clip((target - physics.servo_targets()) / (MAX_JOINT_STEP * action_repeat), -1.0, 1.0)
