<?xml version="1.0"?>
<!--
  SensAble Phantom Omni (Geomagic Touch): the three arm joints and the three gimbal joints.

  Frame: HDAPI's device frame, y up, z towards the user, x to the user's right, origin at the
  stylus gimbal centre in the home pose. With link lengths l1 = l2 = 0.13335 m (Harders et al.,
  IEEE TVCG 2009) the gimbal centre is at

    x = -(l1 cos t2 + l2 sin t3) sin t1
    y =   l1 sin t2 - l2 cos t3 + l2
    z = -l1 + (l1 cos t2 + l2 sin t3) cos t1

  in HDAPI's joint angles (t3 absolute), exactly as src/filters/omni.rs computes. URDF joint
  angles are relative to the parent link, so:  joint1 = t1,  joint2 = t2,  joint3 = t3 - t2
  (teletwin::filters::omni::hdapi_to_urdf). tests/urdf_models.rs checks the two agree to 1e-9.

  Masses and inertias are estimates (aluminium and plastic links of the sizes below), limits are
  the device's approximate mechanical range.
-->
<robot name="phantom_omni">
  <link name="base">
    <inertial>
      <origin xyz="0 0.0 -0.1334"/>
      <mass value="1.2"/>
      <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.006" iyz="0" izz="0.004"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.02 -0.1334"/>
      <geometry><box size="0.16 0.04 0.16"/></geometry>
      <material name="omni_grey"><color rgba="0.3 0.3 0.32 1"/></material>
    </visual>
  </link>

  <!-- Joint 1: base yaw, about the vertical axis through the shoulder. -->
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="turret"/>
    <origin xyz="0 0.13335 -0.13335"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.98" upper="0.98" effort="0.35" velocity="10"/>
  </joint>
  <link name="turret">
    <inertial>
      <mass value="0.15"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.025" length="0.05"/></geometry>
      <material name="omni_grey"/>
    </visual>
  </link>

  <!-- Joint 2: shoulder pitch; link 1 (upper arm) points along +z at zero. -->
  <joint name="joint2" type="revolute">
    <parent link="turret"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.2" upper="1.75" effort="0.35" velocity="10"/>
  </joint>
  <link name="upper_arm">
    <inertial>
      <origin xyz="0 0 0.0667"/>
      <mass value="0.06"/>
      <inertia ixx="0.0000906" ixy="0" ixz="0" iyy="0.0000906" iyz="0" izz="0.0000012"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0667"/>
      <geometry><cylinder radius="0.006" length="0.13335"/></geometry>
      <material name="omni_grey"/>
    </visual>
  </link>

  <!-- Joint 3: elbow pitch, relative to link 1 (HDAPI's t3 - t2); link 2 hangs down at zero. -->
  <joint name="joint3" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 0.13335"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-2.2" upper="1.5" effort="0.35" velocity="10"/>
  </joint>
  <link name="forearm">
    <inertial>
      <origin xyz="0 -0.0667 0"/>
      <mass value="0.05"/>
      <inertia ixx="0.0000745" ixy="0" ixz="0" iyy="0.0000008" iyz="0" izz="0.0000745"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.0667 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.005" length="0.13335"/></geometry>
      <material name="omni_grey"/>
    </visual>
  </link>

  <!-- Gimbal: yaw, pitch and roll of the stylus about the gimbal centre (the tip point above). -->
  <joint name="gimbal1" type="revolute">
    <parent link="forearm"/>
    <child link="gimbal_yaw"/>
    <origin xyz="0 -0.13335 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.6" upper="2.6" effort="0" velocity="20"/>
  </joint>
  <link name="gimbal_yaw">
    <inertial>
      <mass value="0.01"/>
      <inertia ixx="0.000001" ixy="0" ixz="0" iyy="0.000001" iyz="0" izz="0.000001"/>
    </inertial>
  </link>
  <joint name="gimbal2" type="revolute">
    <parent link="gimbal_yaw"/>
    <child link="gimbal_pitch"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-1.0" upper="1.0" effort="0" velocity="20"/>
  </joint>
  <link name="gimbal_pitch">
    <inertial>
      <mass value="0.01"/>
      <inertia ixx="0.000001" ixy="0" ixz="0" iyy="0.000001" iyz="0" izz="0.000001"/>
    </inertial>
  </link>
  <joint name="gimbal3" type="revolute">
    <parent link="gimbal_pitch"/>
    <child link="stylus"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.6" upper="2.6" effort="0" velocity="20"/>
  </joint>
  <link name="stylus">
    <inertial>
      <origin xyz="0 0 0.05"/>
      <mass value="0.03"/>
      <inertia ixx="0.000025" ixy="0" ixz="0" iyy="0.000025" iyz="0" izz="0.000001"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05"/>
      <geometry><cylinder radius="0.006" length="0.12"/></geometry>
      <material name="stylus_blue"><color rgba="0.2 0.35 0.8 1"/></material>
    </visual>
  </link>
</robot>
