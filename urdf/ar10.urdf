<?xml version="1.0"?>
<!--
  AR10 robotic hand (Active8 Robots), right hand: kinematic model for
  torch_constraints (Lin, Ray & Howard, ICRA 2017, Sec. IV-C: the thumb presses
  remote-control buttons, the middle finger moves in the null space).

  Written for this project from the manufacturer's published kinematic
  dimensions (joint origins, axes, limits, distal coupling and fingertip
  points of its ar10.urdf, release 1.2). Only those numbers are reproduced;
  the structure, names and the simple box/cylinder visuals are this
  project's own. The manufacturer's angles 1.57 and 3.14 are kept as written
  (not pi/2, pi) so that positions agree with its model to machine precision.
  Each finger is one serial chain; the second (parallel) side plate of the
  real fingers and thumb does not move the fingertip and is left out.

  Frames (metres, radians):
    * Root link `wrist` is the frame of the manufacturer's root link (the
      wrist plate), so positions compare with its model without a transform.
      `palm` sits 15.5 mm along +y and 48.15 mm along +z from it, unrotated.
    * Palm axes: +z points from the wrist along the (straight) fingers; +y is
      the palm normal on the palm side (the fingers flex towards +y); +x runs
      across the palm from the index/thumb side (-x) to the little finger (+x).
    * Fingers (index, middle, ring, little): joints <finger>_mcp (proximal),
      <finger>_pip (middle) and <finger>_dip (distal). All three rotate about
      the palm x direction (axis -x in a frame turned 3.14 rad about x), so each
      finger moves in a plane x = const of the palm. <finger>_dip is a
      <mimic> of <finger>_pip: q_dip = 0.49 * q_pip + 0.16 (yourdfpy applies
      it; pytorch-kinematics 0.10 ignores <mimic> and exposes <finger>_dip as a
      free joint that the caller must set). Proximal and intermediate links are
      45 mm and 30 mm long; the tip frame <finger>_tip is 20 mm along the distal
      link from the dip axis, offset 5 mm sideways onto (within 0.5 mm of) the
      finger centre line; it is the manufacturer's fingertip frame (same point,
      same orientation).
    * Thumb: thumb_rotate rotates the thumb about its base (opposition), and
      thumb_flex flexes it. thumb_tip is 55 mm from the thumb_flex axis along
      the distal segment; it is the manufacturer's thumb-tip frame.
    * Servo channels of the real hand: thumb_rotate 0, thumb_flex 1,
      little 2 (mcp) / 3 (pip), ring 4 / 5, middle 6 / 7, index 8 / 9.
      The hand is driven by linear actuators; joint angles here are rotations
      in radians, not actuator commands.
