"""Connector-insert: push a millimetre-sized plug, already gripped, into a socket.

The paper (Okada & Taniguchi, ICRA 2021) fixes only this: a small connector held by the robot, a
socket at a random position, a tight clearance, so control must be precise to the pixel. Every
other choice is this project's; change one and bump `VERSION`, or scores stop being comparable.

Scene (assets/connector_insert.xml): a socket on a circuit board and a Cartesian gripper (three
slide joints with position servos) holding the plug. A Cartesian tool rather than the UR5 wrist
keeps the task about the millimetre, not about arm kinematics. Plug 3 x 5 mm; hole 4 x 6 mm and
4 mm deep: 0.5 mm clearance per side, 1 mm in total. The plug's yaw is fixed and aligned.

Action: 3 numbers in [-1, 1] moving the tool's servo target by at most `MAX_STEP` = 0.5 mm per
env step along x, y, z (2.5 cm/s); targets accumulate (action 0 holds still) and are clipped to
the joint ranges. One full step is the whole clearance, so aligning needs fractional actions.

Start: plug centred at the origin, its bottom `START_HEIGHT` = 10 mm above the socket's rim.
Socket: its hole centre uniform in x, y within +-`SOCKET_RANGE` = 5 mm of the origin.

Reward per env step, in [0, 1]: `align * (0.5 * approach + 0.5 * insert)`.
  align    = tolerance(max(|dx|, |dy|), bounds=(0, 0.55 mm), margin=2 mm, gaussian): 1 when the
             plug's axis is within the clearance of the hole's axis (+0.05 mm for contact softness).
  approach = 1 - height of the plug bottom above the rim / START_HEIGHT, clipped to [0, 1].
  insert   = insertion depth / 3.8 mm, clipped to [0, 1] (the hole is 4 mm deep).
So: 0 at the start, 0.5 aligned on the rim, exactly 1 when fully inserted (a fully inserted plug
is necessarily aligned). A misaligned plug resting on the rim earns at most 0.5.

Episode: 1000 env steps of `CONTROL_TIMESTEP` = 0.02 s (40 physics steps of 0.5 ms).
Camera: "closeup", fixed, 50 degrees above the board and seen from the front left, ~3.1 cm
across at the socket, so at 64x64 one pixel is ~0.5 mm and the clearance shows as a bright line
(the gold pad on the hole floor) of about one pixel. `get_observation` gives the true state
only; the env pipeline adds pixels.

Contacts: stiff (solref 2 ms, solimp width 0.1 mm) at a 0.5 ms timestep, and the servo pushes
with at most 2 N, so a plug misaligned by more than the clearance stops on the rim (within
0.02 mm, tested) instead of sinking or tunnelling into it.
"""

from __future__ import annotations

import collections
import importlib.resources

import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.rl import control
from dm_control.suite import base
from dm_control.utils import rewards
from dm_env import specs

from dreaming_cli.tasks import refuse_non_finite

VERSION = "1.0"
DESCRIPTION = "Insert a gripped 3x5 mm plug into a socket at a random position (0.5 mm clearance)"
CAMERAS = ("closeup",)

ACTION_DIM = 3
CONTROL_TIMESTEP = 0.02
TIME_LIMIT = 1000 * CONTROL_TIMESTEP
MAX_STEP = 0.0005
SOCKET_RANGE = 0.005
CLEARANCE = 0.0005
RIM_HEIGHT = 0.005
"""Height of the socket's rim (wall tops) above the board [m]."""
HOLE_DEPTH = 0.004
START_HEIGHT = 0.010
"""Plug bottom above the rim at the start [m]."""
FULL_INSERTION = 0.0038
"""Insertion depth that counts as fully in [m]; 0.2 mm short of the floor for contact softness."""
ALIGN_TOLERANCE = CLEARANCE + 0.00005
ALIGN_MARGIN = 0.002
_TOOL_JOINTS = ("tool_x", "tool_y", "tool_z")


