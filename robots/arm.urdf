<?xml version="1.0"?>
<!--
  teletwin's desktop arm: three revolute joints matching the Phantom Omni's first three (base
  yaw, shoulder pitch, elbow pitch; thesis Figure 3), a fixed wrist, and a two-finger parallel
  gripper whose right finger mimics the left. z up, the base on the table at the origin, the arm
  stretched along +x at zero. Reach from the shoulder to the finger tips: 0.56 m.

  Inertias are those of the solid boxes and cylinders drawn (m(b^2+c^2)/12 for a box,
  m(3r^2+L^2)/12 and m r^2/2 for a cylinder), about each link's centre of mass.
-->
<robot name="teletwin_arm">
  <material name="arm_base"><color rgba="0.25 0.25 0.28 1"/></material>
  <material name="arm_orange"><color rgba="0.95 0.5 0.1 1"/></material>
  <material name="arm_steel"><color rgba="0.7 0.72 0.75 1"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.025"/>
      <mass value="1.5"/>
      <inertia ixx="0.00215" ixy="0" ixz="0" iyy="0.00215" iyz="0" izz="0.003675"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.025"/>
      <geometry><cylinder radius="0.07" length="0.05"/></geometry>
      <material name="arm_base"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.025"/>
      <geometry><cylinder radius="0.07" length="0.05"/></geometry>
    </collision>
  </link>

  <joint name="base_yaw" type="revolute">
    <parent link="base_link"/>
    <child link="turret"/>
    <origin xyz="0 0 0.05"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.6" upper="2.6" effort="5" velocity="3"/>
    <dynamics damping="0.05" friction="0.01"/>
  </joint>
  <link name="turret">
    <inertial>
      <origin xyz="0 0 0.04"/>
      <mass value="0.5"/>
      <inertia ixx="0.000467" ixy="0" ixz="0" iyy="0.000467" iyz="0" izz="0.0004"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.04"/>
      <geometry><cylinder radius="0.04" length="0.08"/></geometry>
      <material name="arm_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.04"/>
      <geometry><cylinder radius="0.04" length="0.08"/></geometry>
    </collision>
  </link>

  <!-- Positive shoulder and elbow angles raise the arm (rotation about -y). -->
  <joint name="shoulder_pitch" type="revolute">
    <parent link="turret"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.08"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.3" upper="2.0" effort="10" velocity="3"/>
    <dynamics damping="0.05" friction="0.01"/>
  </joint>
  <link name="upper_arm">
    <inertial>
      <origin xyz="0.125 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.00025" ixy="0" ixz="0" iyy="0.00325" iyz="0" izz="0.00325"/>
    </inertial>
    <visual>
      <origin xyz="0.125 0 0"/>
      <geometry><box size="0.25 0.05 0.05"/></geometry>
      <material name="arm_orange"/>
    </visual>
    <collision>
      <origin xyz="0.125 0 0"/>
      <geometry><box size="0.25 0.05 0.05"/></geometry>
    </collision>
  </link>

  <joint name="elbow_pitch" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.25 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.4" upper="2.4" effort="6" velocity="3"/>
    <dynamics damping="0.03" friction="0.01"/>
  </joint>
  <link name="forearm">
    <inertial>
      <origin xyz="0.11 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.000107" ixy="0" ixz="0" iyy="0.001667" iyz="0" izz="0.001667"/>
    </inertial>
    <visual>
      <origin xyz="0.11 0 0"/>
      <geometry><box size="0.22 0.04 0.04"/></geometry>
      <material name="arm_orange"/>
    </visual>
    <collision>
      <origin xyz="0.11 0 0"/>
      <geometry><box size="0.22 0.04 0.04"/></geometry>
    </collision>
  </link>

  <joint name="wrist" type="fixed">
    <parent link="forearm"/>
    <child link="wrist_link"/>
    <origin xyz="0.22 0 0"/>
  </joint>
  <link name="wrist_link">
    <inertial>
      <origin xyz="0.02 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="0.0000625" ixy="0" ixz="0" iyy="0.0000513" iyz="0" izz="0.0000513"/>
    </inertial>
    <visual>
      <origin xyz="0.02 0 0"/>
      <geometry><box size="0.04 0.08 0.05"/></geometry>
      <material name="arm_steel"/>
    </visual>
    <collision>
      <origin xyz="0.02 0 0"/>
      <geometry><box size="0.04 0.08 0.05"/></geometry>
    </collision>
  </link>

  <!-- Parallel gripper: each finger slides 0 to 3 cm outwards; opening = 2 q. -->
  <joint name="finger_left_joint" type="prismatic">
    <parent link="wrist_link"/>
    <child link="finger_left"/>
    <origin xyz="0.04 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.03" effort="20" velocity="0.1"/>
  </joint>
  <link name="finger_left">
    <inertial>
      <origin xyz="0.025 0.005 0"/>
      <mass value="0.03"/>
      <inertia ixx="0.0000025" ixy="0" ixz="0" iyy="0.0000085" iyz="0" izz="0.0000065"/>
    </inertial>
    <visual>
      <origin xyz="0.025 0.005 0"/>
      <geometry><box size="0.05 0.01 0.03"/></geometry>
      <material name="arm_steel"/>
    </visual>
    <collision>
      <origin xyz="0.025 0.005 0"/>
      <geometry><box size="0.05 0.01 0.03"/></geometry>
    </collision>
  </link>
  <joint name="finger_right_joint" type="prismatic">
    <parent link="wrist_link"/>
    <child link="finger_right"/>
    <origin xyz="0.04 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.03" effort="20" velocity="0.1"/>
    <mimic joint="finger_left_joint" multiplier="1" offset="0"/>
  </joint>
  <link name="finger_right">
    <inertial>
      <origin xyz="0.025 -0.005 0"/>
      <mass value="0.03"/>
      <inertia ixx="0.0000025" ixy="0" ixz="0" iyy="0.0000085" iyz="0" izz="0.0000065"/>
    </inertial>
    <visual>
      <origin xyz="0.025 -0.005 0"/>
      <geometry><box size="0.05 0.01 0.03"/></geometry>
      <material name="arm_steel"/>
    </visual>
    <collision>
      <origin xyz="0.025 -0.005 0"/>
      <geometry><box size="0.05 0.01 0.03"/></geometry>
    </collision>
  </link>
</robot>
