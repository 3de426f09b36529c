<?xml version="1.0"?>
<!--
  TurtleBot3 Waffle: the mobile platform the PhantomX Reactor stands on (docs/mobile.md).

  Figures and their sources:
  * size 281 x 306 x 141 mm (L x W x H), mass 1.8 kg with SBC, battery and sensors, 0.26 m/s and
    1.82 rad/s: ROBOTIS e-Manual, TurtleBot3 > Specifications > Hardware Specifications (Waffle).
  * wheel radius 0.033 m, wheel width 0.018 m, base_footprint -> base_link 0.010 m up, wheel axles
    0.023 m above base_link, casters at (-0.177, +-0.064, -0.004), base_scan at (-0.064, 0, 0.122),
    body collision box 0.266 x 0.266 x 0.094 m centred at (-0.064, 0, 0.047), wheel mass 28.5 g,
    LDS-01 mass 114 g: ROBOTIS-GIT/turtlebot3, turtlebot3_description/urdf/turtlebot3_waffle.urdf.
  * wheel separation 0.287 m: turtlebot3_node's parameter for the Waffle (turtlebot3_bringup
    param/waffle.yaml, wheels.separation). Its URDF puts the wheels at y = +-0.144 (0.288 m); the
    axles here are at +-0.1435 so the physics and the odometry use the same track.
  The body's mass is what remains of the published 1.8 kg after the wheels, the LDS-01, the casters
  and the top plate, so the whole description weighs 1.8 kg. The outer width is the track plus one
  wheel width (0.287 + 0.018 = 0.305 m, published 306) and the height the LDS-01's top
  (0.010 + 0.122 - 0.0065 + 0.0158 = 0.141 m); the body box is the description's collision box,
  15 mm shorter than the published length.

  Inertias are those of solid shapes of the geometry and mass given: box m(b^2 + c^2)/12,
  cylinder m(3r^2 + h^2)/12 across and m r^2/2 along its axis, sphere 2/5 m r^2.
  Positive rotation of either wheel drives the base forward (axes along +y).
  arm_mount is where the Reactor's base_link stands: the top of a 6 mm plate held 19 mm above the
  LDS-01 (its top at z = 0.1313 in base_link) over the body's centre. In front of the LDS, ahead of
  the wheel axle, the arm's weight tips the platform forward over its wheels (measured in the mobile
  scene); the plate's mass (0.10 kg) counts its standoffs.
