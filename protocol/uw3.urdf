<?xml version="1.0"?>
<!-- UW3 7-function manipulator, default model (docs/emulator.md) until real UW3 data
     replaces it. Six revolute joints (Titan-like order) and a parallel jaw; about 2.05 m
     reach. All joint frames coincide with their parent link frame at zero angles, so the
     stretched arm lies along base x. Units: metres, radians, rad/s (m and m/s for the jaw).
     TCP frame ("tcp"): x = approach (out of the jaw), y = normal (the finger travel axis),
     z = x cross y, the convention of the touched object frame (paper eqs. 4-6).
     Jaw: each finger travels "jaw" metres from the centre line, so the opening is 2 x jaw
     (0 .. 100 mm).
     Collisions: each link's <collision> is its visual grown by 3 mm on every face (box
     edges + 6 mm, cylinder radius + 3 mm and length + 6 mm), the solids backend/collision
     keeps clear of each other and of the scene (docs/collision.md). -->
<robot name="uw3">
  <material name="arm_yellow"><color rgba="0.93 0.72 0.12 1"/></material>
  <material name="steel"><color rgba="0.55 0.57 0.60 1"/></material>
  <material name="base_grey"><color rgba="0.30 0.32 0.35 1"/></material>

  <link name="base_link">
    <visual>
      <origin xyz="-0.05 0 0" rpy="0 0 0"/>
      <geometry><box size="0.20 0.24 0.24"/></geometry>
      <material name="base_grey"/>
    </visual>
    <collision>
      <origin xyz="-0.05 0 0" rpy="0 0 0"/>
      <geometry><box size="0.206 0.246 0.246"/></geometry>
    </collision>
  </link>

  <link name="shoulder_link">
    <visual>
      <origin xyz="0.075 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.09" length="0.150"/></geometry>
      <material name="arm_yellow"/>
    </visual>
    <collision>
      <origin xyz="0.075 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.093" length="0.156"/></geometry>
    </collision>
  </link>
  <joint name="shoulder_azimuth" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0.00 0.00 0.00" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.047198" upper="1.047198" effort="2000" velocity="0.261799"/>
  </joint>

  <link name="upper_arm_link">
    <visual>
      <origin xyz="0.400 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.075" length="0.800"/></geometry>
      <material name="arm_yellow"/>
    </visual>
    <collision>
      <origin xyz="0.400 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.078" length="0.806"/></geometry>
    </collision>
  </link>
  <joint name="shoulder_pitch" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0.15 0.00 0.00" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.523599" upper="1.570796" effort="2000" velocity="0.261799"/>
  </joint>

  <link name="forearm_link">
    <visual>
      <origin xyz="0.350 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.065" length="0.700"/></geometry>
      <material name="arm_yellow"/>
    </visual>
    <collision>
      <origin xyz="0.350 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.068" length="0.706"/></geometry>
    </collision>
  </link>
  <joint name="elbow_pitch" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0.80 0.00 0.00" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.356194" upper="0.000000" effort="2000" velocity="0.261799"/>
  </joint>

  <link name="wrist_pitch_link">
    <visual>
      <origin xyz="0.050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.06" length="0.100"/></geometry>
      <material name="arm_yellow"/>
    </visual>
    <collision>
      <origin xyz="0.050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.063" length="0.106"/></geometry>
    </collision>
  </link>
  <joint name="wrist_pitch" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_pitch_link"/>
    <origin xyz="0.70 0.00 0.00" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.047198" upper="1.047198" effort="2000" velocity="0.436332"/>
  </joint>

  <link name="wrist_yaw_link">
    <visual>
      <origin xyz="0.075 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.055" length="0.150"/></geometry>
      <material name="arm_yellow"/>
    </visual>
    <collision>
      <origin xyz="0.075 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.058" length="0.156"/></geometry>
    </collision>
  </link>
  <joint name="wrist_yaw" type="revolute">
    <parent link="wrist_pitch_link"/>
    <child link="wrist_yaw_link"/>
    <origin xyz="0.10 0.00 0.00" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.169371" upper="1.169371" effort="2000" velocity="0.436332"/>
  </joint>

  <link name="wrist_roll_link">
    <visual>
      <origin xyz="0.030 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.05" length="0.060"/></geometry>
      <material name="arm_yellow"/>
    </visual>
    <collision>
      <origin xyz="0.030 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.053" length="0.066"/></geometry>
    </collision>
  </link>
  <joint name="wrist_roll" type="continuous">
    <parent link="wrist_yaw_link"/>
    <child link="wrist_roll_link"/>
    <origin xyz="0.15 0.00 0.00" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="2000" velocity="1.047198"/>
  </joint>

  <!-- Jaw body and fingers: the fingers reach 0.04 .. 0.15 m beyond the roll flange. -->
  <link name="jaw_left_finger">
    <visual>
      <origin xyz="0.10 0.01 0" rpy="0 0 0"/>
      <geometry><box size="0.11 0.02 0.05"/></geometry>
      <material name="steel"/>
    </visual>
    <collision>
      <origin xyz="0.10 0.01 0" rpy="0 0 0"/>
      <geometry><box size="0.116 0.026 0.056"/></geometry>
    </collision>
  </link>
  <joint name="jaw" type="prismatic">
    <parent link="wrist_roll_link"/>
    <child link="jaw_left_finger"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.05" effort="500" velocity="0.025"/>
  </joint>
  <link name="jaw_right_finger">
    <visual>
      <origin xyz="0.10 -0.01 0" rpy="0 0 0"/>
      <geometry><box size="0.11 0.02 0.05"/></geometry>
      <material name="steel"/>
    </visual>
    <collision>
      <origin xyz="0.10 -0.01 0" rpy="0 0 0"/>
      <geometry><box size="0.116 0.026 0.056"/></geometry>
    </collision>
  </link>
  <joint name="jaw_mirror" type="prismatic">
    <parent link="wrist_roll_link"/>
    <child link="jaw_right_finger"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.05" upper="0" effort="500" velocity="0.025"/>
    <mimic joint="jaw" multiplier="-1" offset="0"/>
  </joint>

  <link name="tcp"/>
  <joint name="tcp_fixed" type="fixed">
    <parent link="wrist_roll_link"/>
    <child link="tcp"/>
    <origin xyz="0.15 0 0" rpy="0 0 0"/>
  </joint>
</robot>
