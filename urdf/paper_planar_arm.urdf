<?xml version="1.0"?>
<!--
  Planar 2-DOF arm on a free-floating base: Flores-Abad et al. 2016, Table 1 and Fig. 4.
  Units: m, kg, kg m^2, rad, N m.  The arm moves in the x-y plane, joint axes along z.
  base_link origin = base centre of mass (the paper's C0); joint 1 at 0.5 m along the base x axis
  (half the base's 1 m side).  Each link: 0.5 m joint-to-COM, 0.5 m COM-to-next-joint, 25 kg,
  I_zz = 2.5 kg m^2 (I_xx, I_yy do not enter the planar dynamics; chosen positive and physical).
  Base I_zz = 25 kg m^2 as printed in Table 1; config/paper_cube_base.yaml overrides it with the
  inertia of a solid 1 m, 1100 kg cube (183.3 kg m^2).
  The free-floating root joint (planar x, y, yaw) is chosen in the scenario YAML.
-->
<robot name="paper_planar_arm">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1100"/>
      <inertia ixx="25" ixy="0" ixz="0" iyy="25" iyz="0" izz="25"/>
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963267948966" upper="1.5707963267948966" effort="3.0" velocity="2.0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="25"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="2.5" iyz="0" izz="2.5"/>
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963267948966" upper="1.5707963267948966" effort="3.0" velocity="2.0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="25"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="2.5" iyz="0" izz="2.5"/>
    </inertial>
  </link>
  <joint name="end_effector_joint" type="fixed">
    <parent link="link2"/>
    <child link="end_effector"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="end_effector"/>
</robot>
