<?xml version="1.0"?>
<!-- The cartpole with soft walls of the paper (eq. 15, Sec. V-B), as a robot description.
     A cart (m_c = 1 kg) slides along x on a prismatic joint pushed by the force u; a massless
     pole of length l = 0.5 m carries a point mass m_p = 0.1 kg at its tip.  The joint angle
     turns about -y, so that the tip is at x_cart - l sin(angle), the paper's sign.  Two walls
     stand at distance d = 0.15 m from the upright tip (their faces at d + r, r the radius of
     the tip's contact sphere).  The stiffness of the walls (k = 10 N/m) is given in the
     system file, not here. -->
<robot name="cartpole">
  <link name="world"/>
  <link name="cart">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="pole">
    <inertial>
      <origin xyz="0 0 0.5"/>
      <mass value="0.1"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <collision name="tip">
      <origin xyz="0 0 0.5"/>
      <geometry><sphere radius="0.02"/></geometry>
    </collision>
  </link>
  <link name="wall_1">
    <collision name="wall_1">
      <origin xyz="0.27 0 0.5"/>
      <geometry><box size="0.2 0.5 1.0"/></geometry>
    </collision>
  </link>
  <link name="wall_2">
    <collision name="wall_2">
      <origin xyz="-0.27 0 0.5"/>
      <geometry><box size="0.2 0.5 1.0"/></geometry>
    </collision>
  </link>
  <joint name="slider" type="prismatic">
    <parent link="world"/>
    <child link="cart"/>
    <axis xyz="1 0 0"/>
    <limit effort="1e6" lower="-1e3" upper="1e3" velocity="1e6"/>
  </joint>
  <joint name="hinge" type="continuous">
    <parent link="cart"/>
    <child link="pole"/>
    <axis xyz="0 -1 0"/>
  </joint>
  <joint name="wall_1_weld" type="fixed">
    <parent link="world"/>
    <child link="wall_1"/>
  </joint>
  <joint name="wall_2_weld" type="fixed">
    <parent link="world"/>
    <child link="wall_2"/>
  </joint>
  <transmission name="push">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="slider"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="push"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
</robot>
