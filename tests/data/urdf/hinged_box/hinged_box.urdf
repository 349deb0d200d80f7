<?xml version="1.0"?>
<!-- A box with a hinged lid and a knob on the lid, written by hand as a ROS package would
     have it: metres, radians, meshes named by package:// and relative paths. -->
<robot name="hinged_box">
  <material name="red">
    <color rgba="0.8 0.1 0.1 1"/>
  </material>

  <!-- 100 x 60 x 40 mm; the OBJ is centred on its own origin, in metres. -->
  <link name="base">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry>
        <mesh filename="package://hinged_box/meshes/base.obj"/>
      </geometry>
    </visual>
  </link>

  <!-- 100 x 10 x 60 mm in its own frame (y is its thickness), the PLY in millimetres. -->
  <link name="lid">
    <visual>
      <geometry>
        <mesh filename="meshes/lid.ply" scale="0.001 0.001 0.001"/>
      </geometry>
      <material name="red"/>
    </visual>
  </link>

  <link name="knob">
    <visual>
      <origin xyz="0 0.005 0"/>
      <geometry>
        <box size="0.01 0.01 0.01"/>
      </geometry>
    </visual>
  </link>

  <!-- Along the base's back top edge; rolled 90 degrees so the lid's y is the base's z and
       the hinge axis (joint z) is the base's -y: a positive angle lifts the lid's free edge. -->
  <joint name="hinge" type="revolute">
    <parent link="base"/>
    <child link="lid"/>
    <origin xyz="-0.05 0 0.04" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="2" effort="1" velocity="1"/>
  </joint>

  <joint name="knob_mount" type="fixed">
    <parent link="lid"/>
    <child link="knob"/>
    <origin xyz="0.09 0.01 0"/>
  </joint>
</robot>
