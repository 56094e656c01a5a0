//! The userspace virtual CAN bus: one iceoryx2 publish-subscribe service per interface name,
//! `<service_prefix>/can/<interface>`, carrying [`CanFrameLog`] batches.
//!
//! Every participant has a publisher and a subscriber on the service; it skips the batches
//! that carry its own `source_id`, so, as on a CAN bus, a participant does not receive its
//! own frames. Frames a participant sends are collected and published as one batch when it
//! flushes (at the latest on its next [`CanBus::recv`]), which keeps the notification rate
//! at one per loop iteration instead of one per frame. Every publish notifies the event
//! service, so a participant blocked in `recv` wakes at once.
//!
//! Why iceoryx2 and not a Unix datagram socket hub: the pipeline already runs on iceoryx2
//! (no extra hub process to start and supervise), a subscriber buffers 256 batches (a
//! datagram socket queues only `net.unix.max_dgram_qlen` = 10 datagrams by default, which a
//! busy 2-core machine overruns at 1 kHz), the supervisor's clean-up of a dead process's
//! iceoryx2 resources covers the bus too, and the same batch type is what the recorder
//! stores. A slow participant loses the oldest batches (overwrite), as a CAN controller
//! that is not read loses frames; losses are counted in [`BusStats::rx_lost`] (batches).
//!
//! Link state: the file [`virtual_link_marker`] existing means the interface is down
//! ([`set_virtual_link`] is the virtual `ip link set <if> down|up`); participants check it
//! every `link_poll`, drop frames while down, and report [`Event::Link`] changes.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use canopen::{CanFrame, ErrorFrame};
use iceoryx2_bb_posix::file_descriptor::FileDescriptorBased;
use nix::poll::{PollFd, PollFlags, ppoll};
use nix::sys::time::TimeSpec;
use shared_types::FrameId;
use transport::config::{Overflow, TopicConfig};
use transport::{Input, IoxService, Publisher, Subscriber};

use crate::frame_log::{CanFrameLog, LoggedFrame, LoggedFrameExt, MAX_LOGGED_FRAMES, flags};
use crate::{BusError, BusStats, CanBus, Event, LinkState, now_ns};

/// The marker file whose existence means the virtual interface `iface` is down.
pub fn virtual_link_marker(service_prefix: &str, iface: &str) -> PathBuf {
    let clean = |s: &str| -> String {
        s.chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect()
    };
    std::env::temp_dir()
        .join("rescue-grasp-vcan")
        .join(clean(service_prefix))
        .join(format!("{}.down", clean(iface)))
}

