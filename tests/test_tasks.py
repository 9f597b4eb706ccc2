"""The custom tasks, UR5-reach and Connector-insert, with real MuJoCo physics and rendering."""
from __future__ import annotations

from dreaming_cli.envs.gl import select_gl_backend

select_gl_backend()  # before anything imports dm_control: its renderer fixes the backend

import itertools  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dreaming_cli.errors import UserError  # noqa: E402
from dreaming_cli.tasks import TASKS, connector_insert, ur5_model, ur5_reach  # noqa: E402

EPISODE_STEPS = 1000
RANDOM_SEEDS = (0, 1, 2)
ORACLE_SEED = 0


def run_episode(module, policy: str, seed: int, **make_kwargs):
    """Return the per-step rewards of one full episode of `policy` ("oracle" or "random")."""
    env = module.make(random=seed, **make_kwargs)
    rng = np.random.default_rng(seed)
    time_step, rewards = env.reset(), []
    while not time_step.last():
        if policy == "oracle":
            action = module.oracle_policy(env.physics)
        else:
            action = rng.uniform(-1.0, 1.0, env.action_spec().shape)
        time_step = env.step(action)
        rewards.append(time_step.reward)
    return np.array(rewards)


@pytest.fixture(scope="module", params=sorted(TASKS))
def episodes(request):
    """One oracle and three random episodes of each task, shared by the score tests."""
    module = TASKS[request.param]
    return module, {
        "oracle": [run_episode(module, "oracle", ORACLE_SEED)],
        "random": [run_episode(module, "random", seed) for seed in RANDOM_SEEDS],
    }


# --- Both tasks ------------------------------------------------------------------------------


def test_registry_names_both_tasks_with_their_metadata():
    assert set(TASKS) == {"ur5-reach", "connector-insert"}
    for module in TASKS.values():
        assert isinstance(module.VERSION, str) and module.VERSION
        assert module.make(random=0).action_spec().shape == (module.ACTION_DIM,)
        assert isinstance(module.DESCRIPTION, str) and "\n" not in module.DESCRIPTION
        assert callable(module.make) and callable(module.oracle_policy)
    assert ur5_reach.CAMERAS == ("front", "side")
    assert connector_insert.CAMERAS == ("closeup",)


