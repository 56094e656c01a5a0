//! Linux SocketCAN through the `socketcan` crate.
//!
//! A raw CAN socket bound to one interface, non-blocking, all error classes enabled
//! (`CAN_RAW_ERR_FILTER`), so that bus-off, error-passive and protocol errors arrive as
//! [`Event::Error`]. Waiting uses `ppoll(2)` with a nanosecond timeout (a 1 kHz SYNC needs
//! better than `poll`'s milliseconds).
//!
//! Link handling: when the kernel reports the interface down (`ENETDOWN` on the socket, or
//! `IFF_UP` or the carrier gone in `/sys/class/net/<if>/`, checked every
//! `link_poll`), the socket is closed and [`Event::Link`]`(Down)` reported; the bus then
//! checks the interface every `link_poll` and, once it is up again, opens a fresh socket
//! and reports [`Event::Link`]`(Up)`. An interface that does not exist yet counts as down.

use std::io;
use std::os::fd::AsFd;
use std::time::{Duration, Instant};

use canopen::{CanFrame, ErrorFrame};
use nix::poll::{PollFd, PollFlags, ppoll};
use nix::sys::time::TimeSpec;
use socketcan::{CanSocket, Socket, SocketOptions};

use crate::{BusError, BusStats, CanBus, Event, LinkState, now_ns};

const IFF_UP: u32 = 0x1;

/// A SocketCAN interface.
#[derive(Debug)]
pub struct SocketCanBus {
    iface: String,
    socket: Option<CanSocket>,
    link: LinkState,
    link_poll: Duration,
    next_link_check: Instant,
    pending: Option<LinkState>,
    stats: BusStats,
}

/// Whether an OS error means "the interface is not there or not up".
fn is_link_error(e: &io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::ENETDOWN | libc::ENODEV | libc::ENXIO | libc::ENETUNREACH)
    )
}

/// Whether the interface is up with carrier: `IFF_UP` in `/sys/class/net/<if>/flags` and
/// `carrier` reading 1 (a CAN controller in bus-off drops its carrier; `carrier` cannot be
/// read while the interface is down). False when the interface does not exist.
pub(crate) fn interface_is_up(iface: &str) -> bool {
    let base = format!("/sys/class/net/{iface}");
    let up = std::fs::read_to_string(format!("{base}/flags"))
        .ok()
        .and_then(|s| u32::from_str_radix(s.trim().trim_start_matches("0x"), 16).ok())
        .is_some_and(|f| f & IFF_UP != 0);
    up && std::fs::read_to_string(format!("{base}/carrier")).is_ok_and(|c| c.trim() == "1")
}

/// Whether the kernel can create raw CAN sockets at all.
fn kernel_has_can() -> io::Result<()> {
    // SAFETY: plain socket(2) call; the descriptor is closed right away.
    let fd = unsafe {
        libc::socket(
            libc::AF_CAN,
            libc::SOCK_RAW | libc::SOCK_CLOEXEC,
            libc::CAN_RAW,
        )
    };
    if fd < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: `fd` is a descriptor this function owns.
    unsafe { libc::close(fd) };
    Ok(())
}

impl SocketCanBus {
    /// Opens `iface`. An interface that is missing or down is not an error: the bus starts
    /// with the link down and reports [`Event::Link`]`(Up)` when it appears. A kernel
    /// without SocketCAN is an error ([`BusError::Unsupported`]).
    pub fn open(iface: &str, link_poll: Duration) -> Result<Self, BusError> {
        kernel_has_can().map_err(|e| BusError::Unsupported(iface.into(), e))?;
        let mut bus = Self {
            iface: iface.into(),
            socket: None,
            link: LinkState::Down,
            link_poll,
            next_link_check: Instant::now() + link_poll,
            pending: None,
            stats: BusStats::default(),
        };
        match bus.open_socket() {
            Ok(()) => bus.link = LinkState::Up,
            Err(e) if is_link_error(&e) => {
                tracing::warn!(
                    interface = iface,
                    "CAN interface is down or missing; waiting for it"
                );
            }
            Err(e) => {
                return Err(BusError::Io {
                    interface: iface.into(),
                    operation: "open",
                    source: e,
                });
            }
        }
        Ok(bus)
    }

    fn open_socket(&mut self) -> io::Result<()> {
        if !interface_is_up(&self.iface) {
            return Err(io::Error::from_raw_os_error(libc::ENETDOWN));
        }
        let s = CanSocket::open(&self.iface)?;
        s.set_error_filter_accept_all()?;
        s.set_nonblocking(true)?;
        self.socket = Some(s);
        Ok(())
    }

