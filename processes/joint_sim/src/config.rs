//! `config/joint_sim.toml`: the typed config of the joint simulator.
//!
//! Plain serde structs with defaults; unknown keys are errors. The process parses the file
//! with `transport::config::parse_toml` (errors name the file, key and line), then the
//! network file it names, then calls [`SimConfig::validate`].

use std::path::PathBuf;

use canbus::BusConfig;
use serde::Deserialize;

use crate::control::FaultCommand;

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// The CAN network description, relative to this file's folder.
    #[serde(default = "default_network")]
    pub network: PathBuf,
    /// Which bus and interface.
    #[serde(default)]
    pub can: BusConfig,
    /// The drive model.
    #[serde(default)]
    pub sim: SimSection,
    /// Unix datagram socket for runtime fault injection (see the crate docs); none: off.
    #[serde(default)]
    pub control_socket: Option<PathBuf>,
    /// Faults injected at fixed times after start.
    #[serde(default, rename = "fault")]
    pub faults: Vec<ScheduledFault>,
    /// `SCHED_FIFO` priority of the process (1..=99); 0: normal scheduling. Needs
    /// `CAP_SYS_NICE` (root); without it the simulator warns and runs normally.
    #[serde(default)]
    pub realtime_priority: u8,
    /// Pin the process's memory in RAM (`mlockall`) once set up, so that no page fault
    /// (code read from disk on its first use, swapping) delays a cycle. Without the right
    /// (`CAP_IPC_LOCK`, `RLIMIT_MEMLOCK`) the simulator locks what the limit allows, or warns.
    #[serde(default = "default_true")]
    pub lock_memory: bool,
}

fn default_true() -> bool {
    true
}

fn default_network() -> PathBuf {
    PathBuf::from("canopen.toml")
}

/// Position tracking model of the simulated drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Model {
    /// Velocity follows the tracking error (time constant `1 / (2π bandwidth)`), then the
    /// acceleration and velocity limits.
    FirstOrder,
    /// Critically damped second-order tracking (natural frequency `2π bandwidth`) with
    /// velocity feed-forward, then the acceleration and velocity limits.
    #[default]
    SecondOrder,
}

/// `[sim]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSection {
    /// Tracking model.
    pub model: Model,
    /// Tracking bandwidth, Hz.
    pub bandwidth_hz: f64,
    /// Longest integration step, µs.
    pub physics_step_us: u32,
    /// Time from power-up (or NMT reset) to the boot-up message, ms.
    pub boot_delay_ms: u32,
    /// An enabled drive that receives no RPDO for this long quick-stops and sends EMCY
    /// 0x8250 (CiA 402 abort connection), ms; 0: never.
    pub rpdo_timeout_ms: u32,
    /// Duration of the fault reaction (Fault Reaction Active → Fault), ms.
    pub fault_reaction_ms: u32,
}

impl Default for SimSection {
    fn default() -> Self {
        Self {
            model: Model::SecondOrder,
            bandwidth_hz: 12.0,
            physics_step_us: 500,
            boot_delay_ms: 50,
            rpdo_timeout_ms: 100,
            fault_reaction_ms: 5,
        }
    }
}

/// `[[fault]]`: a fault injected `at_ms` after start, e.g.
/// `{ at_ms = 2000, command = "drop-heartbeat 3" }` (commands as on the control socket).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduledFault {
    /// Time after start, ms.
    pub at_ms: u64,
    /// The command.
    pub command: String,
}

impl SimConfig {
    /// Checks the values; returns the scheduled faults parsed.
    pub fn validate(&self) -> Result<Vec<(u64, FaultCommand)>, String> {
        self.can.validate()?;
        if self.realtime_priority > 99 {
            return Err("key `realtime_priority`: expected 0..=99".into());
        }
        let s = &self.sim;
        if !(s.bandwidth_hz.is_finite() && s.bandwidth_hz > 0.0) {
            return Err("key `sim.bandwidth_hz`: expected a positive frequency".into());
        }
        if s.physics_step_us == 0 || s.physics_step_us > 10_000 {
            return Err("key `sim.physics_step_us`: expected 1..=10000".into());
        }
        self.faults
            .iter()
            .enumerate()
            .map(|(i, f)| {
                FaultCommand::parse(&f.command)
                    .map(|c| (f.at_ms, c))
                    .map_err(|e| format!("key `fault[{i}].command`: {e}"))
            })
            .collect()
    }
}