-->
<robot name="ar10_right">
  <material name="ar10_dark">
    <color rgba="0.15 0.15 0.2 1.0"/>
  </material>
  <material name="ar10_blue">
    <color rgba="0.2 0.35 0.7 1.0"/>
  </material>
  <material name="ar10_light">
    <color rgba="0.6 0.7 0.85 1.0"/>
  </material>
  <material name="ar10_tip">
    <color rgba="0.9 0.5 0.1 1.0"/>
  </material>

  <!-- ===================== wrist and palm ===================== -->
  <link name="wrist">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.035" length="0.004"/>
      </geometry>
      <material name="ar10_dark"/>
    </visual>
    <visual>
      <origin xyz="0 0.005 0.025" rpy="0 0 0"/>
      <geometry>
        <box size="0.055 0.04 0.046"/>
      </geometry>
      <material name="ar10_dark"/>
    </visual>
  </link>
  <link name="palm">
    <visual>
      <origin xyz="-0.015 -0.012 0.045" rpy="0 0 0"/>
      <geometry>
        <box size="0.09 0.012 0.1"/>
      </geometry>
      <material name="ar10_blue"/>
    </visual>
  </link>
  <joint name="wrist_to_palm" type="fixed">
    <parent link="wrist"/>
    <child link="palm"/>
    <origin xyz="0 0.0155 0.04815" rpy="0 0 0"/>
  </joint>

  <!-- ===================== fingers =====================
       Per finger, in its own frames (metres):
         <f>_mcp origin = knuckle mount on the palm (x, -0.012, z) plus the
           2 mm offset -0.002 along x to the joint; rpy 3.14 0 0 turns the
           finger frame so that the finger extends along its local -z.
         <f>_pip  at (0.001, 0, -0.045)  in <f>_proximal
         <f>_dip  at (-0.001, 0, -0.030) in <f>_intermediate
         <f>_tip  at (-0.005, 0, -0.020) in <f>_distal: the fingertip point on
           the distal link (the manufacturer's fingertip frame), on the finger
           centre line between the two side plates.
       Visual boxes are centred on that centre line. -->

  <!-- index finger (servo channels 8, 9) -->
  <link name="index_proximal">
    <visual>
      <origin xyz="-0.0045 0 -0.0225" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.012 0.045"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="index_intermediate">
    <visual>
      <origin xyz="-0.0055 0 -0.015" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.012 0.03"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="index_distal">
    <visual>
      <origin xyz="-0.0045 0 -0.0125" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.012 0.025"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="index_tip">
    <visual>
      <geometry>
        <sphere radius="0.004"/>
      </geometry>
      <material name="ar10_tip"/>
    </visual>
  </link>
  <joint name="index_mcp" type="revolute">
    <parent link="palm"/>
    <child link="index_proximal"/>
    <origin xyz="-0.042 -0.012 0.095" rpy="3.14 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.17" upper="1.57" effort="1000.0" velocity="0.5"/>
  </joint>
  <joint name="index_pip" type="revolute">
    <parent link="index_proximal"/>
    <child link="index_intermediate"/>
    <origin xyz="0.001 0 -0.045" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.17" upper="1.57" effort="1000.0" velocity="0.5"/>
  </joint>
  <joint name="index_dip" type="revolute">
    <parent link="index_intermediate"/>
    <child link="index_distal"/>
    <origin xyz="-0.001 0 -0.03" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.17" upper="1.57" effort="1000.0" velocity="0.5"/>
    <mimic joint="index_pip" multiplier="0.49" offset="0.16"/>
  </joint>
  <joint name="index_tip_joint" type="fixed">
    <parent link="index_distal"/>
    <child link="index_tip"/>
    <origin xyz="-0.005 0 -0.02" rpy="0 0 0"/>
  </joint>

  <!-- middle finger (servo channels 6, 7) -->
  <link name="middle_proximal">
    <visual>
      <origin xyz="-0.0045 0 -0.0225" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.012 0.045"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="middle_intermediate">
    <visual>
      <origin xyz="-0.0055 0 -0.015" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.012 0.03"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="middle_distal">
    <visual>
      <origin xyz="-0.0045 0 -0.0125" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.012 0.025"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="middle_tip">
    <visual>
      <geometry>
        <sphere radius="0.004"/>
      </geometry>
      <material name="ar10_tip"/>
    </visual>
  </link>
  <joint name="middle_mcp" type="revolute">
    <parent link="palm"/>
    <child link="middle_proximal"/>
    <origin xyz="-0.021 -0.012 0.1" rpy="3.14 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.17" upper="1.57" effort="1000.0" velocity="0.5"/>
  </joint>
  <joint name="middle_pip" type="revolute">
    <parent link="middle_proximal"/>
    <child link="middle_intermediate"/>
    <origin xyz="0.001 0 -0.045" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.17" upper="1.57" effort="1000.0" velocity="0.5"/>
  </joint>
  <joint name="middle_dip" type="revolute">
    <parent link="middle_intermediate"/>
    <child link="middle_distal"/>
    <origin xyz="-0.001 0 -0.03" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.17" upper="1.57" effort="1000.0" velocity="0.5"/>
    <mimic joint="middle_pip" multiplier="0.49" offset="0.16"/>
  </joint>
  <joint name="middle_tip_joint" type="fixed">
    <parent link="middle_distal"/>
    <child link="middle_tip"/>
    <origin xyz="-0.005 0 -0.02" rpy="0 0 0"/>
  </joint>

  <!-- ring finger (servo channels 4, 5) -->
  <link name="ring_proximal">
    <visual>
      <origin xyz="-0.0045 0 -0.0225" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.012 0.045"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="ring_intermediate">
    <visual>
      <origin xyz="-0.0055 0 -0.015" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.012 0.03"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="ring_distal">
    <visual>
      <origin xyz="-0.0045 0 -0.0125" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.012 0.025"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="ring_tip">
    <visual>
      <geometry>
        <sphere radius="0.004"/>
      </geometry>
      <material name="ar10_tip"/>
    </visual>
  </link>
  <joint name="ring_mcp" type="revolute">
    <parent link="palm"/>
    <child link="ring_proximal"/>
    <origin xyz="0.0007 -0.012 0.09" rpy="3.14 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.17" upper="1.57" effort="1000.0" velocity="0.5"/>
  </joint>
  <joint name="ring_pip" type="revolute">
    <parent link="ring_proximal"/>
    <child link="ring_intermediate"/>
    <origin xyz="0.001 0 -0.045" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.17" upper="1.57" effort="1000.0" velocity="0.5"/>
  </joint>
  <joint name="ring_dip" type="revolute">
    <parent link="ring_intermediate"/>
    <child link="ring_distal"/>
    <origin xyz="-0.001 0 -0.03" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.17" upper="1.57" effort="1000.0" velocity="0.5"/>
    <mimic joint="ring_pip" multiplier="0.49" offset="0.16"/>
  </joint>
  <joint name="ring_tip_joint" type="fixed">
    <parent link="ring_distal"/>
    <child link="ring_tip"/>
    <origin xyz="-0.005 0 -0.02" rpy="0 0 0"/>
  </joint>

  <!-- little finger (servo channels 2, 3) -->
  <link name="little_proximal">
    <visual>
      <origin xyz="-0.0045 0 -0.0225" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.012 0.045"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="little_intermediate">
    <visual>
      <origin xyz="-0.0055 0 -0.015" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.012 0.03"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="little_distal">
    <visual>
      <origin xyz="-0.0045 0 -0.0125" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.012 0.025"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="little_tip">
    <visual>
      <geometry>
        <sphere radius="0.004"/>
      </geometry>
      <material name="ar10_tip"/>
    </visual>
  </link>
  <joint name="little_mcp" type="revolute">
    <parent link="palm"/>
    <child link="little_proximal"/>
    <origin xyz="0.0215 -0.012 0.08" rpy="3.14 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.17" upper="1.57" effort="1000.0" velocity="0.5"/>
  </joint>
  <joint name="little_pip" type="revolute">
    <parent link="little_proximal"/>
    <child link="little_intermediate"/>
    <origin xyz="0.001 0 -0.045" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.17" upper="1.57" effort="1000.0" velocity="0.5"/>
  </joint>
  <joint name="little_dip" type="revolute">
    <parent link="little_intermediate"/>
    <child link="little_distal"/>
    <origin xyz="-0.001 0 -0.03" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.17" upper="1.57" effort="1000.0" velocity="0.5"/>
    <mimic joint="little_pip" multiplier="0.49" offset="0.16"/>
  </joint>
  <joint name="little_tip_joint" type="fixed">
    <parent link="little_distal"/>
    <child link="little_tip"/>
    <origin xyz="-0.005 0 -0.02" rpy="0 0 0"/>
  </joint>

  <!-- ===================== thumb (servo channels 0, 1) =====================
       thumb_mount: the bracket of the rotation servo on the palm, tilted
         -1.29 rad about the palm y axis.
       thumb_rotate (channel 0): rotation of the whole thumb about its base.
       thumb_base -> thumb_metacarpal: fixed 6.8 mm offset along the rotation
         axis and a 3.14 rad turn about it.
       thumb_flex_mount: pivot of the flexion joint on the metacarpal plate.
       thumb_flex (channel 1): flexion of the distal thumb segment.
       thumb_tip: at (0.0048575, -0.055, 0) in thumb_distal, i.e. 55 mm along
         the distal segment from the flexion axis, on its centre line; this is
         the manufacturer's thumb-tip frame (same point, same orientation). -->
  <link name="thumb_mount">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.006 0.012 0.012"/>
      </geometry>
      <material name="ar10_dark"/>
    </visual>
  </link>
  <link name="thumb_base">
    <visual>
      <origin xyz="0.0034 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.0068 0.016 0.016"/>
      </geometry>
      <material name="ar10_blue"/>
    </visual>
  </link>
  <link name="thumb_metacarpal">
    <visual>
      <origin xyz="-0.0045 0.018 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.012 0.04 0.02"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="thumb_flex_mount">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.006 0.006 0.006"/>
      </geometry>
      <material name="ar10_dark"/>
    </visual>
  </link>
  <link name="thumb_distal">
    <visual>
      <origin xyz="0.0024 -0.0275 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.014 0.055 0.012"/>
      </geometry>
      <material name="ar10_light"/>
    </visual>
  </link>
  <link name="thumb_tip">
    <visual>
      <geometry>
        <sphere radius="0.004"/>
      </geometry>
      <material name="ar10_tip"/>
    </visual>
  </link>
  <joint name="thumb_mount_joint" type="fixed">
    <parent link="palm"/>
    <child link="thumb_mount"/>
    <origin xyz="-0.041 -0.012 0.022" rpy="0 -1.29 0"/>
  </joint>
  <joint name="thumb_rotate" type="revolute">
    <parent link="thumb_mount"/>
    <child link="thumb_base"/>
    <origin xyz="-0.0015 0 0" rpy="-1.57 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0.85" upper="2.15" effort="1000.0" velocity="0.5"/>
  </joint>
  <joint name="thumb_base_to_metacarpal" type="fixed">
    <parent link="thumb_base"/>
    <child link="thumb_metacarpal"/>
    <origin xyz="0.0068 0 0" rpy="3.14 0 0"/>
  </joint>
  <joint name="thumb_flex_mount_joint" type="fixed">
    <parent link="thumb_metacarpal"/>
    <child link="thumb_flex_mount"/>
    <origin xyz="-0.009 0.0365 0.0065" rpy="0 1.57 0"/>
  </joint>
  <joint name="thumb_flex" type="revolute">
    <parent link="thumb_flex_mount"/>
    <child link="thumb_distal"/>
    <origin xyz="0.002 0 0" rpy="3.14 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0.34" upper="1.5" effort="1000.0" velocity="0.5"/>
  </joint>
  <joint name="thumb_tip_joint" type="fixed">
    <parent link="thumb_distal"/>
    <child link="thumb_tip"/>
    <origin xyz="0.0048575 -0.055 0" rpy="3.14 0 0"/>
  </joint>
</robot>