/// Sets the virtual interface `iface` of the pipeline with `service_prefix` down or up.
pub fn set_virtual_link(service_prefix: &str, iface: &str, up: bool) -> std::io::Result<()> {
    let marker = virtual_link_marker(service_prefix, iface);
    if up {
        match std::fs::remove_file(&marker) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    } else {
        if let Some(dir) = marker.parent() {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(&marker, b"down\n")
    }
}

/// QoS of the bus service (every participant must open it alike).
fn topic_config() -> TopicConfig {
    TopicConfig {
        history: 0,
        subscriber_buffer: 256,
        max_publishers: 8,
        max_subscribers: 8,
        max_nodes: 16,
        overflow: Overflow::OverwriteOldest,
        ..TopicConfig::with_type(<CanFrameLog as shared_types::Message>::TYPE_NAME)
    }
}

/// A participant of a virtual CAN bus.
pub struct VirtualBus {
    iface: String,
    source_id: u64,
    publisher: Publisher<CanFrameLog>,
    subscriber: Subscriber<CanFrameLog>,
    outbox: Vec<LoggedFrame>,
    inbox: VecDeque<Event>,
    link: LinkState,
    marker: PathBuf,
    link_poll: Duration,
    next_link_check: Instant,
    pending: Option<LinkState>,
    stats: BusStats,
}

impl core::fmt::Debug for VirtualBus {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("VirtualBus")
            .field("iface", &self.iface)
            .field("source_id", &self.source_id)
            .field("link", &self.link)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl VirtualBus {
    /// Joins the virtual interface `iface` of the pipeline whose services start with
    /// `service_prefix`, on the iceoryx2 `node` of the process.
    pub fn open(
        node: &iceoryx2::node::Node<IoxService>,
        service_prefix: &str,
        iface: &str,
        link_poll: Duration,
    ) -> Result<Self, BusError> {
        let service = format!("{service_prefix}/can/{iface}");
        let cfg = topic_config();
        let err = |e: transport::TransportError| BusError::Virtual {
            interface: iface.into(),
            message: e.to_string(),
        };
        // Two participants starting together may race to create the service; retry.
        let mut attempt = 0;
        let (publisher, subscriber) = loop {
            let r = transport::open_publisher::<CanFrameLog>(node, iface, &service, &cfg).and_then(
                |p| {
                    transport::open_subscriber::<CanFrameLog>(node, iface, &service, &cfg)
                        .map(|s| (p, s))
                },
            );
            match r {
                Ok(ps) => break ps,
                Err(e) if attempt < 20 => {
                    tracing::debug!(interface = iface, "opening the virtual bus: {e}; retrying");
                    attempt += 1;
                    std::thread::sleep(Duration::from_millis(10));
                }
                Err(e) => return Err(err(e)),
            }
        };
        static COUNTER: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let source_id = (u64::from(std::process::id()) << 32)
            | u64::from((now_ns() as u32).wrapping_mul(2_654_435_761) ^ n);
        let marker = virtual_link_marker(service_prefix, iface);
        let link = if marker.exists() {
            LinkState::Down
        } else {
            LinkState::Up
        };
        Ok(Self {
            iface: iface.into(),
            source_id,
            publisher,
            subscriber,
            outbox: Vec::with_capacity(MAX_LOGGED_FRAMES),
            inbox: VecDeque::new(),
            link,
            marker,
            link_poll,
            next_link_check: Instant::now() + link_poll,
            pending: None,
            stats: BusStats::default(),
        })
    }

    /// This participant's id (the `source_id` of its batches).
    pub fn source_id(&self) -> u64 {
        self.source_id
    }

    /// Puts an error frame on the bus, as a controller's report (for tests: the virtual
    /// bus has no controller that would raise one).
    pub fn inject_error_frame(&mut self, error: &ErrorFrame) -> Result<(), BusError> {
        self.queue(LoggedFrame::from_error(error, now_ns(), flags::TX))
    }

    fn queue(&mut self, f: LoggedFrame) -> Result<(), BusError> {
        if self.link == LinkState::Down {
            self.stats.tx_dropped += 1;
            return Err(BusError::Down(self.iface.clone()));
        }
        self.outbox.push(f);
        if self.outbox.len() >= MAX_LOGGED_FRAMES {
            self.flush()?;
        }
        Ok(())
    }

    fn check_link(&mut self, now: Instant) {
        if now < self.next_link_check {
            return;
        }
        self.next_link_check = now + self.link_poll;
        let down = self.marker.exists();
        match (self.link, down) {
            (LinkState::Up, true) => {
                self.stats.link_downs += 1;
                self.stats.tx_dropped += self.outbox.len() as u64;
                self.outbox.clear();
                self.inbox.clear();
                self.link = LinkState::Down;
                self.pending = Some(LinkState::Down);
                tracing::warn!(interface = %self.iface, "virtual CAN interface went down");
            }
            (LinkState::Down, false) => {
                self.stats.reopens += 1;
                self.link = LinkState::Up;
                self.pending = Some(LinkState::Up);
                tracing::info!(interface = %self.iface, "virtual CAN interface is up");
            }
            _ => {}
        }
    }

    fn drain(&mut self) -> Result<(), BusError> {
        loop {
            let sample = self.subscriber.receive().map_err(|e| BusError::Virtual {
                interface: self.iface.clone(),
                message: e.to_string(),
            })?;
            let Some(s) = sample else { break };
            if s.source_id == self.source_id || self.link == LinkState::Down {
                continue;
            }
            for f in s.valid_frames() {
                if f.flags & flags::ERROR != 0 {
                    self.stats.rx_error_frames += 1;
                    self.inbox.push_back(Event::Error {
                        error: ErrorFrame::from_raw(f.can_id, f.data),
                        stamp_ns: f.stamp_ns,
                    });
                } else {
                    self.stats.rx_frames += 1;
                    self.inbox.push_back(Event::Frame {
                        frame: CanFrame {
                            id: f.can_id,
                            data: f.data,
                            len: f.len.min(8),
                        },
                        stamp_ns: f.stamp_ns,
                    });
                }
            }
        }
        self.stats.rx_lost = self.subscriber.dropped();
        Ok(())
    }
}

impl CanBus for VirtualBus {
    fn interface(&self) -> &str {
        &self.iface
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let mut f = LoggedFrame::from_frame(frame, now_ns(), flags::TX);
        f.can_id &= !ErrorFrame::FLAG;
        self.queue(f)
    }

    fn flush(&mut self) -> Result<(), BusError> {
        if self.outbox.is_empty() {
            return Ok(());
        }
        let err = |iface: &str, e: transport::TransportError| BusError::Virtual {
            interface: iface.into(),
            message: e.to_string(),
        };
        let mut loan = self.publisher.loan().map_err(|e| err(&self.iface, e))?;
        loan.header.stamp_ns = now_ns();
        loan.header.frame_id = FrameId::truncating(&self.iface);
        loan.source_id = self.source_id;
        loan.frame_count = self.outbox.len() as u32;
        loan.dropped_frames = self.stats.tx_dropped.min(u64::from(u32::MAX)) as u32;
        loan.frames[..self.outbox.len()].copy_from_slice(&self.outbox);
        loan.send().map_err(|e| err(&self.iface, e))?;
        self.stats.tx_frames += self.outbox.len() as u64;
        self.outbox.clear();
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Event>, BusError> {
        self.flush()?;
        let deadline = Instant::now() + timeout;
        loop {
            let now = Instant::now();
            self.check_link(now);
            if let Some(l) = self.pending.take() {
                return Ok(Some(Event::Link(l)));
            }
            if let Some(e) = self.inbox.pop_front() {
                return Ok(Some(e));
            }
            self.drain()?;
            if !self.inbox.is_empty() {
                continue;
            }
            if now >= deadline {
                return Ok(None);
            }
            let wait = deadline.min(self.next_link_check) - now;
            // The listener's own timed wait has the kernel's socket time-out granularity
            // (a jiffy, up to 4 ms): too coarse for a 1 kHz SYNC. ppoll(2) on its
            // descriptor waits with nanosecond resolution; try_wait then consumes the
            // notifications.
            let listener = self.subscriber.listener();
            // SAFETY: the descriptor belongs to the listener, which outlives this call and
            // is not closed meanwhile; it is only polled, never stored.
            let fd = unsafe {
                std::os::fd::BorrowedFd::borrow_raw(listener.file_descriptor().native_handle())
            };
            let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
            match ppoll(&mut fds, Some(TimeSpec::from_duration(wait)), None) {
                Ok(_) => {}
                // Interrupted (a signal): let the caller look at its flags.
                Err(nix::errno::Errno::EINTR) => return Ok(None),
                Err(e) => {
                    return Err(BusError::Virtual {
                        interface: self.iface.clone(),
                        message: format!("waiting for frames: {e}"),
                    });
                }
            }
            let _ = listener.try_wait(|_| {});
        }
    }

    fn link(&self) -> LinkState {
        self.link
    }

    fn stats(&self) -> BusStats {
        self.stats
    }
}
