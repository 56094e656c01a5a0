//! The network description `config/canopen.toml`, shared by `arm_driver` and `joint_sim`:
//! which node drives which joint, encoder resolution and gear, limits, timing.
//!
//! Plain serde structs with defaults; unknown keys are errors. The processes parse the file
//! with `transport::config::parse_toml` (errors name the file, key and line) and call
//! [`NetworkConfig::validate`], which yields the [`Axis`] list the code uses.

use serde::Deserialize;

use crate::cob::is_valid_node;

/// A network description that parses but cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("key `{key}`: {message}")]
pub struct NetworkConfigError {
    /// Dotted key, e.g. `joint[2].node_id`.
    pub key: String,
    /// What is wrong and what was expected.
    pub message: String,
}

fn err(key: impl Into<String>, message: impl Into<String>) -> NetworkConfigError {
    NetworkConfigError {
        key: key.into(),
        message: message.into(),
    }
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkConfig {
    /// Bus-wide settings.
    #[serde(default)]
    pub network: NetworkSection,
    /// The arm's joint drives, in joint order (the robot model's).
    #[serde(default, rename = "joint")]
    pub joints: Vec<JointSpec>,
    /// The gripper drive (last in joint order), if any.
    #[serde(default)]
    pub gripper: Option<GripperSpec>,
    /// The PDOs every drive is configured with.
    #[serde(default)]
    pub pdo: crate::profile::PdoSection,
}

/// `[network]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkSection {
    /// Bit rate of the bus, bit/s, for the bus load check; 0 = no limit (vcan, virtual bus).
    pub bitrate_bps: u32,
    /// Heartbeat producer period of every drive (written to 0x1017 at bring-up), ms.
    pub heartbeat_period_ms: u16,
    /// Heartbeat consumer timeout of the driver, ms (CiA 301 practice: 1.5 to 2 periods).
    pub heartbeat_timeout_ms: u16,
    /// Time the driver waits for an SDO answer, ms.
    pub sdo_timeout_ms: u16,
    /// Quick stop option code written to 0x605A (6: ramp down, stay in Quick Stop Active).
    pub quick_stop_option: i16,
}

impl Default for NetworkSection {
    fn default() -> Self {
        Self {
            bitrate_bps: 1_000_000,
            heartbeat_period_ms: 50,
            heartbeat_timeout_ms: 100,
            sdo_timeout_ms: 100,
            quick_stop_option: 6,
        }
    }
}

/// `[[joint]]`: one revolute joint drive.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointSpec {
    /// Joint name (the robot model's).
    pub name: String,
    /// CANopen node id, 1..=127.
    pub node_id: u8,
    /// Encoder counts per motor revolution.
    pub encoder_counts_per_rev: u32,
    /// Gear ratio, motor revolutions per joint revolution.
    pub gear_ratio: f64,
    /// Lower position limit, rad.
    pub min_position_rad: f64,
    /// Upper position limit, rad.
    pub max_position_rad: f64,
    /// Velocity limit, rad/s.
    pub max_velocity_rad_s: f64,
    /// Acceleration limit, rad/s² (the simulated drive's; the driver checks trajectories).
    pub max_acceleration_rad_s2: f64,
    /// Rated torque, N·m (torque actual 0x6077 is per mille of it).
    #[serde(default = "defaults::rated")]
    pub rated_torque_nm: f64,
    /// Following error window, rad (0x6065).
    #[serde(default = "defaults::following_window_rad")]
    pub following_error_window_rad: f64,
    /// Following error time out, ms (0x6066).
    #[serde(default = "defaults::following_timeout_ms")]
    pub following_error_timeout_ms: u16,
    /// Quick stop deceleration, rad/s² (0x6085); default: `max_acceleration_rad_s2`.
    #[serde(default)]
    pub quick_stop_deceleration_rad_s2: Option<f64>,
    /// Position of the simulated joint at power-up, rad.
    #[serde(default)]
    pub initial_position_rad: f64,
}

