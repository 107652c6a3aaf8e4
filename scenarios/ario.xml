<!--
  ARIO (Agile Robot In Office), the wheeled mobile manipulator of Wu, Lin, Wang, Fu.
  No dimensions are published; these are plausible office-robot numbers.

  THIS FILE IS THE SINGLE SOURCE of ARIO's link geometry, joint ranges and velocity limits.
  It lives in scenarios/ with the family files; `pip install .` ships that folder as the package
  ariojax.scenarios, so the installed package has it too (ariojax.robot.model_path()).
  ariojax.robot.load_robot_params() reads RobotParams from it; ariojax.kinematics is tested
  against MuJoCo's kinematics of it.

  Frames and conventions
  - World: z up. B0 (the planner's base frame) = the base body's origin after the planar slides
    base_x/base_y, with the world (odometry) axes: the floor point midway between the wheels.
  - Base: planar joints base_x, base_y (slides along world x, y) and base_yaw (hinge z), all at
    the base origin. The simulator turns wheel speeds into v_base_x/v_base_y/v_base_yaw commands
    (differential drive, non-holonomic); the wheels and casters are visual geoms only.
    wheel radius 0.08 m, track 0.40 m (wheel centres at y = +-0.20), max forward speed 0.3 m/s.
  - Arm: 5 hinges, each at its body origin (pos 0), so each chain body is placed by its
    body pos/quat alone. At q = 0 the arm points straight forward (+x), horizontal.
      shoulder_yaw   axis +z at (0.10, 0, 0.70) in base (turntable on the mast)
      shoulder_pitch axis +y 0.05 above it: the shoulder at (0.10, 0, 0.75) in B0 (arm mount)
      elbow_pitch    axis +y, upper arm 0.30 m
      wrist_pitch    axis +y, forearm 0.25 m
      wrist_roll     axis +x, 0.02 m past the wrist pitch
      grip_center    0.10 m past the wrist roll (0.12 m from the wrist pitch); reach ~0.67 m
    Positive pitch (about +y, REP-103 y left) turns the forward-pointing arm downward.
  - Gripper: parallel jaws on slides finger_left (+y) and finger_right (-y) of the wrist-roll
    link; qpos = the jaw's inner face offset from the centre line, 0 (closed) .. 0.04 (open):
    open width 0.08 m. Position servos p_finger_left/right (ctrl in metres, same range).
  - Wrist camera wrist_cam (SoftKinetic DS325, fovy 58 deg) on the wrist-roll link, on the
    gripper's approach axis (+x of the link), 0.10 m behind grip_center: the gripper centre lies
    on the optical axis at 0.10 m (E_D at the image centre, as in the paper). MuJoCo cameras look
    along their -z with y up: here camera -z = link +x, camera y = link +z. The camera is
    idealised inside the wrist; robot geoms (group 2) are skipped by the wrist camera's rays.

  Velocity limits: the ctrlrange of each velocity servo v_<joint> IS the joint's speed limit
  (rad/s or m/s): arm joints 1.0 rad/s, base yaw 1.0 rad/s, base slides +-v_base_max.
  Joint ranges: the joints' range attributes (base_yaw unlimited).
  Scalars for the planner: <custom><numeric> wheel_radius, track, v_base_max, gripper_width.

  Geoms: only boxes, capsules, spheres, ellipsoids (mjx.ray skips cylinders; MJX has no
  cylinder-box collision). Robot geoms: group 2, contype 1, conaffinity 0 (only robot-vs-world
  contacts exist once obstacles with conaffinity 1 are added); gripper geoms are named
  gripper_* / finger_*. Wheels, casters and the floor are visual (contype 0, conaffinity 0).
  Stiff velocity servos need integrator="implicitfast" (Euler blew up) at timestep 0.01.
-->
<mujoco model="ario">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="implicitfast"/>

  <custom>
    <numeric name="wheel_radius" data="0.08"/>
    <numeric name="track" data="0.40"/>
    <numeric name="v_base_max" data="0.3"/>
    <numeric name="gripper_width" data="0.08"/>
  </custom>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <material name="floor_mat" rgba="0.55 0.55 0.55 1"/>
    <material name="base_mat" rgba="0.25 0.3 0.4 1"/>
    <material name="arm_mat" rgba="0.85 0.85 0.88 1"/>
    <material name="joint_mat" rgba="0.2 0.2 0.22 1"/>
    <material name="gripper_mat" rgba="0.15 0.15 0.15 1"/>
    <material name="wheel_mat" rgba="0.05 0.05 0.05 1"/>
  </asset>

  <!-- robot defaults live in class "ario" (childclass of the base body), so geoms a scene adds
       to the world (e.g. with MjSpec) keep MuJoCo's defaults, not the robot's group/contype -->
  <default>
    <default class="ario">
      <geom group="2" contype="1" conaffinity="0" material="arm_mat"/>
      <joint armature="0.01" damping="0.1"/>
      <default class="ario_visual">
        <geom contype="0" conaffinity="0"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="top" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" group="0" contype="0" conaffinity="0"
          material="floor_mat"/>

    <!-- base: chassis 0.50 x 0.44 x 0.22 m, 30 kg; mast to 0.70 m -->
    <body name="base" pos="0 0 0" childclass="ario">
      <joint name="base_x" type="slide" axis="1 0 0" limited="false" damping="0" armature="0"/>
      <joint name="base_y" type="slide" axis="0 1 0" limited="false" damping="0" armature="0"/>
      <joint name="base_yaw" type="hinge" axis="0 0 1" limited="false" damping="0" armature="0"/>
      <geom name="base_chassis" type="box" size="0.25 0.22 0.11" pos="0 0 0.17" mass="30"
            material="base_mat"/>
      <geom name="base_mast" type="box" size="0.06 0.06 0.21" pos="0.10 0 0.49" mass="4"
            material="base_mat"/>
      <geom name="base_wheel_left" class="ario_visual" type="ellipsoid" size="0.08 0.025 0.08"
            pos="0 0.20 0.08" mass="1" material="wheel_mat"/>
      <geom name="base_wheel_right" class="ario_visual" type="ellipsoid" size="0.08 0.025 0.08"
            pos="0 -0.20 0.08" mass="1" material="wheel_mat"/>
      <geom name="base_caster_front" class="ario_visual" type="sphere" size="0.03"
            pos="0.20 0 0.03" mass="0.2" material="wheel_mat"/>
      <geom name="base_caster_rear" class="ario_visual" type="sphere" size="0.03"
            pos="-0.20 0 0.03" mass="0.2" material="wheel_mat"/>

      <!-- arm: each hinge at its body origin -->
      <body name="shoulder_link" pos="0.10 0 0.70" gravcomp="1">
        <joint name="shoulder_yaw" type="hinge" axis="0 0 1" range="-2.6 2.6"/>
        <geom name="arm_turntable" type="capsule" fromto="0 0 0 0 0 0.05" size="0.045" mass="1.0"
              material="joint_mat"/>

        <body name="upper_arm" pos="0 0 0.05" gravcomp="1">
          <joint name="shoulder_pitch" type="hinge" axis="0 1 0" range="-2.0 1.2"/>
          <geom name="arm_upper" type="capsule" fromto="0 0 0 0.30 0 0" size="0.035" mass="1.2"/>

          <body name="forearm" pos="0.30 0 0" gravcomp="1">
            <joint name="elbow_pitch" type="hinge" axis="0 1 0" range="-0.3 2.5"/>
            <geom name="arm_forearm" type="capsule" fromto="0 0 0 0.25 0 0" size="0.03" mass="0.8"/>

            <body name="wrist_link" pos="0.25 0 0" gravcomp="1">
              <joint name="wrist_pitch" type="hinge" axis="0 1 0" range="-1.8 1.8"/>
              <geom name="arm_wrist" type="capsule" fromto="0 0 0 0.02 0 0" size="0.03" mass="0.3"
                    material="joint_mat"/>

              <!-- wrist-roll link: palm, fingers, grip site, camera -->
              <body name="gripper_link" pos="0.02 0 0" gravcomp="1">
                <joint name="wrist_roll" type="hinge" axis="1 0 0" range="-2.9 2.9"/>
                <geom name="gripper_palm" type="box" size="0.015 0.055 0.025" pos="0.03 0 0"
                      mass="0.3" material="gripper_mat"/>
                <site name="grip_center" pos="0.10 0 0" size="0.008" rgba="1 0 0 1" group="2"/>
                <camera name="wrist_cam" pos="0 0 0" xyaxes="0 -1 0 0 0 1" fovy="58"/>

                <body name="finger_left_link" pos="0.045 0 0" gravcomp="1">
                  <joint name="finger_left" type="slide" axis="0 1 0" range="0 0.04" damping="1"/>
                  <geom name="finger_left" type="box" size="0.035 0.005 0.012" pos="0.035 0.005 0"
                        mass="0.05" material="gripper_mat"/>
                </body>
                <body name="finger_right_link" pos="0.045 0 0" gravcomp="1">
                  <joint name="finger_right" type="slide" axis="0 -1 0" range="0 0.04" damping="1"/>
                  <geom name="finger_right" type="box" size="0.035 0.005 0.012" pos="0.035 -0.005 0"
                        mass="0.05" material="gripper_mat"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- velocity servos: ctrlrange = the joint's speed limit (m/s, rad/s) -->
    <velocity name="v_base_x" joint="base_x" kv="4000" ctrlrange="-0.3 0.3"/>
    <velocity name="v_base_y" joint="base_y" kv="4000" ctrlrange="-0.3 0.3"/>
    <velocity name="v_base_yaw" joint="base_yaw" kv="1000" ctrlrange="-1.0 1.0"/>
    <velocity name="v_shoulder_yaw" joint="shoulder_yaw" kv="100" ctrlrange="-1.0 1.0"/>
    <velocity name="v_shoulder_pitch" joint="shoulder_pitch" kv="100" ctrlrange="-1.0 1.0"/>
    <velocity name="v_elbow_pitch" joint="elbow_pitch" kv="60" ctrlrange="-1.0 1.0"/>
    <velocity name="v_wrist_pitch" joint="wrist_pitch" kv="20" ctrlrange="-1.0 1.0"/>
    <velocity name="v_wrist_roll" joint="wrist_roll" kv="10" ctrlrange="-1.0 1.0"/>
    <!-- gripper: position servos, ctrl = jaw opening per finger, m (0.04 = open) -->
    <position name="p_finger_left" joint="finger_left" kp="200" ctrlrange="0 0.04"
              forcerange="-20 20"/>
    <position name="p_finger_right" joint="finger_right" kp="200" ctrlrange="0 0.04"
              forcerange="-20 20"/>
  </actuator>

  <keyframe>
    <!-- ready pose: arm raised and bent, gripper open, camera ~29 deg below the horizon at
         ~0.86 m height, looking at a table in front of the robot -->
    <key name="home"
         qpos="0 0 0  0 -1.2 1.9 -0.2 0  0.04 0.04"
         ctrl="0 0 0  0 0 0 0 0  0.04 0.04"/>
  </keyframe>
</mujoco>