def test_importing_tasks_imports_neither_dm_control_nor_robot_descriptions():
    code = ("import sys, dreaming_cli.tasks; assert 'dm_control' not in sys.modules; "
            "dreaming_cli.tasks.TASKS; assert 'robot_descriptions' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_episode_is_1000_steps_and_rewards_lie_in_unit_interval(episodes):
    _, runs = episodes
    for rewards in runs["oracle"] + runs["random"]:
        assert len(rewards) == EPISODE_STEPS
        assert np.all((rewards >= 0.0) & (rewards <= 1.0))


def test_oracle_scores_high_and_random_low(episodes):
    module, runs = episodes
    oracle = runs["oracle"][0].sum()
    random = np.mean([rewards.sum() for rewards in runs["random"]])
    # Measured (docs/tasks.md): oracle ~940 (UR5-reach), ~983 (Connector-insert); random mean
    # over 20 seeds ~36 and ~15.
    assert oracle >= 800, (module.__name__, oracle)
    assert random < 200, (module.__name__, random)
    assert oracle - random > 600


@pytest.mark.parametrize("name", sorted(TASKS))
def test_same_seed_same_episode_other_seed_other(name):
    def first_observations(seed):
        env = TASKS[name].make(random=seed)
        first = env.reset().observation
        second = env.step(np.full(env.action_spec().shape, 0.5)).observation
        return np.concatenate([np.ravel(v) for v in (*first.values(), *second.values())])

    assert np.array_equal(first_observations(7), first_observations(7))
    assert np.array_equal(first_observations(np.random.RandomState(7)), first_observations(7))
    assert not np.allclose(first_observations(7), first_observations(8))


@pytest.mark.parametrize("name", sorted(TASKS))
def test_observations_are_float_arrays_and_action_spec_is_unit_box(name):
    env = TASKS[name].make(random=0)
    spec = env.action_spec()
    assert np.all(spec.minimum == -1.0) and np.all(spec.maximum == 1.0)
    for value in env.reset().observation.values():
        assert value.dtype == np.float64


@pytest.mark.parametrize("name", sorted(TASKS))
def test_each_camera_renders_64x64_uint8_hwc(name):
    env = TASKS[name].make(random=0)
    env.reset()
    for camera in TASKS[name].CAMERAS:
        image = env.physics.render(64, 64, camera_id=camera)
        assert image.shape == (64, 64, 3) and image.dtype == np.uint8
        assert image.std() > 10  # a scene, not a blank frame


@pytest.mark.parametrize("name", sorted(TASKS))
def test_a_non_finite_action_is_refused_before_it_reaches_the_servo_targets(name):
    """The bare task too (not only `make_env`): once a NaN sat in a servo target, every later
    step failed with MuJoCo's PhysicsError until reset()."""
    env = TASKS[name].make(random=0)
    env.reset()
    targets = env.physics.data.ctrl.copy()
    for value in (np.nan, np.inf):
        with pytest.raises(ValueError, match="refuses a non-finite action"):
            env.step(np.array([0.0, value, 0.0]))
    np.testing.assert_array_equal(env.physics.data.ctrl, targets)
    assert env.step(np.full(3, 0.5)).mid()


# --- UR5-reach -------------------------------------------------------------------------------


def test_bundled_ur5_follows_the_dh_parameters():
    physics = ur5_reach.make_physics(ur5_model.bundled())
    joints = ur5_reach._arm_joints()
    rng = np.random.default_rng(0)
    configurations = [np.zeros(6), ur5_model.bundled().home] + [
        rng.uniform(-np.pi, np.pi, 6) for _ in range(4)]
    for q in configurations:
        physics.named.data.qpos[joints] = q
        physics.forward()
        expected = ur5_model.dh_forward_kinematics(q)
        np.testing.assert_allclose(physics.named.data.site_xpos["ur5/flange"], expected[:3, 3],
                                   atol=1e-9)
        np.testing.assert_allclose(physics.named.data.site_xmat["ur5/flange"].reshape(3, 3),
                                   expected[:3, :3], atol=1e-9)
    # The arm stretched out (all joints 0) reaches a2 + a3 = 0.81725 m along +x.
    np.testing.assert_allclose(ur5_model.dh_forward_kinematics(np.zeros(6))[0, 3], 0.81725)


def test_every_corner_of_the_goal_box_is_reached():
    env = ur5_reach.make(random=0)
    for corner in itertools.product(*zip(ur5_reach.GOAL_LOW, ur5_reach.GOAL_HIGH)):
        env.reset()
        env.physics.named.data.mocap_pos["goal"] = corner
        for _ in range(250):
            env.step(ur5_reach.oracle_policy(env.physics))
        assert np.linalg.norm(env.physics.tip_to_goal()) < 0.2 * ur5_reach.GOAL_RADIUS, corner


def test_goals_fall_in_the_goal_box_and_the_start_is_far_from_them():
    env = ur5_reach.make(random=0)
    for _ in range(20):
        observation = env.reset().observation
        assert np.all(observation["goal"] >= ur5_reach.GOAL_LOW)
        assert np.all(observation["goal"] <= ur5_reach.GOAL_HIGH)
        assert np.linalg.norm(observation["goal"] - observation["tool_tip"]) > 0.3


def test_zero_action_holds_the_arm_still():
    env = ur5_reach.make(random=0)
    start = env.reset().observation["tool_tip"]
    for _ in range(100):
        observation = env.step(np.zeros(3)).observation
    np.testing.assert_allclose(observation["tool_tip"], start, atol=1e-3)


def test_unknown_robot_model_is_a_user_error():
    with pytest.raises(UserError, match="bundled, menagerie"):
        ur5_reach.make(robot="ur10")


def test_bundled_environment_records_its_robot_model():
    assert ur5_reach.make().task.robot_model == "bundled-ur5-dh"


# --- UR5-reach with MuJoCo Menagerie's UR5e, offline ----------------------------------------

# A stand-in for universal_robots_ur5e/ur5e.xml with Menagerie's kinematics, names and servo
# classes, capsules for its meshes, and one mesh file so that relative asset paths are exercised.
FAKE_UR5E_XML = """
<mujoco model="ur5e">
  <compiler angle="radian" meshdir="assets" autolimits="true"/>
  <default>
    <joint axis="0 1 0" range="-6.28319 6.28319"/>
    <position ctrlrange="-6.2831 6.2831"/>
    <default class="size3">
      <joint armature="0.1" damping="200"/>
      <position kp="3500" forcerange="-150 150"/>
      <default class="size3_limited">
        <joint range="-3.1415 3.1415"/>
        <position ctrlrange="-3.1415 3.1415"/>
      </default>
    </default>
    <default class="size1">
      <joint armature="0.1" damping="15"/>
      <position kp="3000" forcerange="-28 28"/>
    </default>
  </default>
  <asset><mesh file="base_0.obj"/></asset>
  <worldbody>
    <body name="base" quat="1 0 0 1">
      <geom mesh="base_0" contype="0" conaffinity="0"/>
      <body name="shoulder_link" pos="0 0 0.163">
        <joint name="shoulder_pan_joint" class="size3" axis="0 0 1"/>
        <geom type="capsule" size="0.06 0.06" pos="0 0 -0.04"/>
        <body name="upper_arm_link" pos="0 0.138 0" quat="1 0 1 0">
          <joint name="shoulder_lift_joint" class="size3"/>
          <geom type="capsule" size="0.05 0.2" pos="0 0 0.2"/>
          <body name="forearm_link" pos="0 -0.131 0.425">
            <joint name="elbow_joint" class="size3_limited"/>
            <geom type="capsule" size="0.038 0.19" pos="0 0 0.2"/>
            <body name="wrist_1_link" pos="0 0 0.392" quat="1 0 1 0">
              <joint name="wrist_1_joint" class="size1"/>
              <geom type="capsule" size="0.04 0.07" pos="0 0.05 0" quat="1 1 0 0"/>
              <body name="wrist_2_link" pos="0 0.127 0">
                <joint name="wrist_2_joint" axis="0 0 1" class="size1"/>
                <geom type="capsule" size="0.04 0.06" pos="0 0 0.04"/>
                <body name="wrist_3_link" pos="0 0 0.1">
                  <joint name="wrist_3_joint" class="size1"/>
                  <geom type="cylinder" size="0.04 0.02" pos="0 0.08 0" quat="1 1 0 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position class="size3" name="shoulder_pan" joint="shoulder_pan_joint"/>
    <position class="size3" name="shoulder_lift" joint="shoulder_lift_joint"/>
    <position class="size3_limited" name="elbow" joint="elbow_joint"/>
    <position class="size1" name="wrist_1" joint="wrist_1_joint"/>
    <position class="size1" name="wrist_2" joint="wrist_2_joint"/>
    <position class="size1" name="wrist_3" joint="wrist_3_joint"/>
  </actuator>
</mujoco>
"""
TETRAHEDRON_OBJ = (
    "v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.05\nf 1 3 2\n"
    "f 1 2 4\nf 1 4 3\nf 2 3 4\n"
)


@pytest.fixture
def fresh_robot_descriptions(monkeypatch):
    """Forget the imported Menagerie description: it reads the cache path when imported."""
    module = "robot_descriptions.ur5e_mj_description"
    monkeypatch.delitem(sys.modules, module, raising=False)
    monkeypatch.delenv("ROBOT_DESCRIPTION_COMMIT", raising=False)
    yield monkeypatch
    sys.modules.pop(module, None)


def git(*args, cwd):
    subprocess.run(["git", "-c", "user.name=test", "-c", "user.email=test@example.com", *args],
                   cwd=cwd, check=True, capture_output=True)


def test_menagerie_ur5e_loads_from_the_robot_descriptions_cache(tmp_path,
                                                                fresh_robot_descriptions):
    # robot_descriptions looks for a clone of mujoco_menagerie at the commit it is asked for,
    # in $ROBOT_DESCRIPTIONS_CACHE/mujoco_menagerie-<commit>/mujoco_menagerie, and uses it
    # without network when HEAD is that commit. Build such a clone locally.
    build = tmp_path / "build"
    (build / "universal_robots_ur5e" / "assets").mkdir(parents=True)
    (build / "universal_robots_ur5e" / "ur5e.xml").write_text(FAKE_UR5E_XML)
    (build / "universal_robots_ur5e" / "assets" / "base_0.obj").write_text(TETRAHEDRON_OBJ)
    git("init", "-q", cwd=build)
    git("add", ".", cwd=build)
    git("commit", "-q", "-m", "ur5e", cwd=build)
    sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=build, check=True,
                         capture_output=True, text=True).stdout.strip()
    clone = tmp_path / "cache" / f"mujoco_menagerie-{sha}" / "mujoco_menagerie"
    clone.parent.mkdir(parents=True)
    build.rename(clone)
    fresh_robot_descriptions.setenv("ROBOT_DESCRIPTIONS_CACHE", str(tmp_path / "cache"))
    fresh_robot_descriptions.setenv("ROBOT_DESCRIPTION_COMMIT", sha)
    fresh_robot_descriptions.setenv("GIT_ALLOW_PROTOCOL", "file")  # a fetch would fail, not hang

    env = ur5_reach.make(random=0, robot="menagerie")
    assert env.task.robot_model == f"menagerie-ur5e@{sha}"
    assert env.physics.model.nmesh == 1
    env.reset()
    # Menagerie's home pose faces the goal box like the bundled arm's, so the oracle works.
    tip = env.physics.tool_tip()
    assert tip[0] > 0.2 and tip[2] > ur5_reach.GOAL_HIGH[2]
    rewards = [env.step(ur5_reach.oracle_policy(env.physics)).reward for _ in range(300)]
    assert np.isclose(rewards[-1], 1.0)


