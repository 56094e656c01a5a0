//! Notices child exits at once (SIGCHLD semantics through a blocking `waitid`), without the
//! pid-reuse race of reaping in a side thread.
//!
//! The reaper thread blocks in `waitid(P_ALL, WEXITED | WNOWAIT)`: it learns that a child has
//! exited *without reaping it*, so the pid stays reserved (a zombie) and the supervisor can
//! never signal a recycled pid. It reports the pid, and the supervisor's loop reaps it with
//! `waitpid(pid)` and acknowledges; only then does the reaper wait for the next exit.

use std::sync::mpsc::{Receiver, Sender};

use nix::errno::Errno;
use nix::sys::wait::{Id, WaitPidFlag, WaitStatus, waitid};
use nix::unistd::Pid;

/// Sent by the reaper for every exited child; the receiver must reap `pid` and then call
/// [`ReaperHandle::acknowledge`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChildExited {
    /// The exited (not yet reaped) child.
    pub pid: Pid,
}

/// The supervisor's side of the reaper.
#[derive(Debug)]
pub struct ReaperHandle {
    ack: Sender<()>,
    spawned: Sender<()>,
}

impl ReaperHandle {
    /// Tells the reaper that the reported child has been reaped.
    pub fn acknowledge(&self) {
        let _ = self.ack.send(());
    }

    /// Tells the reaper that a child was spawned (it sleeps while there is none).
    pub fn child_spawned(&self) {
        let _ = self.spawned.send(());
    }
}

/// Starts the reaper thread; exits are sent to `events` wrapped by `wrap`.
pub fn start<E: Send + 'static>(
    events: Sender<E>,
    wrap: impl Fn(ChildExited) -> E + Send + 'static,
) -> ReaperHandle {
    let (ack_tx, ack_rx) = std::sync::mpsc::channel::<()>();
    let (spawned_tx, spawned_rx) = std::sync::mpsc::channel::<()>();
    std::thread::Builder::new()
        .name("reaper".into())
        .spawn(move || run(events, wrap, ack_rx, spawned_rx))
        .expect("spawn reaper thread");
    ReaperHandle {
        ack: ack_tx,
        spawned: spawned_tx,
    }
}

fn run<E>(
    events: Sender<E>,
    wrap: impl Fn(ChildExited) -> E,
    ack: Receiver<()>,
    spawned: Receiver<()>,
) {
    loop {
        match waitid(Id::All, WaitPidFlag::WEXITED | WaitPidFlag::WNOWAIT) {
            Ok(status) => {
                let Some(pid) = pid_of(status) else { continue };
                if events.send(wrap(ChildExited { pid })).is_err() {
                    return;
                }
                // Wait until the supervisor has reaped it; otherwise waitid reports it again.
                if ack.recv().is_err() {
                    return;
                }
            }
            Err(Errno::ECHILD) => {
                // No children: sleep until one is spawned (or the supervisor goes away).
                if spawned.recv().is_err() {
                    return;
                }
                while spawned.try_recv().is_ok() {}
            }
            Err(Errno::EINTR) => {}
            Err(e) => {
                tracing::error!("waitid failed: {e}");
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
        }
    }
}

fn pid_of(status: WaitStatus) -> Option<Pid> {
    match status {
        WaitStatus::Exited(pid, _)
        | WaitStatus::Signaled(pid, _, _)
        | WaitStatus::Stopped(pid, _)
        | WaitStatus::Continued(pid) => Some(pid),
        WaitStatus::PtraceEvent(pid, _, _) | WaitStatus::PtraceSyscall(pid) => Some(pid),
        WaitStatus::StillAlive => None,
    }
}