-->
<robot name="turtlebot3_waffle">
  <material name="dark"><color rgba="0.25 0.25 0.27 1"/></material>
  <material name="light_black"><color rgba="0.4 0.4 0.42 1"/></material>
  <material name="plate"><color rgba="0.7 0.7 0.72 1"/></material>

  <link name="base_footprint"/>

  <joint name="base_joint" type="fixed">
    <parent link="base_footprint"/>
    <child link="base_link"/>
    <origin xyz="0 0 0.010"/>
  </joint>

  <link name="base_link">
    <inertial>
      <origin xyz="-0.064 0 0.047"/>
      <mass value="1.519"/>
      <inertia ixx="1.0075e-02" ixy="0" ixz="0" iyy="1.0075e-02" iyz="0" izz="1.7913e-02"/>
    </inertial>
    <visual><origin xyz="-0.064 0 0.047"/><geometry><box size="0.266 0.266 0.094"/></geometry><material name="light_black"/></visual>
    <collision><origin xyz="-0.064 0 0.047"/><geometry><box size="0.266 0.266 0.094"/></geometry></collision>
  </link>

  <joint name="wheel_left_joint" type="continuous">
    <parent link="base_link"/>
    <child link="wheel_left_link"/>
    <origin xyz="0 0.1435 0.023" rpy="-1.5707963 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>

  <link name="wheel_left_link">
    <inertial>
      <mass value="0.0285"/>
      <inertia ixx="8.5286e-06" ixy="0" ixz="0" iyy="8.5286e-06" iyz="0" izz="1.5518e-05"/>
    </inertial>
    <visual><geometry><cylinder radius="0.033" length="0.018"/></geometry><material name="dark"/></visual>
    <collision><geometry><cylinder radius="0.033" length="0.018"/></geometry></collision>
  </link>

  <joint name="wheel_right_joint" type="continuous">
    <parent link="base_link"/>
    <child link="wheel_right_link"/>
    <origin xyz="0 -0.1435 0.023" rpy="-1.5707963 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>

  <link name="wheel_right_link">
    <inertial>
      <mass value="0.0285"/>
      <inertia ixx="8.5286e-06" ixy="0" ixz="0" iyy="8.5286e-06" iyz="0" izz="1.5518e-05"/>
    </inertial>
    <visual><geometry><cylinder radius="0.033" length="0.018"/></geometry><material name="dark"/></visual>
    <collision><geometry><cylinder radius="0.033" length="0.018"/></geometry></collision>
  </link>

  <!-- ball casters: 6 mm balls whose bottoms touch the floor (centres 0.006 m up) -->
  <joint name="caster_back_left_joint" type="fixed">
    <parent link="base_link"/>
    <child link="caster_back_left_link"/>
    <origin xyz="-0.177 0.064 -0.004"/>
  </joint>

  <link name="caster_back_left_link">
    <inertial>
      <mass value="0.005"/>
      <inertia ixx="7.2e-08" ixy="0" ixz="0" iyy="7.2e-08" iyz="0" izz="7.2e-08"/>
    </inertial>
    <visual><geometry><sphere radius="0.006"/></geometry><material name="dark"/></visual>
    <collision><geometry><sphere radius="0.006"/></geometry></collision>
  </link>

  <joint name="caster_back_right_joint" type="fixed">
    <parent link="base_link"/>
    <child link="caster_back_right_link"/>
    <origin xyz="-0.177 -0.064 -0.004"/>
  </joint>

  <link name="caster_back_right_link">
    <inertial>
      <mass value="0.005"/>
      <inertia ixx="7.2e-08" ixy="0" ixz="0" iyy="7.2e-08" iyz="0" izz="7.2e-08"/>
    </inertial>
    <visual><geometry><sphere radius="0.006"/></geometry><material name="dark"/></visual>
    <collision><geometry><sphere radius="0.006"/></geometry></collision>
  </link>

  <!-- LDS-01: the scan frame at its published position, the sensor as a cylinder below it -->
  <joint name="scan_joint" type="fixed">
    <parent link="base_link"/>
    <child link="base_scan"/>
    <origin xyz="-0.064 0 0.122"/>
  </joint>

  <link name="base_scan">
    <inertial>
      <origin xyz="0.015 0 -0.0065"/>
      <mass value="0.114"/>
      <inertia ixx="9.5639e-05" ixy="0" ixz="0" iyy="9.5639e-05" iyz="0" izz="1.7243e-04"/>
    </inertial>
    <visual><origin xyz="0.015 0 -0.0065"/><geometry><cylinder radius="0.055" length="0.0315"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0.015 0 -0.0065"/><geometry><cylinder radius="0.055" length="0.0315"/></geometry></collision>
  </link>

  <!-- the plate the arm stands on: 120 x 120 x 6 mm on four standoffs over the LDS-01, centred over
       the body so the arm's weight stays between the wheels and the casters (docs/mobile.md) -->
  <joint name="mount_plate_joint" type="fixed">
    <parent link="base_link"/>
    <child link="mount_plate_link"/>
    <origin xyz="-0.064 0 0.153"/>
  </joint>

  <link name="mount_plate_link">
    <inertial>
      <mass value="0.10"/>
      <inertia ixx="1.2030e-04" ixy="0" ixz="0" iyy="1.2030e-04" iyz="0" izz="2.4000e-04"/>
    </inertial>
    <visual><geometry><box size="0.12 0.12 0.006"/></geometry><material name="plate"/></visual>
    <collision><geometry><box size="0.12 0.12 0.006"/></geometry></collision>
  </link>

  <joint name="arm_mount_joint" type="fixed">
    <parent link="mount_plate_link"/>
    <child link="arm_mount"/>
    <origin xyz="0 0 0.003"/>
  </joint>

  <link name="arm_mount"/>
</robot>
