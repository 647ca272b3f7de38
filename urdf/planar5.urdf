<?xml version="1.0"?>
<robot name="planar5">
  <material name="base_grey"><color rgba="0.3 0.3 0.3 1"/></material>
  <material name="link_blue"><color rgba="0.2 0.4 0.8 1"/></material>
  <link name="base">
    <visual><geometry><box size="0.1 0.1 0.05"/></geometry><material name="base_grey"/></visual>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-31.4159" upper="31.4159" effort="1000" velocity="100"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/><mass value="1"/>
      <inertia ixx="1.3333e-05" ixy="0" ixz="0" iyy="0.013333" iyz="0" izz="0.013333"/>
    </inertial>
    <visual>
      <origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.4"/></geometry>
      <material name="link_blue"/>
    </visual>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-31.4159" upper="31.4159" effort="1000" velocity="100"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/><mass value="1"/>
      <inertia ixx="1.3333e-05" ixy="0" ixz="0" iyy="0.013333" iyz="0" izz="0.013333"/>
    </inertial>
    <visual>
      <origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.4"/></geometry>
      <material name="link_blue"/>
    </visual>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-31.4159" upper="31.4159" effort="1000" velocity="100"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/><mass value="1"/>
      <inertia ixx="1.3333e-05" ixy="0" ixz="0" iyy="0.013333" iyz="0" izz="0.013333"/>
    </inertial>
    <visual>
      <origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.4"/></geometry>
      <material name="link_blue"/>
    </visual>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-31.4159" upper="31.4159" effort="1000" velocity="100"/>
  </joint>
  <link name="link4">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/><mass value="1"/>
      <inertia ixx="1.3333e-05" ixy="0" ixz="0" iyy="0.013333" iyz="0" izz="0.013333"/>
    </inertial>
    <visual>
      <origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.4"/></geometry>
      <material name="link_blue"/>
    </visual>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-31.4159" upper="31.4159" effort="1000" velocity="100"/>
  </joint>
  <link name="link5">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/><mass value="1"/>
      <inertia ixx="1.3333e-05" ixy="0" ixz="0" iyy="0.013333" iyz="0" izz="0.013333"/>
    </inertial>
    <visual>
      <origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.4"/></geometry>
      <material name="link_blue"/>
    </visual>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="link5"/><child link="tip"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>
