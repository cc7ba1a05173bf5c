<?xml version="1.0"?>
<!--
  Planar three-link arm of Lin, Ray & Howard (ICRA 2017), Sec. IV-B.

  The paper gives no link lengths; the values used here are this project's
  choice: l1 = 1.0, l2 = 1.0, l3 = 0.5 (total reach 2.5), so that the paper's
  targets r*_x ~ U[-1, 1], r*_z ~ U[0, 2] (at most sqrt(5) ~ 2.24 from the
  base) are reachable.

  Conventions:
    * The arm moves in the x-z plane of base_link; all joints rotate about -y.
    * Zero pose q = 0: the arm is stretched along +x.
    * Joint axes are (0, -1, 0) so that a positive joint angle turns the distal
      links from +x toward +z (a rotation about +y would turn +x toward -z).
      Consequently the end-effector orientation, measured in the x-z plane from
      +x toward +z, is psi = q1 + q2 + q3, and the paper's start state
      q ~ U[0,10deg] x U[90,100deg] x U[0,10deg] has the arm raised above the
      base with the tip near (0.7, 1.55).
    * end_effector is a fixed frame at the tip of link3 (its x axis points
      along link3).
  Joint limits of +-pi are informational; the data generator does not clamp.
-->
<robot name="planar_3link">
  <material name="grey">
    <color rgba="0.5 0.5 0.5 1.0"/>
  </material>
  <material name="blue">
    <color rgba="0.2 0.4 0.8 1.0"/>
  </material>
  <material name="orange">
    <color rgba="0.9 0.5 0.1 1.0"/>
  </material>

  <link name="base_link">
    <visual>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry>
        <box size="0.2 0.2 0.1"/>
      </geometry>
      <material name="grey"/>
    </visual>
  </link>

  <!-- Links are cylinders along their local +x axis (a URDF cylinder is
       along z, hence the pitch of pi/2), centred at half the link length. -->
  <link name="link1">
    <visual>
      <origin xyz="0.5 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry>
        <cylinder radius="0.04" length="1.0"/>
      </geometry>
      <material name="blue"/>
    </visual>
  </link>

  <link name="link2">
    <visual>
      <origin xyz="0.5 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry>
        <cylinder radius="0.04" length="1.0"/>
      </geometry>
      <material name="blue"/>
    </visual>
  </link>

  <link name="link3">
    <visual>
      <origin xyz="0.25 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry>
        <cylinder radius="0.04" length="0.5"/>
      </geometry>
      <material name="blue"/>
    </visual>
  </link>

  <link name="end_effector">
    <visual>
      <geometry>
        <sphere radius="0.05"/>
      </geometry>
      <material name="orange"/>
    </visual>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="10.0" velocity="10.0"/>
  </joint>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="10.0" velocity="10.0"/>
  </joint>

  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="10.0" velocity="10.0"/>
  </joint>

  <joint name="end_effector_joint" type="fixed">
    <parent link="link3"/>
    <child link="end_effector"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
  </joint>
</robot>
