//! Small hand-written URDFs for the unit tests.

use std::path::Path;

use crate::Robot;

/// Planar arm in the xy plane: `base -j1(z)-> link1 -j2(z, at x = L1)-> link2 -fixed(x = L2)->
/// tip`, L1 = 0.5 m, L2 = 0.3 m.
pub const PLANAR_2R: &str = r#"<robot name="planar2r">
  <link name="base"/>
  <link name="link1"/>
  <link name="link2"/>
  <link name="tip"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="link1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="link1"/><child link="link2"/><origin xyz="0.5 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="5" velocity="2"/>
  </joint>
  <joint name="tip_fixed" type="fixed">
    <parent link="link2"/><child link="tip"/><origin xyz="0.3 0 0"/>
  </joint>
</robot>"#;

/// A spatial 6-DOF arm with offsets, tilted origins, one non-unit axis and a prismatic joint
/// in the middle, plus a fixed tool link.
pub const SPATIAL_6: &str = r#"<robot name="spatial6">
  <link name="base"/>
  <link name="l1"><inertial><mass value="2"/><origin xyz="0 0 0.1"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="l2"><inertial><mass value="1.5"/><origin xyz="0.2 0 0"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="l3"/>
  <link name="l4"/>
  <link name="l5"/>
  <link name="l6"/>
  <link name="tool"/>
  <joint name="a1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.2" rpy="0 0 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-3.1" upper="3.1" effort="50" velocity="2"/></joint>
  <joint name="a2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.05 0 0.1" rpy="1.5707963 0 0"/><axis xyz="0 0 2"/>
    <limit lower="-2" upper="2" effort="50" velocity="2"/></joint>
  <joint name="a3" type="prismatic"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.4 0 0" rpy="0 0.2 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.1" upper="0.2" effort="100" velocity="0.5"/></joint>
  <joint name="a4" type="revolute"><parent link="l3"/><child link="l4"/>
    <origin xyz="0.1 0.02 0" rpy="0 1.5707963 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="3"/></joint>
  <joint name="a5" type="continuous"><parent link="l4"/><child link="l5"/>
    <origin xyz="0 0 0.15" rpy="-1.5707963 0 0"/><axis xyz="0 1 1"/>
    <limit effort="10" velocity="3"/></joint>
  <joint name="a6" type="revolute"><parent link="l5"/><child link="l6"/>
    <origin xyz="0 0.08 0.05" rpy="0.1 0.2 0.3"/><axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="5" velocity="3"/></joint>
  <joint name="tool_fixed" type="fixed"><parent link="l6"/><child link="tool"/>
    <origin xyz="0.05 0.01 0.1" rpy="0.3 0 0"/></joint>
</robot>"#;

/// A UR-like 6R arm (all revolute, 0.9 m reach) for IK tests.
pub const ARM_6R: &str = r#"<robot name="arm6r">
  <link name="base"/><link name="s"/><link name="u"/><link name="f"/>
  <link name="w1"/><link name="w2"/><link name="w3"/><link name="tcp"/>
  <joint name="q1" type="revolute"><parent link="base"/><child link="s"/>
    <origin xyz="0 0 0.09"/><axis xyz="0 0 1"/><limit lower="-3.14" upper="3.14" effort="1" velocity="1"/></joint>
  <joint name="q2" type="revolute"><parent link="s"/><child link="u"/>
    <origin xyz="0 0.13 0" rpy="0 1.5707963 0"/><axis xyz="0 1 0"/><limit lower="-3.14" upper="3.14" effort="1" velocity="1"/></joint>
  <joint name="q3" type="revolute"><parent link="u"/><child link="f"/>
    <origin xyz="0 -0.12 0.42"/><axis xyz="0 1 0"/><limit lower="-3.14" upper="3.14" effort="1" velocity="1"/></joint>
  <joint name="q4" type="revolute"><parent link="f"/><child link="w1"/>
    <origin xyz="0 0 0.39" rpy="0 1.5707963 0"/><axis xyz="0 1 0"/><limit lower="-3.14" upper="3.14" effort="1" velocity="1"/></joint>
  <joint name="q5" type="revolute"><parent link="w1"/><child link="w2"/>
    <origin xyz="0 0.1 0"/><axis xyz="0 0 1"/><limit lower="-3.14" upper="3.14" effort="1" velocity="1"/></joint>
  <joint name="q6" type="revolute"><parent link="w2"/><child link="w3"/>
    <origin xyz="0 0 0.09"/><axis xyz="0 1 0"/><limit lower="-3.14" upper="3.14" effort="1" velocity="1"/></joint>
  <joint name="tcp_fixed" type="fixed"><parent link="w3"/><child link="tcp"/>
    <origin xyz="0 0.08 0" rpy="-1.5707963 0 0"/></joint>
</robot>"#;

/// Loads one of the strings above.
pub fn load(xml: &str) -> Robot {
    Robot::from_urdf_str(xml, Path::new("/nonexistent"), &[]).expect("test URDF loads")
}
