//! CAN bus access for rescue-grasp: the [`CanBus`] trait and its two implementations.
//!
//! - [`SocketCanBus`]: Linux SocketCAN through the `socketcan` crate (`can0`, `vcan0`, ...),
//!   with error frames enabled, bus-off reporting, and reopening after the interface went
//!   down and came back;
//! - [`VirtualBus`]: a userspace bus for machines without CAN: every participant publishes
//!   and subscribes one iceoryx2 publish-subscribe service per interface name, carrying
//!   batches of frames ([`CanFrameLog`]), and ignores its own batches. The same protocol
//!   code runs on it unchanged.
//!
//! Both deliver [`Event`]s: data frames, error frames, link changes. The protocol layer
//! (`canopen`) never sees which bus it runs on.
#![warn(missing_docs)]

use std::time::Duration;

use canopen::{CanFrame, ErrorFrame};
use serde::Deserialize;

mod frame_log;
mod loop_watch;
mod socketcan_bus;
mod virtual_bus;

pub use frame_log::{
    CanFrameLog, LoggedFrame, LoggedFrameExt, MAX_LOGGED_FRAMES, flags as log_flags,
};
pub use loop_watch::LoopWatch;
pub use socketcan_bus::SocketCanBus;
pub use virtual_bus::{VirtualBus, set_virtual_link, virtual_link_marker};

/// Whether the interface carries frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkState {
    /// Up: frames flow.
    Up,
    /// Down (administratively, missing, or no carrier): nothing can be sent.
    Down,
}

/// Something the bus delivered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// A data or remote frame from another participant.
    Frame {
        /// The frame.
        frame: CanFrame,
        /// Reception time, ns since the UNIX epoch (`CLOCK_REALTIME`).
        stamp_ns: u64,
    },
    /// An error frame (controller state, bus off, protocol errors).
    Error {
        /// The error report.
        error: ErrorFrame,
        /// Reception time, ns since the UNIX epoch.
        stamp_ns: u64,
    },
    /// The link changed state (after `Up`, the bus has been reopened).
    Link(LinkState),
}

/// A bus operation that failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The link is down: nothing was sent. Wait for [`Event::Link`]`(Up)`.
    #[error("CAN interface {0} is down")]
    Down(String),
    /// The kernel has no SocketCAN (`EAFNOSUPPORT`): use the virtual bus or a CAN kernel.
    #[error("this kernel has no SocketCAN support (opening {0}): {1}")]
    Unsupported(String, std::io::Error),
    /// An I/O error of the interface.
    #[error("CAN interface {interface}: {operation}: {source}")]
    Io {
        /// Interface name.
        interface: String,
        /// What was being done.
        operation: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The virtual bus's iceoryx2 service failed.
    #[error("virtual CAN bus {interface}: {message}")]
    Virtual {
        /// Interface name.
        interface: String,
        /// What failed.
        message: String,
    },
}

/// Counters of a bus.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusStats {
    /// Data frames sent.
    pub tx_frames: u64,
    /// Data frames received.
    pub rx_frames: u64,
    /// Error frames received.
    pub rx_error_frames: u64,
    /// Frames not sent (link down, transmit queue full).
    pub tx_dropped: u64,
    /// Frames lost on reception: SocketCAN, frames the kernel dropped for a full receive
    /// buffer; virtual bus, batches overwritten in the receive buffer.
    pub rx_lost: u64,
    /// Times the link went down.
    pub link_downs: u64,
    /// Times the bus was reopened after the link came back.
    pub reopens: u64,
}

/// A CAN bus as the processes use it.
///
/// One participant per value; not thread-safe (a process drives its bus from its loop).
pub trait CanBus {
    /// The interface name (`can0`, `vcan0`, ...).
    fn interface(&self) -> &str;

    /// Sends a data frame. May queue: every queued frame is on the bus when
    /// [`CanBus::flush`] or [`CanBus::recv`] returns. Fails with [`BusError::Down`] while
    /// the link is down (the frame is dropped, as a real controller would).
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError>;

    /// Puts every queued frame on the bus.
    fn flush(&mut self) -> Result<(), BusError>;

    /// Flushes, then waits at most `timeout` for the next event. `Ok(None)`: nothing came.
    /// While the link is down this watches the interface and reports
    /// [`Event::Link`]`(Up)` once it is back and reopened.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Event>, BusError>;

    /// The link state as last seen.
    fn link(&self) -> LinkState;

    /// Counters.
    fn stats(&self) -> BusStats;
}

impl<B: CanBus + ?Sized> CanBus for Box<B> {
    fn interface(&self) -> &str {
        (**self).interface()
    }
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        (**self).send(frame)
    }
    fn flush(&mut self) -> Result<(), BusError> {
        (**self).flush()
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Event>, BusError> {
        (**self).recv(timeout)
    }
    fn link(&self) -> LinkState {
        (**self).link()
    }
    fn stats(&self) -> BusStats {
        (**self).stats()
    }
}

/// Which bus implementation a process uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BusKind {
    /// The userspace virtual bus over iceoryx2 (machines without CAN).
    #[default]
    Virtual,
    /// Linux SocketCAN.
    Socketcan,
}

impl std::str::FromStr for BusKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "virtual" => Ok(BusKind::Virtual),
            "socketcan" => Ok(BusKind::Socketcan),
            _ => Err(format!("expected `virtual` or `socketcan`, found {s:?}")),
        }
    }
}

