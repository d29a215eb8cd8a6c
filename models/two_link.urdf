<?xml version="1.0"?>
<!-- The seed paper's planar 2-link arm (models/two_link.toml) as a URDF: the same numbers, so that
     models/two_link_urdf.toml gives the same model as models/two_link.toml (docs/model-file.md, "The
     URDF route"). The arm moves in the x-z plane: both joint axes are -y, gravity acts along -z, and at
     q = 0 the arm hangs straight down. Each link is a uniform rod: centre of mass at half its length,
     inertia m L^2 / 12 about the axis (and 1e-4 kg m^2 about its own length, which the planar motion
     never uses). The "hand" frame at the end of the forearm gives the forearm's length. -->
<robot name="two_link">
  <link name="base"/>

  <joint name="shoulder" type="revolute">
    <parent link="base"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="4.0" effort="50.0"/>
    <dynamics damping="0.1"/>
  </joint>

  <link name="upper_arm">
    <inertial>
      <origin xyz="0 0 -0.25" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.020833333333333332" ixy="0" ixz="0" iyy="0.020833333333333332" iyz="0" izz="0.0001"/>
    </inertial>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 -0.5" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="4.0" effort="50.0"/>
    <dynamics damping="0.1"/>
  </joint>

  <link name="forearm">
    <inertial>
      <origin xyz="0 0 -0.25" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.020833333333333332" ixy="0" ixz="0" iyy="0.020833333333333332" iyz="0" izz="0.0001"/>
    </inertial>
  </link>

  <joint name="hand_joint" type="fixed">
    <parent link="forearm"/>
    <child link="hand"/>
    <origin xyz="0 0 -0.5" rpy="0 0 0"/>
  </joint>

  <link name="hand"/>
</robot>
