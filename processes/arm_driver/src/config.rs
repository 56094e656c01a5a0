//! `config/arm_driver.toml`: the typed config of the arm driver.
//!
//! Plain serde structs with defaults; unknown keys are errors. The process parses the file
//! with `transport::config::parse_toml` (errors name the file, key and line), then the
//! network file it names (`config/canopen.toml`), then calls [`DriverConfig::validate`].

use std::path::PathBuf;
use std::time::Duration;

use canbus::BusConfig;
use serde::Deserialize;

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverConfig {
    /// The CAN network description, relative to this file's folder.
    #[serde(default = "default_network")]
    pub network: PathBuf,
    /// SYNC rate, Hz (250..=1000): the setpoint and joint state rate.
    #[serde(default = "default_rate")]
    pub sync_rate_hz: f64,
    /// Which bus and interface.
    #[serde(default)]
    pub can: BusConfig,
    /// Trajectory limits.
    #[serde(default)]
    pub limits: LimitsSection,
    /// Bring-up of the drives.
    #[serde(default)]
    pub bring_up: BringUpSection,
    /// Topic key of the raw CAN recording channel (`CanFrameLog`); empty: not published.
    #[serde(default = "default_can_topic")]
    pub can_log_topic: String,
    /// Time the drives get to stop after SIGTERM before the driver exits, ms.
    #[serde(default = "default_shutdown")]
    pub shutdown_timeout_ms: u32,
    /// `SCHED_FIFO` priority of the process (1..=99); 0: normal scheduling. Needs
    /// `CAP_SYS_NICE` (root); without it the driver warns and runs normally.
    #[serde(default)]
    pub realtime_priority: u8,
    /// Pin the process's memory in RAM (`mlockall`) once set up, so that no page fault
    /// (code read from disk on its first use, swapping) delays a cycle. Without the right
    /// (`CAP_IPC_LOCK`, `RLIMIT_MEMLOCK`) the driver locks what the limit allows, or warns.
    #[serde(default = "default_true")]
    pub lock_memory: bool,
}

fn default_true() -> bool {
    true
}

fn default_network() -> PathBuf {
    PathBuf::from("canopen.toml")
}
fn default_rate() -> f64 {
    250.0
}
fn default_can_topic() -> String {
    "can_frames".into()
}
fn default_shutdown() -> u32 {
    500
}

/// What happens to a trajectory that violates a limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Violation {
    /// Refuse the whole trajectory; the arm keeps holding (the default).
    #[default]
    Reject,
    /// Accept a trajectory that is too fast: it is stretched uniformly in time until it
    /// respects the velocity and acceleration limits (same path, slower). Position limits
    /// and the start deviation are never clamped: such a trajectory is still refused.
    Clamp,
}

/// `[limits]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsSection {
    /// Reject or clamp a violating trajectory.
    pub on_violation: Violation,
    /// Largest distance between a trajectory's first point and the present setpoint, rad
    /// (m for the gripper); farther is a violation.
    pub max_start_deviation: f64,
    /// Headroom on the acceleration limit of the drives for the trajectory check (1.0: the
    /// limit itself).
    pub acceleration_margin: f64,
    /// A trajectory planned to start further than this in the future is refused, s.
    pub max_start_delay_s: f64,
}

impl Default for LimitsSection {
    fn default() -> Self {
        Self {
            on_violation: Violation::Reject,
            max_start_deviation: 0.01,
            acceleration_margin: 1.0,
            max_start_delay_s: 10.0,
        }
    }
}

/// `[bring_up]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BringUpSection {
    /// After a failed SDO transfer, the node's configuration starts again this much later, ms.
    pub retry_ms: u32,
    /// A node that is not Operation Enabled this long after its bring-up started is
    /// reported as a fault in the health (the bring-up goes on), ms.
    pub timeout_ms: u32,
}

impl Default for BringUpSection {
    fn default() -> Self {
        Self {
            retry_ms: 500,
            timeout_ms: 3000,
        }
    }
}

impl DriverConfig {
    /// Checks the values.
    pub fn validate(&self) -> Result<(), String> {
        self.can.validate()?;
        if !(250.0..=1000.0).contains(&self.sync_rate_hz) {
            return Err(format!(
                "key `sync_rate_hz`: expected 250 to 1000 Hz, found {}",
                self.sync_rate_hz
            ));
        }
        let l = &self.limits;
        if !(l.max_start_deviation.is_finite() && l.max_start_deviation > 0.0) {
            return Err("key `limits.max_start_deviation`: expected a positive value".into());
        }
        if !(l.acceleration_margin.is_finite() && l.acceleration_margin >= 1.0) {
            return Err("key `limits.acceleration_margin`: expected 1.0 or more".into());
        }
        if !(l.max_start_delay_s.is_finite() && l.max_start_delay_s >= 0.0) {
            return Err("key `limits.max_start_delay_s`: expected 0 or more".into());
        }
        if self.realtime_priority > 99 {
            return Err("key `realtime_priority`: expected 0..=99".into());
        }
        if self.bring_up.retry_ms == 0 {
            return Err("key `bring_up.retry_ms`: expected above 0".into());
        }
        Ok(())
    }

    /// The SYNC period.
    pub fn sync_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.sync_rate_hz)
    }
}
