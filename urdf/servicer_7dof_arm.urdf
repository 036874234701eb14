<?xml version="1.0"?>
<!--
  Spatial 7-joint arm on a free-floating small-satellite servicer (6-DOF root chosen in the scenario YAML).
  Units: m, kg, kg m^2, rad, N m.  Base: 450 kg, 1.2 m x 1.1 m x 1.0 m box (asymmetric inertia,
  a small products-of-inertia term); arm: 42 kg, about 2.3 m reach, a z-y-z-y-z-y-z wrist-partitioned
  chain like the arms flown on ETS-VII and Orbital Express.  base_link origin = base centre of mass.
-->
<robot name="servicer_7dof_arm">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="450"/>
      <inertia ixx="82.9" ixy="1.2" ixz="-0.8" iyy="91.5" iyz="0.5" izz="99.2"/>
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0.6 0 0.3" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="40.0" velocity="1.0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.10" rpy="0 0 0"/>
      <mass value="8.0"/>
      <inertia ixx="0.06" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.03"/>
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.20" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="40.0" velocity="1.0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 0.30" rpy="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="0.35" ixy="0" ixz="0" iyy="0.35" iyz="0" izz="0.03"/>
    </inertial>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 0.60" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="25.0" velocity="1.0"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <mass value="7.0"/>
      <inertia ixx="0.08" ixy="0" ixz="0" iyy="0.08" iyz="0" izz="0.02"/>
    </inertial>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0 0 0.30" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.4" upper="2.4" effort="25.0" velocity="1.0"/>
  </joint>
  <link name="link4">
    <inertial>
      <origin xyz="0 0 0.28" rpy="0 0 0"/>
      <mass value="8.0"/>
      <inertia ixx="0.26" ixy="0" ixz="0" iyy="0.26" iyz="0" izz="0.02"/>
    </inertial>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 0 0.55" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="10.0" velocity="1.0"/>
  </joint>
  <link name="link5">
    <inertial>
      <origin xyz="0 0 0.10" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0 0 0.20" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="10.0" velocity="1.0"/>
  </joint>
  <link name="link6">
    <inertial>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.012" ixy="0" ixz="0" iyy="0.012" iyz="0" izz="0.006"/>
    </inertial>
  </link>
  <joint name="joint7" type="revolute">
    <parent link="link6"/>
    <child link="link7"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="5.0" velocity="1.0"/>
  </joint>
  <link name="link7">
    <inertial>
      <origin xyz="0.01 0.005 0.05" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.006" ixy="0" ixz="0" iyy="0.007" iyz="0" izz="0.004"/>
    </inertial>
  </link>
  <joint name="end_effector_joint" type="fixed">
    <parent link="link7"/>
    <child link="end_effector"/>
    <origin xyz="0 0 0.10" rpy="0 0 0"/>
  </joint>
  <link name="end_effector"/>
</robot>