/// `[can]` of a process config: which bus, which interface.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusConfig {
    /// `"virtual"` or `"socketcan"`.
    pub bus: BusKind,
    /// Interface name: `can0`, `vcan0`, ... (the virtual bus uses it as its service name).
    pub interface: String,
    /// How often a down link is checked for coming back, ms.
    pub link_poll_ms: u32,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            bus: BusKind::Virtual,
            interface: "vcan0".into(),
            link_poll_ms: 50,
        }
    }
}

impl BusConfig {
    /// Checks the interface name (Linux: 1 to 15 bytes, no `/` or whitespace).
    pub fn validate(&self) -> Result<(), String> {
        let i = &self.interface;
        if i.is_empty() || i.len() > 15 || i.contains('/') || i.chars().any(char::is_whitespace) {
            return Err(format!(
                "key `can.interface`: expected an interface name of 1 to 15 bytes without '/' or spaces, found {i:?}"
            ));
        }
        if self.link_poll_ms == 0 {
            return Err("key `can.link_poll_ms`: expected above 0".into());
        }
        Ok(())
    }
}

/// The current time for frame stamps: ns since the UNIX epoch.
pub(crate) fn now_ns() -> u64 {
    shared_types::now_ns()
}

/// Opens the bus `config` names: SocketCAN, or the virtual bus of the pipeline whose
/// services start with `service_prefix`, on the process's iceoryx2 `node`.
pub fn open_bus(
    config: &BusConfig,
    node: &iceoryx2::node::Node<transport::IoxService>,
    service_prefix: &str,
) -> Result<Box<dyn CanBus>, BusError> {
    let poll = Duration::from_millis(config.link_poll_ms.into());
    Ok(match config.bus {
        BusKind::Socketcan => Box::new(SocketCanBus::open(&config.interface, poll)?),
        BusKind::Virtual => Box::new(VirtualBus::open(
            node,
            service_prefix,
            &config.interface,
            poll,
        )?),
    })
}

/// How much of a process's memory [`lock_memory`] pinned in RAM.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MemoryLock {
    /// Every page mapped now and later (`MCL_CURRENT | MCL_FUTURE`): no page fault in the
    /// cycle, ever. Needs `CAP_IPC_LOCK` or an unlimited `RLIMIT_MEMLOCK`.
    All,
    /// The pages mapped now (`MCL_CURRENT`), within a finite `RLIMIT_MEMLOCK`: the code and
    /// the buffers allocated during set-up stay resident; later allocations may still fault.
    Current,
}

/// Pins the process's memory in RAM, as a cyclic real-time process should once its set-up is
/// done: the first run of a code path then does not wait for its page to be read from the
/// binary's file system (on a network or 9p file system, milliseconds), and nothing it uses
/// is swapped out. `MCL_FUTURE` is only asked for when the lock limit cannot make later
/// allocations fail (unlimited `RLIMIT_MEMLOCK` or root); otherwise only the current pages.
pub fn lock_memory() -> std::io::Result<MemoryLock> {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: plain system calls with a valid out-parameter.
    let unlimited = unsafe {
        libc::geteuid() == 0
            || (libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut limit) == 0
                && limit.rlim_cur == libc::RLIM_INFINITY)
    };
    let (flags, mode) = if unlimited {
        (libc::MCL_CURRENT | libc::MCL_FUTURE, MemoryLock::All)
    } else {
        (libc::MCL_CURRENT, MemoryLock::Current)
    };
    // SAFETY: plain system call; locking pages changes no memory contents.
    if unsafe { libc::mlockall(flags) } == 0 {
        Ok(mode)
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Warns about frames a bus lost on reception as their count grows: fed the bus's
/// [`BusStats::rx_lost`] at each health report, it logs how many were lost since the last
/// warning (a lost frame otherwise looks like a drive that did not answer).
#[derive(Debug, Default)]
pub struct LossLog {
    reported: u64,
}

impl LossLog {
    /// Takes the bus's total `rx_lost`; warns when it grew.
    pub fn update(&mut self, rx_lost: u64) {
        if rx_lost > self.reported {
            tracing::warn!(
                "CAN: {} frame(s) lost on reception ({rx_lost} in all): the receive buffer \
                 overflowed before the loop read it",
                rx_lost - self.reported
            );
            self.reported = rx_lost;
        }
    }
}

/// [`lock_memory`] when `enabled` (the processes' `lock_memory` key), with the outcome logged:
/// a process that cannot lock its memory still runs, with a warning that says why.
pub fn lock_memory_if(enabled: bool) {
    if !enabled {
        return;
    }
    match lock_memory() {
        Ok(MemoryLock::All) => tracing::info!("memory locked (current and future pages)"),
        Ok(MemoryLock::Current) => tracing::info!(
            "memory locked (pages mapped now; RLIMIT_MEMLOCK is finite, so not future ones)"
        ),
        Err(e) => tracing::warn!(
            "cannot lock memory: {e}; page faults may delay cycles (raise RLIMIT_MEMLOCK, \
             e.g. LimitMEMLOCK=infinity, or set lock_memory = false)"
        ),
    }
}

/// Runs the calling process's thread with `SCHED_FIFO` at `priority` (1..=99), as a cyclic
/// CAN master or simulator should; 0 does nothing. Fails without `CAP_SYS_NICE`.
pub fn set_realtime_priority(priority: u8) -> std::io::Result<()> {
    if priority == 0 {
        return Ok(());
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority.min(99)),
    };
    // SAFETY: plain system call on the calling thread with a valid parameter struct.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}
