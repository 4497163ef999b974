<!--
  CALVIN scene-D-like play table for dtamp (our own MJCF, primitives only).

  World frame as in CALVIN/PyBullet: z up, table centred at the origin, the robot stands at -y and
  looks toward +y, so +x is "right" as seen from the robot. All sizes are world values, i.e. the
  CALVIN URDF values with its globalScaling 0.8 already applied (see shared/docs/calvin-reference.md).

  Bodies are named after the CALVIN links the task oracle talks about:
    table (= base_link), drawer_link, slide_link, button_link, switch_link, led_link, light_link,
    plank_link, the blocks block_red / block_blue / block_pink, and the robot's panda_* links.
  Collision bits: 1 = environment, 2 = robot. Robot geoms never collide with each other.
-->
<mujoco model="calvin_scene_d">
  <compiler angle="radian" autolimits="true"/>
  <!-- 240 Hz physics as in CALVIN; the controller runs 8 substeps per 30 Hz action. -->
  <option timestep="0.0041666667" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <size memory="4M"/>
  <statistic extent="1.5" center="0 0 0.45"/>

  <visual>
    <global offwidth="200" offheight="200"/>
    <!-- Cheap rendering: no shadows, no MSAA, low tessellation (platform-notes.md). -->
    <quality shadowsize="0" offsamples="0" numslices="12" numstacks="6" numquads="1"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.45 0.45 0.45" specular="0 0 0"/>
    <map znear="0.005" zfar="8"/>
    <rgba haze="0 0 0 0"/>
  </visual>

  <default>
    <geom contype="1" conaffinity="3" friction="1 0.005 0.0001" solref="0.01 1"/>
    <default class="visual">
      <geom contype="0" conaffinity="0"/>
    </default>
    <default class="robot">
      <geom contype="2" conaffinity="1" rgba="0.92 0.92 0.92 1"/>
      <joint armature="0.1" damping="30"/>
      <position forcerange="-200 200"/>
    </default>
    <default class="block">
      <!-- CALVIN blocks: lateral friction 0.7, spinning friction 0.001. -->
      <geom type="box" friction="0.7 0.001 0.0001" condim="4" mass="0.2"/>
    </default>
  </default>

  <asset>
    <material name="wood" rgba="0.46 0.30 0.18 1"/>
    <material name="dark_wood" rgba="0.30 0.19 0.11 1"/>
    <material name="cabinet" rgba="0.36 0.24 0.15 1"/>
    <material name="metal" rgba="0.55 0.55 0.58 1"/>
    <material name="floor" rgba="0.62 0.62 0.60 1"/>
    <material name="lamp_off" rgba="1 1 1 1"/>
  </asset>

  <worldbody>
    <light name="sun" directional="true" castshadow="false" pos="0 0 3" dir="0.2 0.3 -1" diffuse="0.55 0.55 0.55"/>
    <geom name="floor" type="plane" size="3 3 0.1" material="floor"/>

    <!-- Static camera: CALVIN eye/target/up, vertical fov 10 deg (xyaxes computed from them). -->
    <camera name="static" pos="2.871459 -2.166602 2.555160"
            xyaxes="0.723245 0.514124 -0.461079 -0.030261 0.690610 0.722594" fovy="10"/>

    <!-- ================================ table (base_link) ================================ -->
    <body name="table" pos="0 0 0">
      <!-- lower body and drawer housing -->
      <geom name="table_lower" type="box" pos="0 0 0.145" size="0.44 0.18 0.145" material="dark_wood"/>
      <geom name="table_left_block" type="box" pos="-0.245 0 0.345" size="0.195 0.18 0.055" material="dark_wood"/>
      <geom name="table_right_wall" type="box" pos="0.4225 0 0.345" size="0.0175 0.18 0.055" material="dark_wood"/>
      <geom name="table_drawer_back" type="box" pos="0.1775 0.125 0.345" size="0.2275 0.055 0.055" material="dark_wood"/>
      <!-- front working surface, top at z = 0.44 -->
      <geom name="tabletop" type="box" pos="0 -0.08 0.42" size="0.44 0.10 0.02" material="wood"/>
      <!-- back strip around the shelf plank (same height) -->
      <geom name="table_back_left" type="box" pos="-0.40 0.10 0.42" size="0.04 0.08 0.02" material="wood"/>
      <geom name="table_back_right" type="box" pos="0.30 0.10 0.42" size="0.14 0.08 0.02" material="wood"/>
      <geom name="table_back_strip" type="box" pos="-0.10 0.17 0.42" size="0.26 0.01 0.02" material="wood"/>
      <geom name="table_under_plank" type="box" pos="-0.10 0.09 0.405" size="0.26 0.07 0.005" material="wood"/>
      <!-- cabinet: side walls, partition, back wall, and a narrow top plate at the back (y >= 0.15) whose top is
           at CALVIN's 0.648 m: narrow so that our top-down wrist fits over the shelf. LED and bulb sit on it. -->
      <geom name="cabinet_left" type="box" pos="-0.43 0.1075 0.534" size="0.01 0.0725 0.094" material="cabinet"/>
      <geom name="cabinet_right" type="box" pos="0.43 0.1075 0.534" size="0.01 0.0725 0.094" material="cabinet"/>
      <geom name="cabinet_partition" type="box" pos="0.175 0.1075 0.534" size="0.008 0.0725 0.094" material="cabinet"/>
      <geom name="cabinet_back" type="box" pos="0 0.17 0.534" size="0.44 0.01 0.094" material="cabinet"/>
      <geom name="cabinet_top" type="box" pos="0 0.165 0.638" size="0.44 0.015 0.01" material="cabinet"/>
      <!-- button housing (front-left) and the slanted switch panel (right compartment) -->
      <geom name="button_housing" type="cylinder" pos="-0.12 -0.12 0.4475" size="0.034 0.0075" material="metal"/>
      <geom name="switch_panel" type="box" pos="0.27 0.0887 0.5325" size="0.05 0.005 0.075" euler="-0.5236 0 0" material="cabinet"/>

      <!-- shelf inside the sliding cabinet; its top is at z = 0.44 -->
      <body name="plank_link" pos="-0.10 0.09 0.43">
        <geom name="plank" type="box" size="0.26 0.07 0.01" material="wood"/>
      </body>

      <!-- LED (toggled by the button) and light bulb (driven by the switch) -->
      <body name="led_link" pos="-0.12 0.165 0.648">
        <geom name="led" type="cylinder" pos="0 0 0.006" size="0.022 0.006" material="lamp_off"/>
      </body>
      <body name="light_link" pos="0.30 0.165 0.648">
        <geom name="bulb_socket" type="cylinder" pos="0 0 0.008" size="0.014 0.008" material="metal"/>
        <geom name="bulb" type="sphere" pos="0 0 0.04" size="0.024" material="lamp_off"/>
      </body>

      <!-- drawer: moves along world -y (toward the robot), 0 .. 0.22 m -->
      <body name="drawer_link" pos="0.18 0 0">
        <joint name="base__drawer" type="slide" axis="0 -1 0" range="0 0.22" damping="8" frictionloss="4"/>
        <inertial pos="0 -0.06 0.34" mass="4.23" diaginertia="0.05 0.05 0.05"/>
        <geom name="drawer_bottom" type="box" pos="0 -0.06 0.3025" size="0.21 0.11 0.0075" material="dark_wood"/>
        <geom name="drawer_side_l" type="box" pos="-0.2025 -0.06 0.345" size="0.0075 0.11 0.035" material="dark_wood"/>
        <geom name="drawer_side_r" type="box" pos="0.2025 -0.06 0.345" size="0.0075 0.11 0.035" material="dark_wood"/>
        <geom name="drawer_back" type="box" pos="0 0.0425 0.345" size="0.21 0.0075 0.035" material="dark_wood"/>
        <geom name="drawer_front" type="box" pos="0 -0.18 0.345" size="0.22 0.01 0.05" material="dark_wood"/>
        <!-- handle bar 4 cm in front of the drawer face, so fingers fit behind it -->
        <geom name="drawer_handle_post_l" type="box" pos="-0.075 -0.21 0.35" size="0.008 0.02 0.008" material="metal"/>
        <geom name="drawer_handle_post_r" type="box" pos="0.075 -0.21 0.35" size="0.008 0.02 0.008" material="metal"/>
        <geom name="drawer_handle" type="box" pos="0 -0.238 0.35" size="0.09 0.008 0.008" material="metal"/>
      </body>

      <!-- sliding door in front of the shelf: q = 0 covers the right half, q = 0.28 the left -->
      <body name="slide_link" pos="-0.10 0.026 0.455">
        <joint name="base__slide" type="slide" axis="-1 0 0" range="0 0.28" damping="8" frictionloss="4"/>
        <inertial pos="0.14 0 0.086" mass="1.54" diaginertia="0.02 0.02 0.02"/>
        <geom name="slide_panel" type="box" pos="0.14 0 0.086" size="0.14 0.008 0.086" material="dark_wood"/>
        <geom name="slide_handle_bridge" type="box" pos="0.14 -0.021 0.07" size="0.008 0.013 0.008" material="metal"/>
        <geom name="slide_handle" type="box" pos="0.14 -0.040 0.07" size="0.008 0.006 0.035" material="metal"/>
      </body>

      <!-- button: pushed down 0 .. 0.02 m, spring return (about 4 N at full travel) -->
      <body name="button_link" pos="-0.12 -0.12 0.455" gravcomp="1">
        <joint name="base__button" type="slide" axis="0 0 -1" range="0 0.02" stiffness="200" damping="2" solreflimit="0.004 1"/>
        <geom name="button" type="cylinder" pos="0 0 0.01" size="0.022 0.01" mass="0.154" material="metal"/>
      </body>

      <!-- switch: slides up along a 60 deg incline, 0 .. 0.088 m; "on" above 0.044. At x = 0.27 (CALVIN: 0.30):
           at 0.30 the top of its travel is out of our arm's reach. -->
      <body name="switch_link" pos="0.27 0.061 0.495" gravcomp="1">
        <joint name="base__switch" type="slide" axis="0 0.5 0.866025" range="0 0.088" damping="6" frictionloss="4"/>
        <geom name="switch" type="box" pos="0 -0.013 0.0075" size="0.03 0.012 0.012" euler="-0.5236 0 0" mass="0.239" material="metal"/>
      </body>
    </body>

    <!-- ================================ robot ================================ -->
    <!-- Franka-Panda-like arm from primitives, Franka's modified DH parameters. -->
    <geom name="robot_stand" class="visual" type="cylinder" pos="-0.34 -0.46 0.12" size="0.13 0.12" rgba="0.95 0.95 0.95 1"/>
    <body name="panda_link0" pos="-0.34 -0.46 0.24" childclass="robot">
      <geom name="link0" type="cylinder" pos="0 0 0.05" size="0.07 0.05"/>
      <body name="panda_link1" pos="0 0 0.333" gravcomp="1">
        <inertial pos="0 -0.03 -0.07" mass="4.97" diaginertia="0.7 0.7 0.01"/>
        <joint name="panda_joint1" axis="0 0 1" range="-2.8973 2.8973"/>
        <geom name="link1" type="capsule" fromto="0 0 -0.19 0 0 -0.03" size="0.06"/>
        <body name="panda_link2" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
          <inertial pos="0 -0.07 0.03" mass="0.65" diaginertia="0.05 0.01 0.05"/>
          <joint name="panda_joint2" axis="0 0 1" range="-1.7628 1.7628"/>
          <geom name="link2" type="capsule" fromto="0 0 0 0 -0.25 0" size="0.06"/>
          <body name="panda_link3" pos="0 -0.316 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
            <inertial pos="0.04 0.02 -0.07" mass="3.23" diaginertia="0.04 0.04 0.01"/>
            <joint name="panda_joint3" axis="0 0 1" range="-2.8973 2.8973"/>
            <geom name="link3" type="capsule" fromto="0 0 -0.12 0 0 -0.02" size="0.055"/>
            <geom name="link3b" type="capsule" fromto="0.0 0 0 0.0825 0 0" size="0.055"/>
            <body name="panda_link4" pos="0.0825 0 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
              <inertial pos="-0.05 0.1 0.03" mass="3.59" diaginertia="0.04 0.01 0.04"/>
              <joint name="panda_joint4" axis="0 0 1" range="-3.0718 -0.0698"/>
              <geom name="link4" type="capsule" fromto="0 0 0 -0.0825 0.12 0" size="0.055"/>
              <body name="panda_link5" pos="-0.0825 0.384 0" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
                <inertial pos="0 0.04 -0.11" mass="1.23" diaginertia="0.04 0.04 0.005"/>
                <joint name="panda_joint5" axis="0 0 1" range="-2.8973 2.8973"/>
                <geom name="link5" type="capsule" fromto="0 0 -0.25 0 0 -0.03" size="0.05"/>
                <body name="panda_link6" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                  <inertial pos="0.06 0 0" mass="1.67" diaginertia="0.005 0.005 0.005"/>
                  <joint name="panda_joint6" axis="0 0 1" range="-0.0175 3.7525"/>
                  <geom name="link6" type="capsule" fromto="0 0 -0.02 0.088 0 0" size="0.045"/>
                  <body name="panda_link7" pos="0.088 0 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                    <inertial pos="0 0 0.08" mass="0.74" diaginertia="0.005 0.005 0.003"/>
                    <joint name="panda_joint7" axis="0 0 1" range="-2.8973 2.8973"/>
                    <geom name="link7" type="cylinder" fromto="0 0 0.0 0 0 0.1" size="0.045"/>
                    <!-- panda_hand: 0.107 m past the flange, rotated -pi/4 about z -->
                    <body name="panda_hand" pos="0 0 0.107" quat="0.92387953 0 0 -0.38268343" gravcomp="1">
                      <inertial pos="0 0 0.03" mass="0.73" diaginertia="0.003 0.001 0.003"/>
                      <geom name="hand" type="box" pos="0 0 0.03" size="0.025 0.08 0.03" rgba="0.85 0.85 0.87 1"/>
                      <!-- TCP 0.14 m along the hand's z axis -->
                      <site name="tcp" pos="0 0 0.14" size="0.005" group="4"/>
                      <!-- gripper camera (CALVIN: xyz (-0.1,0,0), rpy (1.3,0,-1.57), looks along +y, up -z) -->
                      <camera name="gripper" pos="-0.1 0 0" xyaxes="-0.000796 1 0 0.963558 0.000767 -0.267499" fovy="75"/>
                      <!-- long fingers (~96 mm), joints 0.0584 m from the hand, 0 .. 0.04 m each -->
                      <body name="panda_leftfinger" pos="0 0 0.0584" gravcomp="1">
                        <inertial pos="0 0.01 0.048" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
                        <joint name="panda_finger_joint1" type="slide" axis="0 1 0" range="0 0.04" damping="5" armature="0.01"/>
                        <geom name="finger_left" type="box" pos="0 0.008 0.048" size="0.01 0.008 0.048"
                              friction="1 0.01 0.0001" condim="4" rgba="0.25 0.25 0.25 1"/>
                      </body>
                      <body name="panda_rightfinger" pos="0 0 0.0584" gravcomp="1">
                        <inertial pos="0 -0.01 0.048" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
                        <joint name="panda_finger_joint2" type="slide" axis="0 -1 0" range="0 0.04" damping="5" armature="0.01"/>
                        <geom name="finger_right" type="box" pos="0 -0.008 0.048" size="0.01 0.008 0.048"
                              friction="1 0.01 0.0001" condim="4" rgba="0.25 0.25 0.25 1"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- ================================ blocks (scene D sizes) ================================ -->
    <body name="block_red" pos="0.05 -0.12 0.46">
      <freejoint name="red_joint"/>
      <geom name="block_red" class="block" size="0.028 0.02 0.02" rgba="1 0 0 1"/>
    </body>
    <body name="block_blue" pos="0.23 -0.12 0.46">
      <freejoint name="blue_joint"/>
      <geom name="block_blue" class="block" size="0.02 0.02 0.02" rgba="0 0 1 1"/>
    </body>
    <body name="block_pink" pos="0.10 0.08 0.46">
      <freejoint name="pink_joint"/>
      <geom name="block_pink" class="block" size="0.04 0.02 0.02" rgba="1 0 1 1"/>
    </body>
  </worldbody>

  <contact>
    <!-- The table is welded to the world, so MuJoCo's parent filter does not apply to its moving
         links: exclude their contacts with the table body explicitly. -->
    <exclude body1="table" body2="drawer_link"/>
    <exclude body1="table" body2="slide_link"/>
    <exclude body1="table" body2="button_link"/>
    <exclude body1="table" body2="switch_link"/>
    <exclude body1="plank_link" body2="slide_link"/>
    <exclude body1="plank_link" body2="drawer_link"/>
  </contact>

  <equality>
    <!-- mirrored fingers -->
    <joint joint1="panda_finger_joint1" joint2="panda_finger_joint2" polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="act_joint1" class="robot" joint="panda_joint1" kp="3000" ctrlrange="-2.8973 2.8973"/>
    <position name="act_joint2" class="robot" joint="panda_joint2" kp="3000" ctrlrange="-1.7628 1.7628"/>
    <position name="act_joint3" class="robot" joint="panda_joint3" kp="2500" ctrlrange="-2.8973 2.8973"/>
    <position name="act_joint4" class="robot" joint="panda_joint4" kp="2500" ctrlrange="-3.0718 -0.0698"/>
    <position name="act_joint5" class="robot" joint="panda_joint5" kp="1500" ctrlrange="-2.8973 2.8973"/>
    <position name="act_joint6" class="robot" joint="panda_joint6" kp="1500" ctrlrange="-0.0175 3.7525"/>
    <position name="act_joint7" class="robot" joint="panda_joint7" kp="1000" ctrlrange="-2.8973 2.8973"/>
    <!-- gripper: +1 open (target 0.04 per finger), -1 close (target 0); grip force limited -->
    <position name="act_gripper" joint="panda_finger_joint1" kp="1500" ctrlrange="0 0.04" forcerange="-40 40"/>
  </actuator>
</mujoco>
