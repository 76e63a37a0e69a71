<?xml version="1.0"?>
<!-- kr360-rail: a KR360-class 6-axis robot on a 4 m linear rail (the cockpit's default robot).
     Every joint origin is a pure translation in the frame of the link before it; link frame = joint frame.
     Masses and centres of mass as specified; inertia tensors of solid boxes (only mass and CoM enter the static model).
     The 200 kg end effector is not in this file: it is the payload of the cell file. -->
<robot name="kr360_rail">
  <link name="world"/>
  <link name="carriage">
    <inertial>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <mass value="600"/>
      <inertia ixx="34.0000" ixy="0" ixz="0" iyy="52.0000" iyz="0" izz="82.0000"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <geometry><box size="1 0.8 0.2"/></geometry>
    </visual>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0.25 0 0.6" rpy="0 0 0"/>
      <mass value="900"/>
      <inertia ixx="151.5000" ixy="0" ixz="0" iyy="165.7500" iyz="0" izz="135.7500"/>
    </inertial>
    <visual>
      <origin xyz="0.25 0 0.6" rpy="0 0 0"/>
      <geometry><box size="1 0.9 1.1"/></geometry>
    </visual>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 0.65" rpy="0 0 0"/>
      <mass value="450"/>
      <inertia ixx="87.7500" ixy="0" ixz="0" iyy="87.7500" iyz="0" izz="6.7500"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.65" rpy="0 0 0"/>
      <geometry><box size="0.3 0.3 1.5"/></geometry>
    </visual>
  </link>
  <link name="link3">
    <inertial>
      <origin xyz="0.2 0 0.055" rpy="0 0 0"/>
      <mass value="300"/>
      <inertia ixx="6.1250" ixy="0" ixz="0" iyy="15.3125" iyz="0" izz="15.3125"/>
    </inertial>
    <visual>
      <origin xyz="0.2 0 0.055" rpy="0 0 0"/>
      <geometry><box size="0.7 0.35 0.35"/></geometry>
    </visual>
  </link>
  <link name="link4">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="100"/>
      <inertia ixx="1.0417" ixy="0" ixz="0" iyy="7.2708" iyz="0" izz="7.2708"/>
    </inertial>
    <visual>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <geometry><box size="0.9 0.25 0.25"/></geometry>
    </visual>
  </link>
  <link name="link5">
    <inertial>
      <origin xyz="0.1 0 0" rpy="0 0 0"/>
      <mass value="30"/>
      <inertia ixx="0.1620" ixy="0" ixz="0" iyy="0.1810" iyz="0" izz="0.1810"/>
    </inertial>
    <visual>
      <origin xyz="0.1 0 0" rpy="0 0 0"/>
      <geometry><box size="0.2 0.18 0.18"/></geometry>
    </visual>
  </link>
  <link name="link6">
    <inertial>
      <origin xyz="0.02 0 0" rpy="0 0 0"/>
      <mass value="5"/>
      <inertia ixx="0.0187" ixy="0" ixz="0" iyy="0.0100" iyz="0" izz="0.0100"/>
    </inertial>
    <visual>
      <origin xyz="0.02 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.15 0.15"/></geometry>
    </visual>
  </link>
  <joint name="e1" type="prismatic">
    <parent link="world"/>
    <child link="carriage"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="4" effort="20000" velocity="1"/>
  </joint>
  <joint name="q1" type="revolute">
    <parent link="carriage"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.228859116" upper="3.228859116" effort="30000" velocity="1.48353"/>
  </joint>
  <joint name="q2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.5 0 1.045" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.047197551" upper="1.919862177" effort="30000" velocity="1.22173"/>
  </joint>
  <joint name="q3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 1.3" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.617993878" upper="2.094395102" effort="20000" velocity="1.22173"/>
  </joint>
  <joint name="q4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0 0 0.055" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-6.108652382" upper="6.108652382" effort="5000" velocity="1.309"/>
  </joint>
  <joint name="q5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="1.025 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.181661565" upper="2.181661565" effort="5000" velocity="1.309"/>
  </joint>
  <joint name="q6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0.29 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-6.108652382" upper="6.108652382" effort="3000" velocity="2.0944"/>
  </joint>
  <link name="flange"/>
  <joint name="flange_fixed" type="fixed">
    <parent link="link6"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
</robot>