class Physics(dm_mujoco.Physics):
    """Connector-insert physics with named accessors for the quantities the task uses."""

    def plug_tip(self) -> np.ndarray:
        """Centre of the plug's bottom face."""
        return self.named.data.site_xpos["plug_tip"].copy()

    def hole(self) -> np.ndarray:
        """Centre of the hole's floor."""
        return self.named.data.site_xpos["hole"].copy()

    def misalignment(self) -> float:
        """Largest of |dx|, |dy| between plug and hole axes [m]."""
        return float(np.max(np.abs((self.plug_tip() - self.hole())[:2])))

    def insertion_depth(self) -> float:
        """How far the plug bottom is below the rim [m] (negative: above it)."""
        return RIM_HEIGHT - float(self.plug_tip()[2])

    def tool_velocity(self) -> np.ndarray:
        return self.named.data.qvel[list(_TOOL_JOINTS)].copy()

    def servo_targets(self) -> np.ndarray:
        return self.named.data.ctrl[list(_TOOL_JOINTS)].copy()


def make_physics() -> Physics:
    path = importlib.resources.files("dreaming_cli.assets") / "connector_insert.xml"
    return Physics.from_xml_path(str(path))


class ConnectorInsert(base.Task):
    """Insert the plug into the socket; see the module docstring for every choice."""

    def action_spec(self, physics):
        return specs.BoundedArray((3,), np.float64, -1.0, 1.0, name="tool_target_step")

    def initialize_episode(self, physics):
        physics.named.model.body_pos["socket", :2] = self.random.uniform(
            -SOCKET_RANGE, SOCKET_RANGE, size=2)
        start = np.array([0.0, 0.0, RIM_HEIGHT + START_HEIGHT])
        physics.named.data.qpos[list(_TOOL_JOINTS)] = start
        physics.named.data.ctrl[list(_TOOL_JOINTS)] = start
        super().initialize_episode(physics)

    def before_step(self, action, physics):
        refuse_non_finite("Connector-insert", action)  # a NaN would stay in the servo targets
        targets = physics.servo_targets() + MAX_STEP * np.clip(action, -1.0, 1.0)
        low, high = physics.model.actuator_ctrlrange.T
        physics.named.data.ctrl[list(_TOOL_JOINTS)] = np.clip(targets, low, high)

    def get_observation(self, physics):
        return collections.OrderedDict(
            plug_tip=physics.plug_tip(),
            tool_velocity=physics.tool_velocity(),
            hole=physics.hole(),
        )

    def get_reward(self, physics):
        return reward(physics.misalignment(), physics.insertion_depth())


def reward(misalignment: float, depth: float) -> float:
    """`align * (0.5 * approach + 0.5 * insert)`; see the module docstring."""
    align = rewards.tolerance(misalignment, bounds=(0.0, ALIGN_TOLERANCE),
                              margin=ALIGN_MARGIN, sigmoid="gaussian")
    approach = np.clip(1.0 + depth / START_HEIGHT, 0.0, 1.0)
    insert = np.clip(depth / FULL_INSERTION, 0.0, 1.0)
    return float(align * (0.5 * approach + 0.5 * insert))


def make(random=None, environment_kwargs=None) -> control.Environment:
    """Connector-insert as a dm_control environment."""
    return control.Environment(
        make_physics(), ConnectorInsert(random=random), time_limit=TIME_LIMIT,
        control_timestep=CONTROL_TIMESTEP, **(environment_kwargs or {}))


def oracle_policy(physics: Physics, action_repeat: int = 1) -> np.ndarray:
    """Scripted expert from the true state: align above the hole, then descend into it.

    It steers the servo target (not the measured position) so that the force-limited servo is
    never wound up against the rim: xy to the hole's axis; z down to the floor once aligned to a
    fifth of the clearance, otherwise to 1 mm above the rim. With `action_repeat` R its action
    is held for R env steps, so it moves the target by up to R steps' worth, landing on the goal.
    """
    hole, target = physics.hole(), physics.servo_targets()
    aligned = physics.misalignment() < CLEARANCE / 5
    goal_z = hole[2] - 0.0005 if aligned else RIM_HEIGHT + 0.001
    goal = np.array([hole[0], hole[1], goal_z])
    return np.clip((goal - target) / (MAX_STEP * action_repeat), -1.0, 1.0)
