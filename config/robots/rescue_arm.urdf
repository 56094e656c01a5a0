<?xml version="1.0"?>
<!--
  rescue_arm: the default manipulator of rescue-grasp, written for this project.

  A 6-DOF arm of a tracked rescue robot's size: shoulder yaw/pitch, elbow, and a spherical
  wrist (roll, pitch, roll) whose centre is 0.85 m from the shoulder pitch axis; 0.96 m from the
  shoulder pitch axis to the flange (tool0), about 1.04 m to the tool centre point. Zero
  configuration: arm straight up along +z. Positive pitch tilts the arm towards +x.

  Gripper: parallel two-finger gripper on the flange, geometry of GPD's default hand
  (gpd/cfg/hand_geometry.cfg): finger width 0.01 m (closing direction, y), hand height
  0.02 m (x), hand depth (finger length) 0.06 m (z), outer diameter 0.12 m when fully open.
  finger_left_joint (prismatic, 0..0.05 m) moves the left finger's inner face to y = +q;
  finger_right_joint mimics it (-y), so the opening between the inner faces is 2q, 0..0.1 m.
  (robot_model keeps mimic joints as independent joint-vector entries; call apply_mimic.)

  Camera: a wrist-mounted D435-class depth camera (90 x 25 x 25 mm, 72 g) on the +x side of
  the gripper, looking along the tool axis (+z of tool0). camera_link uses the ROS body
  convention (x forward, y left, z up), camera_optical the optical one (x right, y down,
  z forward). The same transform is config/robots/rescue_arm.toml's hand_eye entry.

  Collision geometry: primitives only (cylinders, boxes, spheres). Inertials: solid
  primitives of the listed masses (aluminium/carbon arm of ~18 kg, 5 kg payload class).
  Units: m, rad, kg, kg m^2, rad/s, m/s, N m, N.