/// `[gripper]`: the gripper's finger drive (prismatic, metres).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperSpec {
    /// Joint name.
    pub name: String,
    /// CANopen node id, 1..=127.
    pub node_id: u8,
    /// Encoder counts per metre of finger travel.
    pub counts_per_m: f64,
    /// Lower limit (closed), m.
    pub min_position_m: f64,
    /// Upper limit (open), m.
    pub max_position_m: f64,
    /// Velocity limit, m/s.
    pub max_velocity_m_s: f64,
    /// Acceleration limit, m/s².
    pub max_acceleration_m_s2: f64,
    /// Rated force, N (torque actual 0x6077 is per mille of it).
    #[serde(default = "defaults::rated")]
    pub rated_force_n: f64,
    /// Following error window, m.
    #[serde(default = "defaults::following_window_m")]
    pub following_error_window_m: f64,
    /// Following error time out, ms.
    #[serde(default = "defaults::following_timeout_ms")]
    pub following_error_timeout_ms: u16,
    /// Position of the simulated gripper at power-up, m.
    #[serde(default)]
    pub initial_position_m: f64,
}

mod defaults {
    pub fn rated() -> f64 {
        100.0
    }
    pub fn following_window_rad() -> f64 {
        0.05
    }
    pub fn following_window_m() -> f64 {
        0.005
    }
    pub fn following_timeout_ms() -> u16 {
        20
    }
}

/// Unit of an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AxisUnit {
    /// Radians (revolute joint).
    Radian,
    /// Metres (prismatic joint, the gripper).
    Metre,
}

/// One drive as the code uses it: SI limits and the counts conversion.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Joint name.
    pub name: String,
    /// Node id.
    pub node: u8,
    /// Unit of positions.
    pub unit: AxisUnit,
    /// Encoder counts per unit (rad or m) at the joint.
    pub counts_per_unit: f64,
    /// Lower limit, unit.
    pub min_position: f64,
    /// Upper limit, unit.
    pub max_position: f64,
    /// Velocity limit, unit/s.
    pub max_velocity: f64,
    /// Acceleration limit, unit/s².
    pub max_acceleration: f64,
    /// Rated torque (N·m) or force (N).
    pub rated_effort: f64,
    /// Following error window, unit.
    pub following_error_window: f64,
    /// Following error time out, ms.
    pub following_error_timeout_ms: u16,
    /// Quick stop deceleration, unit/s².
    pub quick_stop_deceleration: f64,
    /// Simulated position at power-up, unit.
    pub initial_position: f64,
}

impl Axis {
    /// Position in counts (rounded, saturating to the i32 range).
    pub fn to_counts(&self, position: f64) -> i32 {
        (position * self.counts_per_unit)
            .round()
            .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    }

    /// Counts to position.
    pub fn from_counts(&self, counts: i64) -> f64 {
        counts as f64 / self.counts_per_unit
    }
}

/// A validated network: the axes in joint order (gripper last), the bus settings, the
/// PDO plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    /// Bus-wide settings.
    pub settings: NetworkSection,
    /// The axes.
    pub axes: Vec<Axis>,
    /// The PDOs of every drive.
    pub plan: crate::profile::PdoPlan,
}

