"""The UR5 arm of UR5-reach: the bundled DH model, or MuJoCo Menagerie's UR5e on request.

Both come back as a `RobotModel`: an `mujoco.MjSpec` to attach into the scene, the joint
configuration the episode starts from, where on the last link the tool goes, and a name the
training run stores so a score says which arm produced it.

The bundled model (assets/ur5_dh.xml) is written from the UR5 (CB3) Denavit-Hartenberg
parameters below; `dh_forward_kinematics` is the textbook formula, which the tests hold the MJCF
against. It needs nothing but this package, so the task runs offline.

The Menagerie model comes from `robot_descriptions`, which git-clones MuJoCo Menagerie into its
cache when its module is *imported*, and fails without network. It is therefore imported only
here, only when asked for, and its failure becomes a `UserError` naming the offline fallback.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.resources
import os

import mujoco
import numpy as np

from dreaming_cli.errors import UserError

# UR5 (CB3) standard DH parameters [m, rad]:
# frame i = frame i-1 * Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
DH_D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
DH_A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
DH_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)

# Joint and actuator names, shared by the bundled model and Menagerie's UR5e.
JOINTS = (
    "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
    "wrist_1_joint", "wrist_2_joint", "wrist_3_joint",
)
ACTUATORS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")

ROBOTS = ("bundled", "menagerie")
BUNDLED_NAME = "bundled-ur5-dh"


@dataclasses.dataclass
class RobotModel:
    """A UR5 ready to attach: its spec, start pose, tool mount and provenance."""

    name: str
    """Which model this is, for the run's records: "bundled-ur5-dh" or "menagerie-ur5e@<sha>"."""
    spec: mujoco.MjSpec
    home: np.ndarray
    """Joint angles (JOINTS order) at the start of every episode: upper arm up, forearm forward
    (+x), tool pointing down."""
    tool_body: str
    """Body of the last link; the tool is attached to it at `tool_pos`/`tool_quat`."""
    tool_pos: tuple[float, float, float]
    tool_quat: tuple[float, float, float, float]
    """Rotates the tool's +z (its pointing direction) onto the flange's outward axis."""


def dh_forward_kinematics(q) -> np.ndarray:
    """4x4 pose of the tool flange (DH frame 6) in the mount frame, for joint angles `q`.

    The mount frame is the DH base frame turned 180 degrees about z, as in assets/ur5_dh.xml.
    """
    pose = np.diag([-1.0, -1.0, 1.0, 1.0])
    for theta, d, a, alpha in zip(q, DH_D, DH_A, DH_ALPHA):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        pose = pose @ np.array([
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ])
    return pose


def bundled_xml_path() -> str:
    return str(importlib.resources.files("dreaming_cli.assets") / "ur5_dh.xml")


def bundled() -> RobotModel:
    return RobotModel(
        name=BUNDLED_NAME,
        spec=mujoco.MjSpec.from_file(bundled_xml_path()),
        home=np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0]),
        tool_body="wrist_3_link",
        tool_pos=(0.0, 0.0, DH_D[5]),
        tool_quat=(1.0, 0.0, 0.0, 0.0),
    )


def menagerie() -> RobotModel:
    """MuJoCo Menagerie's UR5e via `robot_descriptions` (clones Menagerie on first use)."""
    try:
        description = importlib.import_module("robot_descriptions.ur5e_mj_description")
    except Exception as error:  # GitCommandError, ImportError, OSError: all mean "not available"
        cache = os.environ.get("ROBOT_DESCRIPTIONS_CACHE", "~/.cache/robot_descriptions")
        raise UserError(
            "The MuJoCo Menagerie UR5e is unavailable (robot_descriptions could not fetch "
            f"mujoco_menagerie into {cache}; it needs network on first use: "
            f"{type(error).__name__}). Use the bundled model: robot='bundled'."
        ) from error
    spec = mujoco.MjSpec.from_file(description.MJCF_PATH)
    _absolutize_asset_paths(spec, os.path.dirname(description.MJCF_PATH))
    return RobotModel(
        name=f"menagerie-ur5e@{_git_head(description.REPOSITORY_PATH)}",
        spec=spec,
        # Menagerie's own "home" keyframe; its base is turned 90 degrees where the bundled
        # model's is turned 180, hence the pan angle differs by -pi/2 for the same pose.
        home=np.array([-np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0]),
        tool_body="wrist_3_link",
        # Menagerie's tool flange ("attachment_site") is 0.1 m along the last link's +y.
        tool_pos=(0.0, 0.1, 0.0),
        tool_quat=(np.sqrt(0.5), -np.sqrt(0.5), 0.0, 0.0),
    )


def load(robot: str) -> RobotModel:
    if robot == "bundled":
        return bundled()
    if robot == "menagerie":
        return menagerie()
    raise UserError(f"Unknown UR5 model {robot!r}; choose one of {', '.join(ROBOTS)}")


def _absolutize_asset_paths(spec: mujoco.MjSpec, model_dir: str) -> None:
    """Make mesh and texture files absolute, so they still resolve once attached elsewhere."""
    for elements, subdir in ((spec.meshes, spec.meshdir), (spec.textures, spec.texturedir)):
        for element in elements:
            if element.file and not os.path.isabs(element.file):
                element.file = os.path.join(model_dir, subdir or "", element.file)
    spec.meshdir = ""
    spec.texturedir = ""


def _git_head(path: str) -> str:
    """The commit checked out at `path`, or the path itself when it is no git checkout."""
    try:
        import git  # GitPython, a dependency of robot_descriptions

        return git.Repo(path, search_parent_directories=True).head.commit.hexsha
    except Exception:  # no repository, no commit, no GitPython: the path is the next best record
        return path
