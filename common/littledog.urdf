<?xml version="1.0"?>
<!-- trajlib LittleDog model, written by the project from ../shared/littledog/FACTS.md.
     Geometry: Boston Dynamics user guide (hip_roll at +-0.101, +-0.036; hip_pitch 0.030 outboard).
     Masses and inertias: the MIT/Drake URDF figures (total 2.7464 kg).
     Effort limits: peak torques at the 1.0 A current limit of the hardware config file:
     1.703 N m at the hips, 1.022 N m at the knee (docs/model.md: the guide says 0.6 A at the knee).
     Velocity limits are not in FACTS.md; 12 rad/s is a conservative choice (docs/model.md). -->
<robot name="littledog">
  <mujoco>
    <compiler fusestatic="false" discardvisual="true" balanceinertia="false" inertiafromgeom="false" angle="radian"/>
  </mujoco>
  <link name="body">
    <inertial><origin xyz="0 0 0"/><mass value="1.8"/>
      <inertia ixx="0.001625" ixy="0" ixz="0" iyy="0.009178" iyz="0" izz="0.008794"/></inertial>
    <visual><geometry><box size="0.34 0.116 0.06"/></geometry></visual>
    <collision name="body_box"><geometry><box size="0.34 0.116 0.06"/></geometry></collision>
  </link>
  <!-- front_left -->
  <joint name="front_left_hip_roll" type="revolute">
    <parent link="body"/><child link="front_left_hip"/>
    <origin xyz="0.101 0.036 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.6" upper="0.6" effort="1.703" velocity="12"/>
  </joint>
  <link name="front_left_hip">
    <inertial><origin xyz="0 0.0029 0"/><mass value="0.0623"/>
      <inertia ixx="4e-6" ixy="0" ixz="0" iyy="1.5e-5" iyz="0" izz="1.5e-5"/></inertial>
  </link>
  <joint name="front_left_hip_pitch" type="revolute">
    <parent link="front_left_hip"/><child link="front_left_upper_leg"/>
    <origin xyz="0 0.03 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.5" upper="2.4" effort="1.703" velocity="12"/>
  </joint>
  <link name="front_left_upper_leg">
    <inertial><origin xyz="0 0 -0.0166"/><mass value="0.1279"/>
      <inertia ixx="8.2e-5" ixy="0" ixz="0" iyy="8.9e-5" iyz="0" izz="1.5e-5"/></inertial>
    <collision name="front_left_upper_leg_col"><origin xyz="0 0 -0.0375"/><geometry><cylinder radius="0.011" length="0.05"/></geometry></collision>
  </link>
  <joint name="front_left_knee" type="revolute">
    <parent link="front_left_upper_leg"/><child link="front_left_lower_leg"/>
    <origin xyz="0 0 -0.0751" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.1" upper="1.0" effort="1.022" velocity="12"/>
  </joint>
  <link name="front_left_lower_leg">
    <inertial><origin xyz="0 0 -0.0202"/><mass value="0.0464"/>
      <inertia ixx="3.8e-5" ixy="0" ixz="0" iyy="3.5e-5" iyz="0" izz="4e-6"/></inertial>
    <collision name="front_left_lower_leg_col"><origin xyz="-0.01325 0 -0.04925" rpy="0 0.262813 0"/><geometry><cylinder radius="0.012" length="0.09"/></geometry></collision>
  </link>
  <joint name="front_left_foot_fixed" type="fixed">
    <parent link="front_left_lower_leg"/><child link="front_left_foot"/>
    <origin xyz="-0.0265 0 -0.0985" rpy="0 0 0"/>
  </joint>
  <link name="front_left_foot">
    <collision name="front_left_foot_col"><geometry><sphere radius="0.0103"/></geometry></collision>
  </link>
  <!-- front_right -->
  <joint name="front_right_hip_roll" type="revolute">
    <parent link="body"/><child link="front_right_hip"/>
    <origin xyz="0.101 -0.036 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.6" upper="0.6" effort="1.703" velocity="12"/>
  </joint>
  <link name="front_right_hip">
    <inertial><origin xyz="0 -0.0029 0"/><mass value="0.0623"/>
      <inertia ixx="4e-6" ixy="0" ixz="0" iyy="1.5e-5" iyz="0" izz="1.5e-5"/></inertial>
  </link>
  <joint name="front_right_hip_pitch" type="revolute">
    <parent link="front_right_hip"/><child link="front_right_upper_leg"/>
    <origin xyz="0 -0.03 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.5" upper="2.4" effort="1.703" velocity="12"/>
  </joint>
  <link name="front_right_upper_leg">
    <inertial><origin xyz="0 0 -0.0166"/><mass value="0.1279"/>
      <inertia ixx="8.2e-5" ixy="0" ixz="0" iyy="8.9e-5" iyz="0" izz="1.5e-5"/></inertial>
    <collision name="front_right_upper_leg_col"><origin xyz="0 0 -0.0375"/><geometry><cylinder radius="0.011" length="0.05"/></geometry></collision>
  </link>
  <joint name="front_right_knee" type="revolute">
    <parent link="front_right_upper_leg"/><child link="front_right_lower_leg"/>
    <origin xyz="0 0 -0.0751" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.1" upper="1.0" effort="1.022" velocity="12"/>
  </joint>
  <link name="front_right_lower_leg">
    <inertial><origin xyz="0 0 -0.0202"/><mass value="0.0464"/>
      <inertia ixx="3.8e-5" ixy="0" ixz="0" iyy="3.5e-5" iyz="0" izz="4e-6"/></inertial>
    <collision name="front_right_lower_leg_col"><origin xyz="-0.01325 0 -0.04925" rpy="0 0.262813 0"/><geometry><cylinder radius="0.012" length="0.09"/></geometry></collision>
  </link>
  <joint name="front_right_foot_fixed" type="fixed">
    <parent link="front_right_lower_leg"/><child link="front_right_foot"/>
    <origin xyz="-0.0265 0 -0.0985" rpy="0 0 0"/>
  </joint>
  <link name="front_right_foot">
    <collision name="front_right_foot_col"><geometry><sphere radius="0.0103"/></geometry></collision>
  </link>
  <!-- back_left -->
  <joint name="back_left_hip_roll" type="revolute">
    <parent link="body"/><child link="back_left_hip"/>
    <origin xyz="-0.101 0.036 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.6" upper="0.6" effort="1.703" velocity="12"/>
  </joint>
  <link name="back_left_hip">
    <inertial><origin xyz="0 0.0029 0"/><mass value="0.0623"/>
      <inertia ixx="4e-6" ixy="0" ixz="0" iyy="1.5e-5" iyz="0" izz="1.5e-5"/></inertial>
  </link>
  <joint name="back_left_hip_pitch" type="revolute">
    <parent link="back_left_hip"/><child link="back_left_upper_leg"/>
    <origin xyz="0 0.03 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.4" upper="3.5" effort="1.703" velocity="12"/>
  </joint>
  <link name="back_left_upper_leg">
    <inertial><origin xyz="0 0 -0.0166"/><mass value="0.1279"/>
      <inertia ixx="8.2e-5" ixy="0" ixz="0" iyy="8.9e-5" iyz="0" izz="1.5e-5"/></inertial>
    <collision name="back_left_upper_leg_col"><origin xyz="0 0 -0.0375"/><geometry><cylinder radius="0.011" length="0.05"/></geometry></collision>
  </link>
  <joint name="back_left_knee" type="revolute">
    <parent link="back_left_upper_leg"/><child link="back_left_lower_leg"/>
    <origin xyz="0 0 -0.0751" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="3.1" effort="1.022" velocity="12"/>
  </joint>
  <link name="back_left_lower_leg">
    <inertial><origin xyz="0 0 -0.0202"/><mass value="0.0464"/>
      <inertia ixx="3.8e-5" ixy="0" ixz="0" iyy="3.5e-5" iyz="0" izz="4e-6"/></inertial>
    <collision name="back_left_lower_leg_col"><origin xyz="0.01325 0 -0.04925" rpy="0 -0.262813 0"/><geometry><cylinder radius="0.012" length="0.09"/></geometry></collision>
  </link>
  <joint name="back_left_foot_fixed" type="fixed">
    <parent link="back_left_lower_leg"/><child link="back_left_foot"/>
    <origin xyz="0.0265 0 -0.0985" rpy="0 0 0"/>
  </joint>
  <link name="back_left_foot">
    <collision name="back_left_foot_col"><geometry><sphere radius="0.0103"/></geometry></collision>
  </link>
  <!-- back_right -->
  <joint name="back_right_hip_roll" type="revolute">
    <parent link="body"/><child link="back_right_hip"/>
    <origin xyz="-0.101 -0.036 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.6" upper="0.6" effort="1.703" velocity="12"/>
  </joint>
  <link name="back_right_hip">
    <inertial><origin xyz="0 -0.0029 0"/><mass value="0.0623"/>
      <inertia ixx="4e-6" ixy="0" ixz="0" iyy="1.5e-5" iyz="0" izz="1.5e-5"/></inertial>
  </link>
  <joint name="back_right_hip_pitch" type="revolute">
    <parent link="back_right_hip"/><child link="back_right_upper_leg"/>
    <origin xyz="0 -0.03 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.4" upper="3.5" effort="1.703" velocity="12"/>
  </joint>
  <link name="back_right_upper_leg">
    <inertial><origin xyz="0 0 -0.0166"/><mass value="0.1279"/>
      <inertia ixx="8.2e-5" ixy="0" ixz="0" iyy="8.9e-5" iyz="0" izz="1.5e-5"/></inertial>
    <collision name="back_right_upper_leg_col"><origin xyz="0 0 -0.0375"/><geometry><cylinder radius="0.011" length="0.05"/></geometry></collision>
  </link>
  <joint name="back_right_knee" type="revolute">
    <parent link="back_right_upper_leg"/><child link="back_right_lower_leg"/>
    <origin xyz="0 0 -0.0751" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="3.1" effort="1.022" velocity="12"/>
  </joint>
  <link name="back_right_lower_leg">
    <inertial><origin xyz="0 0 -0.0202"/><mass value="0.0464"/>
      <inertia ixx="3.8e-5" ixy="0" ixz="0" iyy="3.5e-5" iyz="0" izz="4e-6"/></inertial>
    <collision name="back_right_lower_leg_col"><origin xyz="0.01325 0 -0.04925" rpy="0 -0.262813 0"/><geometry><cylinder radius="0.012" length="0.09"/></geometry></collision>
  </link>
  <joint name="back_right_foot_fixed" type="fixed">
    <parent link="back_right_lower_leg"/><child link="back_right_foot"/>
    <origin xyz="0.0265 0 -0.0985" rpy="0 0 0"/>
  </joint>
  <link name="back_right_foot">
    <collision name="back_right_foot_col"><geometry><sphere radius="0.0103"/></geometry></collision>
  </link>
</robot>