    fn go_down(&mut self) {
        if self.link == LinkState::Up {
            self.stats.link_downs += 1;
            tracing::warn!(interface = %self.iface, "CAN interface went down");
        }
        self.socket = None;
        self.link = LinkState::Down;
        self.next_link_check = Instant::now() + self.link_poll;
    }

    fn io_err(&self, operation: &'static str, source: io::Error) -> BusError {
        BusError::Io {
            interface: self.iface.clone(),
            operation,
            source,
        }
    }

    /// Writes an error frame (for tests on `vcan`, which forwards it to the other sockets
    /// like a controller's report; a real controller refuses it).
    pub fn inject_error_frame(&mut self, error: &ErrorFrame) -> Result<(), BusError> {
        let mut raw = socketcan::frame::can_frame_default();
        raw.can_id = error.raw_id();
        raw.can_dlc = 8;
        raw.data = error.data;
        self.write_raw(raw)
    }

    fn write_raw(&mut self, raw: libc::can_frame) -> Result<(), BusError> {
        let Some(s) = &self.socket else {
            self.stats.tx_dropped += 1;
            return Err(BusError::Down(self.iface.clone()));
        };
        match s.write_frame(&socketcan::CanFrame::from(raw)) {
            Ok(()) => {
                self.stats.tx_frames += 1;
                Ok(())
            }
            Err(e) if is_link_error(&e) => {
                self.stats.tx_dropped += 1;
                self.go_down();
                self.pending = Some(LinkState::Down);
                Err(BusError::Down(self.iface.clone()))
            }
            Err(e) => {
                self.stats.tx_dropped += 1;
                Err(self.io_err("send", e))
            }
        }
    }
}

impl CanBus for SocketCanBus {
    fn interface(&self) -> &str {
        &self.iface
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let mut raw = socketcan::frame::can_frame_default();
        // Only data and remote frames: the error flag is never taken from a data frame.
        raw.can_id = frame.id & !ErrorFrame::FLAG;
        raw.can_dlc = frame.len.min(8);
        raw.data = frame.data;
        self.write_raw(raw)
    }

    fn flush(&mut self) -> Result<(), BusError> {
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Event>, BusError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(l) = self.pending.take() {
                return Ok(Some(Event::Link(l)));
            }
            let now = Instant::now();
            if self.link == LinkState::Down {
                if now >= self.next_link_check {
                    self.next_link_check = now + self.link_poll;
                    match self.open_socket() {
                        Ok(()) => {
                            self.link = LinkState::Up;
                            self.stats.reopens += 1;
                            tracing::info!(interface = %self.iface, "CAN interface is up; socket reopened");
                            return Ok(Some(Event::Link(LinkState::Up)));
                        }
                        Err(e) if is_link_error(&e) => {}
                        Err(e) => return Err(self.io_err("reopen", e)),
                    }
                }
                if now >= deadline {
                    return Ok(None);
                }
                std::thread::sleep(deadline.min(self.next_link_check) - now);
                continue;
            }
            let socket = self.socket.as_ref().expect("socket exists while up");
            match socket.read_raw_frame() {
                Ok(raw) => {
                    let stamp_ns = now_ns();
                    if raw.can_id & ErrorFrame::FLAG != 0 {
                        self.stats.rx_error_frames += 1;
                        return Ok(Some(Event::Error {
                            error: ErrorFrame::from_raw(raw.can_id, raw.data),
                            stamp_ns,
                        }));
                    }
                    self.stats.rx_frames += 1;
                    return Ok(Some(Event::Frame {
                        frame: CanFrame {
                            id: raw.can_id,
                            data: raw.data,
                            len: raw.can_dlc.min(8),
                        },
                        stamp_ns,
                    }));
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(e) if e.kind() == io::ErrorKind::Interrupted => return Ok(None),
                Err(e) if is_link_error(&e) => {
                    self.go_down();
                    return Ok(Some(Event::Link(LinkState::Down)));
                }
                Err(e) => return Err(self.io_err("receive", e)),
            }
            if now >= self.next_link_check {
                self.next_link_check = now + self.link_poll;
                if !interface_is_up(&self.iface) {
                    self.go_down();
                    return Ok(Some(Event::Link(LinkState::Down)));
                }
            }
            if now >= deadline {
                return Ok(None);
            }
            let wait = deadline.min(self.next_link_check) - now;
            let fd = socket.as_fd();
            let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
            match ppoll(&mut fds, Some(TimeSpec::from_duration(wait)), None) {
                Ok(_) => {}
                Err(nix::errno::Errno::EINTR) => return Ok(None),
                Err(e) => return Err(self.io_err("poll", e.into())),
            }
        }
    }

    fn link(&self) -> LinkState {
        self.link
    }

    fn stats(&self) -> BusStats {
        self.stats
    }
}
