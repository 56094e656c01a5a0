use crate::{Header, Name, Text, UnknownEnumValue, impl_message};
use iceoryx2::prelude::ZeroCopySend;

/// Life-cycle state a process reports about itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum HealthState {
    /// Setting up ports and resources.
    Starting = 1,
    /// Working normally.
    Running = 2,
    /// Working with reduced function (see `detail`).
    Degraded = 3,
    /// Cannot do its job (see `detail`); it keeps reporting so that the fault is visible.
    Faulted = 4,
    /// Shutting down on request.
    Stopping = 5,
}

impl TryFrom<u32> for HealthState {
    type Error = UnknownEnumValue;
    fn try_from(value: u32) -> Result<Self, Self::Error> {
        Ok(match value {
            1 => Self::Starting,
            2 => Self::Running,
            3 => Self::Degraded,
            4 => Self::Faulted,
            5 => Self::Stopping,
            _ => {
                return Err(UnknownEnumValue {
                    field: "ProcessHealth.state",
                    value,
                });
            }
        })
    }
}

/// A process's heartbeat and health, published on `health/<process name>` from the process's
/// main loop at the heartbeat period; the supervisor treats a missing heartbeat as a hang.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/ProcessHealth/v1")]
pub struct ProcessHealth {
    /// Common header; `stamp_ns` is when the heartbeat was sent; `frame_id` empty.
    pub header: Header,
    /// The process's name in the pipeline config.
    pub name: Name,
    /// OS process id.
    pub pid: u32,
    /// A [`HealthState`] as `u32`; see [`ProcessHealth::state`].
    pub state: u32,
    /// Time since the process started, nanoseconds.
    pub uptime_ns: u64,
    /// Main-loop iterations so far.
    pub loop_count: u64,
    /// Errors the process handled and continued after, cumulative.
    pub error_count: u64,
    /// Samples the process's subscribers found missing (sequence gaps), cumulative.
    pub dropped_samples: u64,
    /// Human-readable detail of the state, e.g. the last fault.
    pub detail: Text,
}

impl_message!(ProcessHealth, "rescue_grasp/ProcessHealth/v1");

impl ProcessHealth {
    /// The decoded state.
    pub fn state(&self) -> Result<HealthState, UnknownEnumValue> {
        HealthState::try_from(self.state)
    }
}