-->
<robot name="rescue_arm">
  <!-- mounting flange and yaw drive housing on the robot deck -->
  <link name="base_link">
    <collision>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.12"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="4"/>
      <inertia ixx="0.0129" ixy="0" ixz="0" iyy="0.0129" iyz="0" izz="0.0162"/>
    </inertial>
  </link>
  <!-- joint 1: shoulder yaw -->
  <joint name="shoulder_yaw_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" velocity="1.5" effort="150"/>
  </joint>
  <!-- shoulder pitch drive -->
  <link name="shoulder_link">
    <collision>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.14"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <mass value="3.5"/>
      <inertia ixx="0.0100042" ixy="0" ixz="0" iyy="0.0100042" iyz="0" izz="0.008575"/>
    </inertial>
  </link>
  <!-- joint 2: shoulder pitch -->
  <joint name="shoulder_pitch_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.14" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" velocity="1.2" effort="150"/>
  </joint>
  <!-- upper arm tube, 0.45 m, elbow drive at the far end -->
  <link name="upper_arm_link">
    <collision>
      <origin xyz="0 0 0.225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.33"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.45" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.22" rpy="0 0 0"/>
      <mass value="4.5"/>
      <inertia ixx="0.0782156" ixy="0" ixz="0" iyy="0.0782156" iyz="0" izz="0.00455625"/>
    </inertial>
  </link>
  <!-- joint 3: elbow -->
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0 0 0.45" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="2.6" velocity="1.5" effort="80"/>
  </joint>
  <!-- proximal forearm with the wrist roll drive -->
  <link name="forearm_link">
    <collision>
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.14"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <mass value="2.2"/>
      <inertia ixx="0.00975333" ixy="0" ixz="0" iyy="0.00975333" iyz="0" izz="0.00176"/>
    </inertial>
  </link>
  <!-- joint 4: wrist roll (about the forearm) -->
  <joint name="wrist_roll_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="0 0 0.22" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" velocity="2.5" effort="28"/>
  </joint>
  <!-- distal forearm, wrist pitch drive -->
  <link name="wrist_1_link">
    <collision>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.12"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.0036075" ixy="0" ixz="0" iyy="0.0036075" iyz="0" izz="0.000735"/>
    </inertial>
  </link>
  <!-- joint 5: wrist pitch, the wrist centre -->
  <joint name="wrist_pitch_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0 0.18" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" velocity="2.5" effort="28"/>
  </joint>
  <!-- wrist pitch housing -->
  <link name="wrist_2_link">
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.045"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="0.9"/>
      <inertia ixx="0.000755625" ixy="0" ixz="0" iyy="0.000755625" iyz="0" izz="0.00055125"/>
    </inertial>
  </link>
  <!-- joint 6: flange roll -->
  <joint name="flange_roll_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" velocity="3" effort="15"/>
  </joint>
  <!-- flange roll body -->
  <link name="wrist_3_link">
    <collision>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.03"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000114375" ixy="0" ixz="0" iyy="0.000114375" iyz="0" izz="0.00018375"/>
    </inertial>
  </link>
  <!-- the flange: tool mounting face, z along the tool axis -->
  <joint name="flange_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.03" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>
  <joint name="gripper_mount_joint" type="fixed">
    <parent link="tool0"/>
    <child link="gripper_base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <!-- gripper palm, 0.05 x 0.15 x 0.05 m, finger rails on its top face at z = 0.05 -->
  <link name="gripper_base_link">
    <collision>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <geometry><box size="0.05 0.15 0.05"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.00125" ixy="0" ixz="0" iyy="0.00025" iyz="0" izz="0.00125"/>
    </inertial>
  </link>
  <!-- left finger: inner face at y = +q -->
  <joint name="finger_left_joint" type="prismatic">
    <parent link="gripper_base_link"/>
    <child link="finger_left_link"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.05" velocity="0.1" effort="70"/>
  </joint>
  <!-- finger: hand height 0.02 (x), width 0.01 (y), depth 0.06 (z) -->
  <link name="finger_left_link">
    <collision>
      <origin xyz="0 0.005 0.03" rpy="0 0 0"/>
      <geometry><box size="0.02 0.01 0.06"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0.005 0.03" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.54167e-05" ixy="0" ixz="0" iyy="1.66667e-05" iyz="0" izz="2.08333e-06"/>
    </inertial>
  </link>
  <!-- right finger: inner face at y = -q, mimics the left one -->
  <joint name="finger_right_joint" type="prismatic">
    <parent link="gripper_base_link"/>
    <child link="finger_right_link"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.05" velocity="0.1" effort="70"/>
    <mimic joint="finger_left_joint" multiplier="1" offset="0"/>
  </joint>
  <!-- finger: mirror of the left one -->
  <link name="finger_right_link">
    <collision>
      <origin xyz="0 -0.005 0.03" rpy="0 0 0"/>
      <geometry><box size="0.02 0.01 0.06"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.005 0.03" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.54167e-05" ixy="0" ixz="0" iyy="1.66667e-05" iyz="0" izz="2.08333e-06"/>
    </inertial>
  </link>
  <!-- D435-class camera on the +x side of the palm; camera_link x = tool z (forward), y = -tool y (left), z = tool x (up) -->
  <joint name="camera_joint" type="fixed">
    <parent link="tool0"/>
    <child link="camera_link"/>
    <origin xyz="0.04 0 0.0325" rpy="3.14159265358979 -1.5707963267949 0"/>
  </joint>
  <!-- camera body 90 x 25 x 25 mm, 72 g; origin at the front glass, body behind it (-x) -->
  <link name="camera_link">
    <collision>
      <origin xyz="-0.0125 0 0" rpy="0 0 0"/>
      <geometry><box size="0.025 0.09 0.025"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.0125 0 0" rpy="0 0 0"/>
      <mass value="0.072"/>
      <inertia ixx="5.235e-05" ixy="0" ixz="0" iyy="7.5e-06" iyz="0" izz="5.235e-05"/>
    </inertial>
  </link>
  <!-- ROS optical frame: x right, y down, z forward -->
  <joint name="camera_optical_joint" type="fixed">
    <parent link="camera_link"/>
    <child link="camera_optical"/>
    <origin xyz="0 0 0" rpy="-1.5707963267949 0 -1.5707963267949"/>
  </joint>
  <link name="camera_optical"/>
</robot>
