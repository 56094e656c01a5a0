use crate::{Header, impl_message};
use iceoryx2::prelude::ZeroCopySend;

/// A diagnostic sample of the probe publisher (`supervisor`'s `rg-probe` binary), used by the
/// transport and supervisor tests and benchmarks, and by the default pipeline until the real
/// processes exist.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/ProbeSample/v1")]
pub struct ProbeSample {
    /// Common header; `stamp_ns` is the send time.
    pub header: Header,
    /// OS process id of the sender: a new value after a restart.
    pub pid: u32,
    /// Number of times the sender's process has been started by the supervisor (from the
    /// `RG_START_COUNT` environment variable), 1 for the first start.
    pub start_count: u32,
    /// `CLOCK_MONOTONIC` of the sender at send time, nanoseconds (for latency measurements on
    /// one machine).
    pub monotonic_ns: u64,
}

impl_message!(ProbeSample, "rescue_grasp/ProbeSample/v1");
