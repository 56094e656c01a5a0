//! The systemd service protocol (`sd_notify`), for a supervisor run as a `Type=notify` unit
//! with `WatchdogSec=` (see `deploy/systemd/rescue-grasp.service`).
//!
//! - `READY=1` once every enabled process of the pipeline heartbeats for the first time, so
//!   that `systemctl start` returns when the pipeline is up;
//! - `WATCHDOG=1` at half the watchdog interval systemd asks for (`WATCHDOG_USEC`), from the
//!   supervisor's main loop: if that loop hangs, systemd kills and restarts the unit;
//! - `STOPPING=1` when the orderly shutdown begins; `STATUS=` lines say what happens.
//!
//! Without `NOTIFY_SOCKET` (not started by systemd) every call is a no-op. The protocol is
//! one datagram per message on the Unix socket `NOTIFY_SOCKET` names (a leading `@` is an
//! abstract socket).

use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::{Duration, Instant};

/// A connection to systemd's notification socket.
#[derive(Debug)]
pub struct Notifier {
    socket: UnixDatagram,
    address: SocketAddr,
    watchdog: Option<Duration>,
    last_ping: Option<Instant>,
    ready_sent: bool,
}

impl Notifier {
    /// The notifier the environment asks for, if any (`NOTIFY_SOCKET`, `WATCHDOG_USEC`,
    /// `WATCHDOG_PID`: a watchdog meant for another process is ignored).
    pub fn from_env() -> Option<Self> {
        let path = std::env::var_os("NOTIFY_SOCKET")?;
        let watchdog = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .filter(|_| {
                std::env::var("WATCHDOG_PID")
                    .ok()
                    .and_then(|p| p.parse::<u32>().ok())
                    .is_none_or(|p| p == std::process::id())
            })
            .map(Duration::from_micros);
        match Self::connect(&path.to_string_lossy(), watchdog) {
            Ok(n) => Some(n),
            Err(e) => {
                tracing::warn!(socket = ?path, "cannot use the systemd notification socket: {e}");
                None
            }
        }
    }

    /// A notifier sending to `path` (`@name` for an abstract socket), pinging at half of
    /// `watchdog`.
    pub fn connect(path: &str, watchdog: Option<Duration>) -> std::io::Result<Self> {
        let address = if let Some(name) = path.strip_prefix('@') {
            use std::os::linux::net::SocketAddrExt;
            SocketAddr::from_abstract_name(name.as_bytes())?
        } else {
            SocketAddr::from_pathname(path)?
        };
        Ok(Self {
            socket: UnixDatagram::unbound()?,
            address,
            watchdog,
            last_ping: None,
            ready_sent: false,
        })
    }

    fn send(&self, message: &str) {
        if let Err(e) = self.socket.send_to_addr(message.as_bytes(), &self.address) {
            tracing::debug!("sd_notify {message:?}: {e}");
        }
    }

    /// Tells systemd the pipeline is up (once).
    pub fn ready(&mut self, status: &str) {
        if !self.ready_sent {
            self.send(&format!("READY=1\nSTATUS={status}"));
            self.ready_sent = true;
        }
    }

    /// Whether `READY=1` was sent.
    pub fn is_ready(&self) -> bool {
        self.ready_sent
    }

    /// A free-form status line (`systemctl status` shows it).
    pub fn status(&self, status: &str) {
        self.send(&format!("STATUS={status}"));
    }

    /// Called on every pass of the main loop: pings the watchdog when half its interval has
    /// passed since the last ping.
    pub fn tick(&mut self, now: Instant) {
        let Some(interval) = self.watchdog else {
            return;
        };
        if self
            .last_ping
            .is_none_or(|t| now.duration_since(t) >= interval / 2)
        {
            self.send("WATCHDOG=1");
            self.last_ping = Some(now);
        }
    }

    /// The orderly shutdown begins.
    pub fn stopping(&self) {
        self.send("STOPPING=1\nSTATUS=stopping the pipeline");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn recv(s: &UnixDatagram) -> Option<String> {
        let mut buf = [0u8; 256];
        s.recv(&mut buf)
            .ok()
            .map(|n| String::from_utf8_lossy(&buf[..n]).into_owned())
    }

    #[test]
    fn ready_once_watchdog_at_half_the_interval_and_stopping() {
        let dir = std::env::temp_dir().join(format!("rg-notify-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&path);
        let server = UnixDatagram::bind(&path).unwrap();
        server.set_nonblocking(true).unwrap();
        let mut n =
            Notifier::connect(path.to_str().unwrap(), Some(Duration::from_secs(4))).unwrap();
        n.ready("9 processes running");
        n.ready("again");
        assert_eq!(
            recv(&server).as_deref(),
            Some("READY=1\nSTATUS=9 processes running")
        );
        assert_eq!(recv(&server), None, "READY is sent once");
        let t0 = Instant::now();
        n.tick(t0);
        assert_eq!(recv(&server).as_deref(), Some("WATCHDOG=1"));
        n.tick(t0 + Duration::from_millis(1500));
        assert_eq!(recv(&server), None, "no ping before half the interval");
        n.tick(t0 + Duration::from_millis(2000));
        assert_eq!(recv(&server).as_deref(), Some("WATCHDOG=1"));
        n.stopping();
        assert!(recv(&server).unwrap().starts_with("STOPPING=1"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn without_a_watchdog_tick_sends_nothing_and_abstract_names_work() {
        let name = format!("rg-notify-test-{}", std::process::id());
        let addr = {
            use std::os::linux::net::SocketAddrExt;
            SocketAddr::from_abstract_name(name.as_bytes()).unwrap()
        };
        let server = UnixDatagram::bind_addr(&addr).unwrap();
        server.set_nonblocking(true).unwrap();
        let mut n = Notifier::connect(&format!("@{name}"), None).unwrap();
        n.tick(Instant::now());
        assert_eq!(recv(&server), None);
        n.status("exploring");
        assert_eq!(recv(&server).as_deref(), Some("STATUS=exploring"));
    }
}
