<?xml version="1.0"?>
<!-- A small spatial three-joint arm, the first three joints of most industrial and desktop arms: a base
     yaw, a shoulder pitch and an elbow pitch (models/spatial_arm.toml; docs/model-file.md, "The URDF
     route"). Sizes and masses of a small real arm: a 1.2 kg turret 0.12 m high, a 0.30 m upper arm of
     1.5 kg and a 0.25 m forearm of 1.0 kg (aluminium tubes with their joint motors). z is up, gravity acts
     along -z; at q = 0 the arm stands straight up (an equilibrium, as the T-S model needs). The links are
     uniform cylinders: inertia m (3 r^2 + L^2) / 12 across and m r^2 / 2 along their length. -->
<robot name="spatial_arm">
  <link name="base"/>

  <joint name="base_yaw" type="revolute">
    <parent link="base"/>
    <child link="turret"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="20.0"/>
    <dynamics damping="0.05"/>
  </joint>

  <link name="turret">
    <inertial>   <!-- cylinder r = 0.05 m, h = 0.12 m -->
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.00219" ixy="0" ixz="0" iyy="0.00219" iyz="0" izz="0.0015"/>
    </inertial>
  </link>

  <joint name="shoulder" type="revolute">
    <parent link="turret"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5707963267948966" upper="1.5707963267948966" velocity="2.0" effort="20.0"/>
    <dynamics damping="0.05"/>
  </joint>

  <link name="upper_arm">
    <inertial>   <!-- cylinder r = 0.03 m, L = 0.30 m -->
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.0114" ixy="0" ixz="0" iyy="0.0114" iyz="0" izz="0.000675"/>
    </inertial>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 0.30" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" velocity="2.0" effort="10.0"/>
    <dynamics damping="0.05"/>
  </joint>

  <link name="forearm">
    <inertial>   <!-- cylinder r = 0.025 m, L = 0.25 m -->
      <origin xyz="0 0 0.125" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.00536" ixy="0" ixz="0" iyy="0.00536" iyz="0" izz="0.0003125"/>
    </inertial>
  </link>

  <joint name="tool_joint" type="fixed">
    <parent link="forearm"/>
    <child link="tool"/>
    <origin xyz="0 0 0.25" rpy="0 0 0"/>
  </joint>

  <link name="tool"/>
</robot>
