<!--
  Universal Robots UR5 (CB3), built from its published Denavit-Hartenberg parameters with
  primitive geoms, so the task suite has a UR5 that needs no download and no mesh files.

      joint  theta   d [m]      a [m]      alpha
        1    q1      0.089159   0          +pi/2
        2    q2      0         -0.425       0
        3    q3      0         -0.39225     0
        4    q4      0.10915    0          +pi/2
        5    q5      0.09465    0          -pi/2
        6    q6      0.0823     0           0

  Standard DH: frame i = frame i-1 * Rz(q_i) * Tz(d_i) * Tx(a_i) * Rx(alpha_i). Each body below
  *is* frame i-1 with joint i a hinge about its local z at its origin, so the child body of
  joint i sits at pos="a_i 0 d_i" with quat = Rx(alpha_i) (quat(Rx(+90deg)) = 0.7071068 0.7071068
  0 0). The site "flange" is frame 6, the tool flange. tests/test_tasks.py checks the site
  against the DH formula at several configurations.

  The base body is rotated 180 deg about z, as UR's own base_link is against the DH base frame:
  with every joint at 0 the arm then stretches out along +x of the mount.

  Geoms are visual and collide only with other bodies' geoms of contype 1 (the table), never with
  the arm itself (contype 2, conaffinity 1). The lateral shoulder/elbow offsets of the real arm
  (0.13585 and -0.1197 m, summing with the wrist to d4) are drawn on the links so it looks like
  a UR5; kinematically DH carries the whole offset in d4, which is exact for the tool flange.
  Joint damping, armature, servo gains and force limits follow MuJoCo Menagerie's UR5e (the same
  joint sizes), so both robot models of UR5-reach respond alike.
-->
<mujoco model="ur5_dh">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="ur5">
      <joint axis="0 0 1" range="-6.28319 6.28319"/>
      <geom contype="2" conaffinity="1" density="1000" material="ur5_grey"/>
      <position ctrlrange="-6.2831 6.2831"/>
      <default class="big">
        <joint armature="0.1" damping="200"/>
        <position kp="3500" forcerange="-150 150"/>
      </default>
      <default class="small">
        <joint armature="0.1" damping="15"/>
        <position kp="3000" forcerange="-28 28"/>
      </default>
      <default class="housing">
        <geom type="cylinder" material="ur5_blue"/>
      </default>
      <default class="link">
        <geom type="capsule" material="ur5_grey"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="ur5_grey" rgba="0.82 0.82 0.84 1" specular="0.5" shininess="0.3"/>
    <material name="ur5_blue" rgba="0.30 0.55 0.80 1" specular="0.5" shininess="0.3"/>
    <material name="ur5_black" rgba="0.08 0.08 0.08 1" specular="0.3" shininess="0.2"/>
  </asset>

  <worldbody>
    <body name="base" quat="0 0 0 1" childclass="ur5" gravcomp="1">
      <geom name="base" type="cylinder" size="0.075 0.03" pos="0 0 0.03" material="ur5_black"/>
      <body name="shoulder_link" gravcomp="1">
        <joint name="shoulder_pan_joint" class="big"/>
        <geom class="housing" size="0.06 0.045" pos="0 0 0.045"/>
        <body name="upper_arm_link" pos="0 0 0.089159" quat="0.70710678 0.70710678 0 0" gravcomp="1">
          <joint name="shoulder_lift_joint" class="big"/>
          <geom class="housing" size="0.06 0.068" pos="0 0 0.068"/>
          <geom class="link" size="0.05" fromto="0 0 0.13585 -0.425 0 0.13585"/>
          <body name="forearm_link" pos="-0.425 0 0" gravcomp="1">
            <joint name="elbow_joint" class="big" range="-3.1415 3.1415"/>
            <geom class="housing" size="0.05 0.06" pos="0 0 0.076"/>
            <geom class="link" size="0.04" fromto="0 0 0.01615 -0.39225 0 0.01615"/>
            <body name="wrist_1_link" pos="-0.39225 0 0" gravcomp="1">
              <joint name="wrist_1_joint" class="small"/>
              <geom class="housing" size="0.04 0.05" pos="0 0 0.06"/>
              <body name="wrist_2_link" pos="0 0 0.10915" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                <joint name="wrist_2_joint" class="small"/>
                <geom class="housing" size="0.04 0.045" pos="0 0 0.045"/>
                <body name="wrist_3_link" pos="0 0 0.09465" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
                  <joint name="wrist_3_joint" class="small"/>
                  <geom class="housing" size="0.04 0.03" pos="0 0 0.045" material="ur5_black"/>
                  <site name="flange" pos="0 0 0.0823" size="0.01" group="4"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="shoulder_pan" joint="shoulder_pan_joint" class="big"/>
    <position name="shoulder_lift" joint="shoulder_lift_joint" class="big"/>
    <position name="elbow" joint="elbow_joint" class="big" ctrlrange="-3.1415 3.1415"/>
    <position name="wrist_1" joint="wrist_1_joint" class="small"/>
    <position name="wrist_2" joint="wrist_2_joint" class="small"/>
    <position name="wrist_3" joint="wrist_3_joint" class="small"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 -1.5708 1.5708 -1.5708 -1.5708 0" ctrl="0 -1.5708 1.5708 -1.5708 -1.5708 0"/>
  </keyframe>
</mujoco>