def test_menagerie_without_cache_or_network_is_a_clear_user_error(tmp_path,
                                                                  fresh_robot_descriptions):
    fresh_robot_descriptions.setenv("ROBOT_DESCRIPTIONS_CACHE", str(tmp_path / "empty"))
    fresh_robot_descriptions.setenv("GIT_ALLOW_PROTOCOL", "file")  # no https: as if offline
    started = time.monotonic()
    with pytest.raises(UserError, match="Menagerie UR5e is unavailable.*robot='bundled'"):
        ur5_reach.make(robot="menagerie")
    assert time.monotonic() - started < 10


# --- Connector-insert ------------------------------------------------------------------------


def place_tool(physics, xyz):
    """Put the plug and its servo target at `xyz` (the plug's bottom centre)."""
    physics.named.data.qpos[["tool_x", "tool_y", "tool_z"]] = xyz
    physics.named.data.ctrl[["tool_x", "tool_y", "tool_z"]] = xyz
    physics.forward()


@pytest.mark.parametrize("offset_mm", [(1.0, 0.0), (0.0, 1.0), (0.7, -0.7), (-3.0, 2.0)])
def test_misaligned_plug_stops_on_the_rim(offset_mm):
    env = connector_insert.make(random=0)
    env.reset()
    physics = env.physics
    offset = np.array(offset_mm) * 1e-3
    place_tool(physics, [*(physics.hole()[:2] + offset), connector_insert.RIM_HEIGHT + 0.002])
    for _ in range(200):  # full speed down, the servo pushing with its 2 N limit
        time_step = env.step(np.array([0.0, 0.0, -1.0]))
    assert physics.insertion_depth() < 2e-5  # resting on the rim: < 0.02 mm into the wall
    assert physics.plug_tip()[2] < connector_insert.RIM_HEIGHT + 1e-4  # and touching it
    assert time_step.reward <= 0.5


