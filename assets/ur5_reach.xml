<!--
  UR5-reach scene without the robot: a table, the floor, lights, the agent's two cameras and the
  goal marker. tasks/ur5_reach.py attaches a UR5 (bundled ur5_dh.xml or MuJoCo Menagerie's UR5e)
  at the frame "robot_mount", so the scene is the same whichever robot model is used.

  World origin: the robot base, on the table top (z = 0). The goal box lies in front of the robot
  (+x); the "front" camera looks back at the robot along -x, the "side" camera along +y.
-->
<mujoco model="ur5_reach">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.1 0.1 0.1"/>
    <map shadowclip="2"/>
    <quality shadowsize="4096"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.65 0.78" rgb2="0.12 0.14 0.18"
             width="512" height="3072"/>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.22 0.25 0.30" rgb2="0.16 0.18 0.22"
             width="512" height="512" mark="edge" markrgb="0.3 0.33 0.38"/>
    <material name="floor" texture="floor" texrepeat="6 6" reflectance="0.05"/>
    <texture name="table" type="2d" builtin="checker" rgb1="0.78 0.68 0.52" rgb2="0.70 0.60 0.45"
             width="256" height="256"/>
    <material name="table" texture="table" texrepeat="4 3" specular="0.2"/>
    <material name="table_leg" rgba="0.35 0.30 0.25 1"/>
    <material name="goal" rgba="0.1 0.95 0.2 1" emission="0.6"/>
    <material name="tool_tip" rgba="1.0 0.45 0.05 1" emission="0.3"/>
    <material name="tool" rgba="0.15 0.15 0.15 1"/>
  </asset>

  <worldbody>
    <light name="key" directional="true" pos="1 -1 3" dir="-0.3 0.3 -1" diffuse="0.6 0.6 0.6"
           castshadow="true"/>
    <light name="fill" directional="true" pos="-1 1 3" dir="0.3 -0.3 -1" diffuse="0.25 0.25 0.25"
           castshadow="false"/>

    <geom name="floor" type="plane" size="4 4 0.1" pos="0 0 -0.75" material="floor"/>
    <body name="table">
      <geom name="table_top" type="box" size="0.55 0.6 0.025" pos="0.35 0 -0.025" material="table"/>
      <geom type="box" size="0.025 0.025 0.35" pos="-0.15 -0.55 -0.4" material="table_leg"/>
      <geom type="box" size="0.025 0.025 0.35" pos="-0.15 0.55 -0.4" material="table_leg"/>
      <geom type="box" size="0.025 0.025 0.35" pos="0.85 -0.55 -0.4" material="table_leg"/>
      <geom type="box" size="0.025 0.025 0.35" pos="0.85 0.55 -0.4" material="table_leg"/>
    </body>

    <frame name="robot_mount" pos="0 0 0"/>

    <!-- Static point the cameras aim at: the middle of the goal box, a little towards the base. -->
    <body name="look_at" pos="0.28 0 0.37"/>
    <camera name="front" mode="targetbody" target="look_at" pos="1.65 0.3 0.85" fovy="45"/>
    <camera name="side" mode="targetbody" target="look_at" pos="0.35 -1.5 0.65" fovy="45"/>

    <!-- The goal marker is a mocap body, so the task moves it without touching the model. -->
    <body name="goal" mocap="true" pos="0.45 0 0.25">
      <geom name="goal" type="sphere" size="0.05" material="goal" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
