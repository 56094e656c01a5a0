//! Linux SocketCAN through the `socketcan` crate.
//!
//! A raw CAN socket bound to one interface, non-blocking, all error classes enabled
//! (`CAN_RAW_ERR_FILTER`), so that bus-off, error-passive and protocol errors arrive as
//! [`Event::Error`]. Waiting uses `ppoll(2)` with a nanosecond timeout (a 1 kHz SYNC needs
//! better than `poll`'s milliseconds).
//!
//! Batched I/O, the real-time path of a cyclic master: [`CanBus::send`] queues, and the
//! queue goes out with one `sendmmsg(2)` on [`CanBus::flush`] or [`CanBus::recv`] (a SYNC
//! cycle's RPDOs and SYNC, or a simulator's TPDOs, in one system call); a wake-up drains
//! every frame the socket holds with `recvmmsg(2)` (up to 64 per call) and [`CanBus::recv`]
//! hands them out from memory. Frames carry the kernel's reception time
//! (`SO_TIMESTAMPNS`, `CLOCK_REALTIME`), so a frame read late in a batch still has the
//! time it arrived. The receive buffer is enlarged (1 MiB with `CAP_NET_ADMIN`), so that a
//! reader that is late by several 1 kHz cycles loses nothing; what the kernel still drops for
//! a full buffer is counted in [`BusStats::rx_lost`] (the socket's drop counter,
//! `SO_MEMINFO`, read when the statistics are asked for).
//!
//! Link handling: when the kernel reports the interface down (`ENETDOWN` on the socket, or
//! `IFF_UP` or the carrier gone in `/sys/class/net/<if>/`, checked every
//! `link_poll`), the socket is closed and [`Event::Link`]`(Down)` reported; the bus then
//! checks the interface every `link_poll` and, once it is up again, opens a fresh socket
//! and reports [`Event::Link`]`(Up)`. An interface that does not exist yet counts as down.

use std::collections::VecDeque;
use std::io;
use std::os::fd::{AsFd, AsRawFd};
use std::time::{Duration, Instant};

use canopen::{CanFrame, ErrorFrame};
use nix::poll::{PollFd, PollFlags, ppoll};
use nix::sys::time::TimeSpec;
use socketcan::{CanSocket, Socket, SocketOptions};

use crate::{BusError, BusStats, CanBus, Event, LinkState, now_ns};

const IFF_UP: u32 = 0x1;

/// Frames per `recvmmsg`/`sendmmsg` call.
const BATCH: usize = 64;

/// The receive buffer asked for (the kernel doubles it; the default holds about 200 frames).
const RCVBUF_BYTES: libc::c_int = 1 << 20;

/// Room for one `SCM_TIMESTAMPNS` control message (a `timespec`), 8-byte aligned.
const CMSG_SPACE: usize = 64;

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
    /// Frames queued by `send`, out on `flush`.
    tx: Vec<libc::can_frame>,
    /// Events read from the socket, not handed out yet.
    rx: VecDeque<Event>,
    /// Frames that the sockets closed before the present one lost (their drop counters).
    lost_before: u64,
}