def test_aligned_plug_goes_in_to_full_depth_for_reward_one():
    env = connector_insert.make(random=0)
    env.reset()
    physics = env.physics
    # Off-centre by 0.4 mm: inside the 0.5 mm clearance, so the plug must slide in.
    place_tool(physics, [*(physics.hole()[:2] + 4e-4), connector_insert.RIM_HEIGHT + 0.002])
    for _ in range(200):
        time_step = env.step(np.array([0.0, 0.0, -1.0]))
    assert physics.insertion_depth() > connector_insert.FULL_INSERTION
    assert physics.insertion_depth() < connector_insert.HOLE_DEPTH + 2e-5  # floor holds too
    assert time_step.reward == 1.0


def test_socket_appears_within_its_range_and_the_clearance_is_about_a_pixel():
    env = connector_insert.make(random=0)
    for _ in range(20):
        hole = env.reset().observation["hole"]
        assert np.all(np.abs(hole[:2]) <= connector_insert.SOCKET_RANGE)
    # Width of the scene at the socket, seen by the 64-pixel close-up camera.
    physics = env.physics
    camera = physics.named.model.cam_pos["closeup"]
    distance = np.linalg.norm(camera - np.array([0.0, 0.0, connector_insert.RIM_HEIGHT]))
    fovy = np.deg2rad(physics.named.model.cam_fovy["closeup"])
    metres_per_pixel = 2 * distance * np.tan(fovy / 2) / 64
    assert 0.8 < connector_insert.CLEARANCE / metres_per_pixel < 2.0