impl NetworkConfig {
    /// Checks the description and converts it into the [`Network`] the code uses.
    pub fn validate(&self, max_axes: usize) -> Result<Network, NetworkConfigError> {
        let n = &self.network;
        if n.heartbeat_period_ms == 0 {
            return Err(err(
                "network.heartbeat_period_ms",
                "expected a period above 0 ms (the driver watches every drive's heartbeat)",
            ));
        }
        if n.heartbeat_timeout_ms <= n.heartbeat_period_ms {
            return Err(err(
                "network.heartbeat_timeout_ms",
                format!(
                    "expected more than heartbeat_period_ms ({}), typically 1.5 times it",
                    n.heartbeat_period_ms
                ),
            ));
        }
        if n.sdo_timeout_ms == 0 {
            return Err(err("network.sdo_timeout_ms", "expected above 0 ms"));
        }
        let mut axes = Vec::new();
        for (i, j) in self.joints.iter().enumerate() {
            let k = |f: &str| format!("joint[{i}].{f}");
            if j.encoder_counts_per_rev == 0 {
                return Err(err(k("encoder_counts_per_rev"), "expected above 0"));
            }
            if !(j.gear_ratio.is_finite() && j.gear_ratio > 0.0) {
                return Err(err(k("gear_ratio"), "expected a positive ratio"));
            }
            axes.push(Axis {
                name: j.name.clone(),
                node: j.node_id,
                unit: AxisUnit::Radian,
                counts_per_unit: f64::from(j.encoder_counts_per_rev) * j.gear_ratio
                    / std::f64::consts::TAU,
                min_position: j.min_position_rad,
                max_position: j.max_position_rad,
                max_velocity: j.max_velocity_rad_s,
                max_acceleration: j.max_acceleration_rad_s2,
                rated_effort: j.rated_torque_nm,
                following_error_window: j.following_error_window_rad,
                following_error_timeout_ms: j.following_error_timeout_ms,
                quick_stop_deceleration: j
                    .quick_stop_deceleration_rad_s2
                    .unwrap_or(j.max_acceleration_rad_s2),
                initial_position: j.initial_position_rad,
            });
        }
        if let Some(g) = &self.gripper {
            if !(g.counts_per_m.is_finite() && g.counts_per_m > 0.0) {
                return Err(err("gripper.counts_per_m", "expected a positive number"));
            }
            axes.push(Axis {
                name: g.name.clone(),
                node: g.node_id,
                unit: AxisUnit::Metre,
                counts_per_unit: g.counts_per_m,
                min_position: g.min_position_m,
                max_position: g.max_position_m,
                max_velocity: g.max_velocity_m_s,
                max_acceleration: g.max_acceleration_m_s2,
                rated_effort: g.rated_force_n,
                following_error_window: g.following_error_window_m,
                following_error_timeout_ms: g.following_error_timeout_ms,
                quick_stop_deceleration: g.max_acceleration_m_s2,
                initial_position: g.initial_position_m,
            });
        }
        if axes.is_empty() {
            return Err(err(
                "joint",
                "expected at least one [[joint]] or a [gripper]",
            ));
        }
        if axes.len() > max_axes {
            return Err(err(
                "joint",
                format!("expected at most {max_axes} drives, found {}", axes.len()),
            ));
        }
        for (i, a) in axes.iter().enumerate() {
            let key = |f: &str| {
                if a.unit == AxisUnit::Metre {
                    format!("gripper.{f}")
                } else {
                    format!("joint[{i}].{f}")
                }
            };
            if a.name.is_empty() || a.name.len() > 32 {
                return Err(err(key("name"), "expected 1 to 32 bytes"));
            }
            if !is_valid_node(a.node) {
                return Err(err(
                    key("node_id"),
                    format!("expected a node id 1..=127, found {}", a.node),
                ));
            }
            if let Some(other) = axes[..i].iter().find(|b| b.node == a.node) {
                return Err(err(
                    key("node_id"),
                    format!("node {} is already used by {}", a.node, other.name),
                ));
            }
            if let Some(other) = axes[..i].iter().find(|b| b.name == a.name) {
                return Err(err(key("name"), format!("{} is used twice", other.name)));
            }
            let u = if a.unit == AxisUnit::Metre {
                "m"
            } else {
                "rad"
            };
            if !(a.min_position.is_finite()
                && a.max_position.is_finite()
                && a.min_position < a.max_position)
            {
                return Err(err(
                    key(&format!("max_position_{u}")),
                    "expected finite limits with min below max",
                ));
            }
            let positive = [
                (a.max_velocity, "max_velocity"),
                (a.max_acceleration, "max_acceleration"),
                (a.rated_effort, "rated effort"),
                (a.following_error_window, "following_error_window"),
                (a.quick_stop_deceleration, "quick_stop_deceleration"),
            ];
            for (v, name) in positive {
                if !(v.is_finite() && v > 0.0) {
                    return Err(err(
                        key(name),
                        format!("expected a positive value, found {v}"),
                    ));
                }
            }
            if !(a.min_position..=a.max_position).contains(&a.initial_position) {
                return Err(err(
                    key(&format!("initial_position_{u}")),
                    "expected a position within the limits",
                ));
            }
            let extreme = a.max_position.abs().max(a.min_position.abs()) * a.counts_per_unit;
            if extreme >= f64::from(i32::MAX) {
                return Err(err(
                    key("counts"),
                    "the position limits exceed the 32-bit range of 0x607A/0x6064 in counts",
                ));
            }
        }
        Ok(Network {
            settings: n.clone(),
            axes,
            plan: self.pdo.validate()?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OK: &str = r#"
        [network]
        heartbeat_period_ms = 20
        heartbeat_timeout_ms = 30
        [[joint]]
        name = "a"
        node_id = 1
        encoder_counts_per_rev = 65536
        gear_ratio = 100.0
        min_position_rad = -3.0
        max_position_rad = 3.0
        max_velocity_rad_s = 1.5
        max_acceleration_rad_s2 = 5.0
        [gripper]
        name = "g"
        node_id = 7
        counts_per_m = 1000000.0
        min_position_m = 0.0
        max_position_m = 0.05
        max_velocity_m_s = 0.1
        max_acceleration_m_s2 = 0.5
    "#;

    fn check(text: &str, key: &str) {
        let c: NetworkConfig = toml::from_str(text).unwrap();
        let e = c.validate(8).unwrap_err();
        assert_eq!(e.key, key, "{e}");
    }

    #[test]
    fn valid_network_converts_units() {
        let c: NetworkConfig = toml::from_str(OK).unwrap();
        let n = c.validate(8).unwrap();
        assert_eq!(n.axes.len(), 2);
        let a = &n.axes[0];
        assert!((a.counts_per_unit - 65536.0 * 100.0 / std::f64::consts::TAU).abs() < 1e-6);
        assert_eq!(a.to_counts(1.0), 1_043_038);
        assert!((a.from_counts(1_043_038) - 1.0).abs() < 1e-6);
        assert_eq!(n.axes[1].unit, AxisUnit::Metre);
        assert_eq!(n.axes[1].to_counts(0.01), 10_000);
        assert_eq!(n.settings.sdo_timeout_ms, 100, "default");
    }

    #[test]
    fn semantic_errors_name_the_key() {
        check(&OK.replace("node_id = 7", "node_id = 1"), "gripper.node_id");
        check(
            &OK.replace("node_id = 1", "node_id = 0"),
            "joint[0].node_id",
        );
        check(
            &OK.replace("heartbeat_timeout_ms = 30", "heartbeat_timeout_ms = 20"),
            "network.heartbeat_timeout_ms",
        );
        check(
            &OK.replace("gear_ratio = 100.0", "gear_ratio = -1.0"),
            "joint[0].gear_ratio",
        );
        check(
            &OK.replace("max_position_rad = 3.0", "max_position_rad = -4.0"),
            "joint[0].max_position_rad",
        );
        check(
            &OK.replace("max_velocity_rad_s = 1.5", "max_velocity_rad_s = 0.0"),
            "joint[0].max_velocity",
        );
        check(
            &OK.replace("max_position_rad = 3.0", "max_position_rad = 3000.0"),
            "joint[0].counts",
        );
        let unknown = OK.replace("gear_ratio", "gear");
        assert!(toml::from_str::<NetworkConfig>(&unknown).is_err());
    }
}