/// Sets an integer socket option.
fn set_int_option(
    fd: libc::c_int,
    level: libc::c_int,
    name: libc::c_int,
    value: libc::c_int,
) -> io::Result<()> {
    // SAFETY: `value` outlives the call and its size is passed.
    let r = unsafe {
        libc::setsockopt(
            fd,
            level,
            name,
            (&raw const value).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// The `SCM_TIMESTAMPNS` of a received message, ns since the UNIX epoch.
fn message_stamp(hdr: &libc::msghdr) -> Option<u64> {
    // SAFETY: `hdr` is a message header the kernel filled in, its control buffer valid for
    // `msg_controllen` bytes; the CMSG_* helpers stay inside it.
    unsafe {
        let mut c = libc::CMSG_FIRSTHDR(hdr);
        while !c.is_null() {
            if (*c).cmsg_level == libc::SOL_SOCKET && (*c).cmsg_type == libc::SCM_TIMESTAMPNS {
                let ts: libc::timespec = std::ptr::read_unaligned(libc::CMSG_DATA(c).cast());
                return Some(ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64);
            }
            c = libc::CMSG_NXTHDR(hdr, c);
        }
    }
    None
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
            tx: Vec::with_capacity(BATCH),
            rx: VecDeque::with_capacity(BATCH),
            lost_before: 0,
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
        let fd = s.as_raw_fd();
        set_int_option(fd, libc::SOL_SOCKET, libc::SO_TIMESTAMPNS, 1)?;
        // Beyond net.core.rmem_max needs CAP_NET_ADMIN; without it the capped size will do.
        if set_int_option(fd, libc::SOL_SOCKET, libc::SO_RCVBUFFORCE, RCVBUF_BYTES).is_err() {
            let _ = set_int_option(fd, libc::SOL_SOCKET, libc::SO_RCVBUF, RCVBUF_BYTES);
        }
        self.socket = Some(s);
        Ok(())
    }

    /// Reads every frame the socket holds into `self.rx` (`recvmmsg`, non-blocking).
    /// `Ok(false)`: the link went down (reported as pending).
    fn drain_socket(&mut self) -> Result<bool, BusError> {
        let Some(socket) = &self.socket else {
            return Ok(false);
        };
        let fd = socket.as_raw_fd();
        let mut frames = [socketcan::frame::can_frame_default(); BATCH];
        let mut control = [[0u64; CMSG_SPACE / 8]; BATCH];
        loop {
            let mut iov: [libc::iovec; BATCH] = std::array::from_fn(|i| libc::iovec {
                iov_base: (&raw mut frames[i]).cast(),
                iov_len: std::mem::size_of::<libc::can_frame>(),
            });
            // SAFETY: zeroed mmsghdr/msghdr are valid (null pointers, zero lengths).
            let mut msgs: [libc::mmsghdr; BATCH] = unsafe { std::mem::zeroed() };
            for (i, m) in msgs.iter_mut().enumerate() {
                m.msg_hdr.msg_iov = &raw mut iov[i];
                m.msg_hdr.msg_iovlen = 1;
                m.msg_hdr.msg_control = control[i].as_mut_ptr().cast();
                m.msg_hdr.msg_controllen = CMSG_SPACE as _;
            }
            // SAFETY: every header points at buffers that live until the call returns.
            let n = unsafe {
                libc::recvmmsg(
                    fd,
                    msgs.as_mut_ptr(),
                    BATCH as libc::c_uint,
                    libc::MSG_DONTWAIT,
                    std::ptr::null_mut(),
                )
            };
            if n < 0 {
                let e = io::Error::last_os_error();
                return match e.kind() {
                    io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted => Ok(true),
                    _ if is_link_error(&e) => {
                        self.go_down();
                        self.pending = Some(LinkState::Down);
                        Ok(false)
                    }
                    _ => Err(self.io_err("receive", e)),
                };
            }
            let n = n as usize;
            let fallback = now_ns();
            for (m, raw) in msgs.iter().zip(&frames).take(n) {
                if (m.msg_len as usize) < std::mem::size_of::<libc::can_frame>() {
                    continue; // not a classic CAN frame (CAN FD is not enabled)
                }
                let stamp_ns = message_stamp(&m.msg_hdr).unwrap_or(fallback);
                if raw.can_id & ErrorFrame::FLAG != 0 {
                    self.stats.rx_error_frames += 1;
                    self.rx.push_back(Event::Error {
                        error: ErrorFrame::from_raw(raw.can_id, raw.data),
                        stamp_ns,
                    });
                } else {
                    self.stats.rx_frames += 1;
                    self.rx.push_back(Event::Frame {
                        frame: CanFrame {
                            id: raw.can_id,
                            data: raw.data,
                            len: raw.can_dlc.min(8),
                        },
                        stamp_ns,
                    });
                }
            }
            if n < BATCH {
                return Ok(true);
            }
        }
    }

    fn go_down(&mut self) {
        if self.link == LinkState::Up {
            self.stats.link_downs += 1;
            tracing::warn!(interface = %self.iface, "CAN interface went down");
        }
        self.lost_before += self.socket_drops();
        self.socket = None;
        self.link = LinkState::Down;
        self.next_link_check = Instant::now() + self.link_poll;
    }

    /// Frames the kernel dropped for the present socket (its receive buffer full): the
    /// `SK_MEMINFO_DROPS` entry of `SO_MEMINFO`; 0 without a socket.
    fn socket_drops(&self) -> u64 {
        let Some(socket) = &self.socket else {
            return 0;
        };
        let mut info = [0u32; libc::SK_MEMINFO_DROPS as usize + 1];
        let mut len = std::mem::size_of_val(&info) as libc::socklen_t;
        // SAFETY: `info` is writable for `len` bytes, and the kernel writes at most that.
        let r = unsafe {
            libc::getsockopt(
                socket.as_raw_fd(),
                libc::SOL_SOCKET,
                libc::SO_MEMINFO,
                info.as_mut_ptr().cast(),
                &mut len,
            )
        };
        if r == 0 && len as usize >= std::mem::size_of_val(&info) {
            u64::from(info[libc::SK_MEMINFO_DROPS as usize])
        } else {
            0
        }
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
        self.queue_raw(raw)?;
        self.flush_tx()
    }

    fn queue_raw(&mut self, raw: libc::can_frame) -> Result<(), BusError> {
        if self.socket.is_none() {
            self.stats.tx_dropped += 1;
            return Err(BusError::Down(self.iface.clone()));
        }
        self.tx.push(raw);
        if self.tx.len() >= BATCH {
            self.flush_tx()?;
        }
        Ok(())
    }

    /// Writes the queued frames with `sendmmsg` (as many calls as it takes).
    fn flush_tx(&mut self) -> Result<(), BusError> {
        let mut at = 0;
        while at < self.tx.len() {
            let Some(socket) = &self.socket else {
                let left = (self.tx.len() - at) as u64;
                self.stats.tx_dropped += left;
                self.tx.clear();
                return Err(BusError::Down(self.iface.clone()));
            };
            let fd = socket.as_raw_fd();
            let end = (at + BATCH).min(self.tx.len());
            let chunk = &mut self.tx[at..end];
            let len = chunk.len();
            let base = chunk.as_mut_ptr();
            let mut iov: [libc::iovec; BATCH] = std::array::from_fn(|i| libc::iovec {
                // SAFETY (pointer arithmetic only): entries past `len` are never used.
                iov_base: base.wrapping_add(i).cast(),
                iov_len: std::mem::size_of::<libc::can_frame>(),
            });
            // SAFETY: zeroed mmsghdr/msghdr are valid (null pointers, zero lengths).
            let mut msgs: [libc::mmsghdr; BATCH] = unsafe { std::mem::zeroed() };
            for (m, v) in msgs.iter_mut().zip(iov.iter_mut()) {
                m.msg_hdr.msg_iov = v;
                m.msg_hdr.msg_iovlen = 1;
            }
            // SAFETY: the headers point at frames and iovecs that outlive the call.
            let n = unsafe { libc::sendmmsg(fd, msgs.as_mut_ptr(), len as libc::c_uint, 0) };
            if n > 0 {
                self.stats.tx_frames += n as u64;
                at += n as usize;
                continue;
            }
            let e = io::Error::last_os_error();
            if e.kind() == io::ErrorKind::Interrupted {
                continue;
            }
            // This frame failed: dropped, as a controller with a full queue drops it.
            self.stats.tx_dropped += 1;
            at += 1;
            if is_link_error(&e) {
                let left = (self.tx.len() - at) as u64;
                self.stats.tx_dropped += left;
                self.tx.clear();
                self.go_down();
                self.pending = Some(LinkState::Down);
                return Err(BusError::Down(self.iface.clone()));
            }
            if at >= self.tx.len() {
                self.tx.clear();
                return Err(self.io_err("send", e));
            }
        }
        self.tx.clear();
        Ok(())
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
        self.queue_raw(raw)
    }

    fn flush(&mut self) -> Result<(), BusError> {
        self.flush_tx()
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Event>, BusError> {
        match self.flush_tx() {
            Ok(()) | Err(BusError::Down(_)) => {}
            Err(e) => return Err(e),
        }
        let deadline = Instant::now() + timeout;
        let mut drained = false;
        loop {
            if let Some(l) = self.pending.take() {
                return Ok(Some(Event::Link(l)));
            }
            if let Some(ev) = self.rx.pop_front() {
                return Ok(Some(ev));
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
            if !drained {
                // One read of everything pending per wake-up.
                drained = true;
                if !self.drain_socket()? || !self.rx.is_empty() {
                    continue;
                }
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
            let socket = self.socket.as_ref().expect("socket exists while up");
            let fd = socket.as_fd();
            let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
            match ppoll(&mut fds, Some(TimeSpec::from_duration(wait)), None) {
                Ok(n) => drained = n == 0,
                Err(nix::errno::Errno::EINTR) => return Ok(None),
                Err(e) => return Err(self.io_err("poll", e.into())),
            }
        }
    }

    fn link(&self) -> LinkState {
        self.link
    }

    fn stats(&self) -> BusStats {
        BusStats {
            rx_lost: self.lost_before + self.socket_drops(),
            ..self.stats
        }
    }
}
