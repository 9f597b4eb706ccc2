<!--
  Connector-insert: a gripper holding a millimetre-sized plug above a socket on a circuit board.
  Lengths in metres; the board top is z = 0. tasks/connector_insert.py moves the socket body.

  Plug (the part that goes in): 3 x 5 mm, 6 mm long. Socket hole: 4 x 6 mm, 4 mm deep, so the
  clearance is 0.5 mm per side (1 mm in total) on both axes. The socket is 4 wall boxes on a
  floor box, 3 mm thick walls: a misaligned plug lands on a wall top (the rim) and stays there.

  The tool is a Cartesian gripper: three slide joints (x, y, z) with position servos, heavily
  damped and force-limited (2 N), so a plug pushed onto the rim cannot be forced through it.
  The tool frame's origin is the centre of the plug's bottom face.

  Contacts: the plug and the socket use stiff contacts (solref 2 ms, solimp width 0.1 mm) so
  penetration stays far below the clearance; the timestep is 0.5 ms (4 steps per contact time
  constant) and the plug moves at most ~0.1 m/s (joint damping), i.e. 0.05 mm per physics step,
  so it cannot tunnel through a 3 mm wall or a 1 mm floor.
-->
<mujoco model="connector_insert">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0005" integrator="implicitfast"/>
  <statistic extent="0.06" center="0 0 0.005"/>

  <visual>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.35 0.35 0.35" specular="0.05 0.05 0.05"/>
    <map znear="0.01" zfar="50"/>
    <quality shadowsize="4096"/>
  </visual>

  <default>
    <default class="contact">
      <geom solref="0.002 1" solimp="0.95 0.99 0.0001" friction="0.3 0.005 0.0001" condim="3"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0"/>
    </default>
  </default>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.5 0.55 0.6" rgb2="0.1 0.1 0.12"
             width="256" height="1536"/>
    <texture name="board" type="2d" builtin="checker" rgb1="0.06 0.36 0.17" rgb2="0.05 0.33 0.16"
             width="256" height="256" mark="edge" markrgb="0.10 0.45 0.22"/>
    <material name="board" texture="board" texrepeat="10 10" specular="0.3"/>
    <material name="housing" rgba="0.16 0.16 0.18 1" specular="0.3" shininess="0.3"/>
    <material name="pad" rgba="1.0 0.85 0.35 1" emission="0.5" specular="0.8"/>
    <material name="plug" rgba="0.85 0.86 0.9 1" specular="0.9" shininess="0.8"/>
    <material name="overmould" rgba="0.9 0.35 0.1 1" specular="0.3"/>
    <material name="finger" rgba="0.35 0.38 0.45 1" specular="0.4"/>
  </asset>

  <worldbody>
    <light name="top" pos="0.01 -0.02 0.15" dir="-0.066 0.13 -1" mode="fixed"
           cutoff="25" exponent="2" diffuse="0.7 0.7 0.7" castshadow="true"/>
    <geom name="board" type="box" size="0.06 0.06 0.0008" pos="0 0 -0.0008" material="board"
          class="contact"/>

    <body name="socket" pos="0 0 0">
      <geom name="socket_floor" class="contact" type="box" size="0.005 0.006 0.0005"
            pos="0 0 0.0005" material="housing"/>
      <geom name="wall_px" class="contact" type="box" size="0.0015 0.006 0.002"
            pos="0.0035 0 0.003" material="housing"/>
      <geom name="wall_nx" class="contact" type="box" size="0.0015 0.006 0.002"
            pos="-0.0035 0 0.003" material="housing"/>
      <geom name="wall_py" class="contact" type="box" size="0.002 0.0015 0.002"
            pos="0 0.0045 0.003" material="housing"/>
      <geom name="wall_ny" class="contact" type="box" size="0.002 0.0015 0.002"
            pos="0 -0.0045 0.003" material="housing"/>
      <!-- Gold contact pad on the hole floor: shows the gap as a bright line around the plug. -->
      <geom name="pad" class="visual" type="box" size="0.002 0.003 0.00005" pos="0 0 0.00105"
            material="pad"/>
      <site name="hole" pos="0 0 0.001" size="0.0005" group="4"/>
    </body>

    <body name="tool" pos="0 0 0" gravcomp="1">
      <inertial pos="0 0 0.008" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
      <joint name="tool_x" type="slide" axis="1 0 0" range="-0.012 0.012" damping="20"/>
      <joint name="tool_y" type="slide" axis="0 1 0" range="-0.012 0.012" damping="20"/>
      <joint name="tool_z" type="slide" axis="0 0 1" range="0.0005 0.025" damping="20"/>
      <geom name="plug" class="contact" type="box" size="0.0015 0.0025 0.003" pos="0 0 0.003"
            material="plug"/>
      <geom name="overmould" class="visual" type="box" size="0.0025 0.004 0.003" pos="0 0 0.009"
            material="overmould"/>
      <geom name="finger_px" class="visual" type="box" size="0.0007 0.003 0.004" pos="0.0032 0 0.011"
            material="finger"/>
      <geom name="finger_nx" class="visual" type="box" size="0.0007 0.003 0.004" pos="-0.0032 0 0.011"
            material="finger"/>
      <geom name="palm" class="visual" type="box" size="0.0045 0.004 0.0015" pos="0 0 0.0165"
            material="finger"/>
      <geom name="wrist" class="visual" type="cylinder" size="0.002 0.006" pos="0 0 0.024"
            material="finger"/>
      <site name="plug_tip" pos="0 0 0" size="0.0005" group="4"/>
    </body>

    <camera name="closeup" pos="-0.0193 -0.0334 0.054" xyaxes="0.866 -0.5 0 0.383 0.663 0.643" fovy="28"/>
  </worldbody>

  <actuator>
    <position name="tool_x" joint="tool_x" kp="1000" forcerange="-2 2" ctrlrange="-0.012 0.012"/>
    <position name="tool_y" joint="tool_y" kp="1000" forcerange="-2 2" ctrlrange="-0.012 0.012"/>
    <position name="tool_z" joint="tool_z" kp="1000" forcerange="-2 2" ctrlrange="0.0005 0.025"/>
  </actuator>
</mujoco>
