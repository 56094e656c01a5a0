//! Network management (NMT): commands, node states, the slave state machine, and heartbeat
//! producer and consumer (NMT error control).
//!
//! NMT command frame: COB-ID `0x000`, 2 bytes `[command specifier, node id]` (node 0 = all
//! nodes). Heartbeat: COB-ID `0x700 + node`, 1 byte, the node's NMT state; the boot-up
//! message is a heartbeat with state `0x00`.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use crate::cob::{self, NodeId};
use crate::{CanFrame, CobKind};

/// A malformed NMT or heartbeat frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum NmtError {
    /// The frame is not an NMT command / heartbeat.
    #[error("not an NMT frame")]
    NotNmt,
    /// Wrong data length.
    #[error("NMT frame with {0} data bytes")]
    BadLength(u8),
    /// Unknown command specifier or state byte.
    #[error("unknown NMT value {0:#04x}")]
    Unknown(u8),
}

/// NMT command specifiers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum NmtCommand {
    /// Start remote node: to Operational.
    Start = 0x01,
    /// Stop remote node: to Stopped.
    Stop = 0x02,
    /// Enter Pre-operational.
    EnterPreOperational = 0x80,
    /// Reset node (application and communication parameters).
    ResetNode = 0x81,
    /// Reset communication parameters.
    ResetCommunication = 0x82,
}

impl TryFrom<u8> for NmtCommand {
    type Error = NmtError;
    fn try_from(v: u8) -> Result<Self, NmtError> {
        Ok(match v {
            0x01 => Self::Start,
            0x02 => Self::Stop,
            0x80 => Self::EnterPreOperational,
            0x81 => Self::ResetNode,
            0x82 => Self::ResetCommunication,
            other => return Err(NmtError::Unknown(other)),
        })
    }
}

/// NMT states as a heartbeat reports them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum NmtState {
    /// Boot-up (sent once, then the node is pre-operational).
    BootUp = 0x00,
    /// Stopped: only NMT and heartbeat.
    Stopped = 0x04,
    /// Operational: PDOs run.
    Operational = 0x05,
    /// Pre-operational: SDO, no PDOs.
    PreOperational = 0x7F,
}

impl TryFrom<u8> for NmtState {
    type Error = NmtError;
    fn try_from(v: u8) -> Result<Self, NmtError> {
        Ok(match v {
            0x00 => Self::BootUp,
            0x04 => Self::Stopped,
            0x05 => Self::Operational,
            0x7F => Self::PreOperational,
            other => return Err(NmtError::Unknown(other)),
        })
    }
}

/// The NMT command frame for `node` (0 = all nodes).
pub fn command_frame(command: NmtCommand, node: u8) -> CanFrame {
    CanFrame::std(cob::NMT, &[command as u8, node])
}

/// Decodes an NMT command frame into (command, addressed node; 0 = all).
pub fn decode_command(frame: &CanFrame) -> Result<(NmtCommand, u8), NmtError> {
    if CobKind::of_frame(frame) != Some(CobKind::Nmt) {
        return Err(NmtError::NotNmt);
    }
    if frame.len != 2 {
        return Err(NmtError::BadLength(frame.len));
    }
    Ok((NmtCommand::try_from(frame.data[0])?, frame.data[1]))
}

/// The heartbeat (or, with [`NmtState::BootUp`], boot-up) frame of `node`.
pub fn heartbeat_frame(node: NodeId, state: NmtState) -> CanFrame {
    CanFrame::std(cob::HEARTBEAT_BASE + u16::from(node), &[state as u8])
}

/// Decodes a heartbeat frame into (node, state).
pub fn decode_heartbeat(frame: &CanFrame) -> Result<(NodeId, NmtState), NmtError> {
    let Some(CobKind::Heartbeat(node)) = CobKind::of_frame(frame) else {
        return Err(NmtError::NotNmt);
    };
    if frame.len != 1 {
        return Err(NmtError::BadLength(frame.len));
    }
    // Bit 7 is the toggle bit of node guarding; heartbeats send it as 0.
    Ok((node, NmtState::try_from(frame.data[0] & 0x7F)?))
}

/// What a node must do after an NMT command (beyond the state change itself).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtAction {
    /// Nothing beyond the new state.
    None,
    /// Reset the application and communication parameters, send boot-up.
    ResetNode,
    /// Reset the communication parameters (PDO, heartbeat), send boot-up.
    ResetCommunication,
}

/// The NMT slave state machine of one node.
#[derive(Debug, Clone)]
pub struct NmtSlave {
    node: NodeId,
    state: NmtState,
}

impl NmtSlave {
    /// A node that has just booted: it must send [`NmtSlave::boot_up`] and is then
    /// pre-operational.
    pub fn new(node: NodeId) -> Self {
        Self {
            node,
            state: NmtState::PreOperational,
        }
    }

    /// The node's state.
    pub fn state(&self) -> NmtState {
        self.state
    }

    /// The boot-up frame (after power-on and after a reset); the state is pre-operational.
    pub fn boot_up(&mut self) -> CanFrame {
        self.state = NmtState::PreOperational;
        heartbeat_frame(self.node, NmtState::BootUp)
    }

    /// Applies an NMT command frame if it addresses this node; `None` if the frame is not
    /// an NMT command for it.
    pub fn on_frame(&mut self, frame: &CanFrame) -> Option<NmtAction> {
        let (command, target) = decode_command(frame).ok()?;
        if target != 0 && target != self.node {
            return None;
        }
        Some(self.apply(command))
    }

    /// Applies a command.
    pub fn apply(&mut self, command: NmtCommand) -> NmtAction {
        match command {
            NmtCommand::Start => {
                self.state = NmtState::Operational;
                NmtAction::None
            }
            NmtCommand::Stop => {
                self.state = NmtState::Stopped;
                NmtAction::None
            }
            NmtCommand::EnterPreOperational => {
                self.state = NmtState::PreOperational;
                NmtAction::None
            }
            NmtCommand::ResetNode => NmtAction::ResetNode,
            NmtCommand::ResetCommunication => NmtAction::ResetCommunication,
        }
    }
}

/// Heartbeat producer: the node's heartbeat every `period` (object 0x1017, ms; 0 = off).
#[derive(Debug, Clone)]
pub struct HeartbeatProducer {
    node: NodeId,
    period: Duration,
    next: Option<Instant>,
}

impl HeartbeatProducer {
    /// A producer for `node`; `period` zero disables it.
    pub fn new(node: NodeId, period: Duration) -> Self {
        Self {
            node,
            period,
            next: None,
        }
    }

    /// Changes the period (a write of 0x1017); the next heartbeat is due one period on.
    pub fn set_period(&mut self, period: Duration, now: Instant) {
        self.period = period;
        self.next = (!period.is_zero()).then_some(now + period);
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// When the next heartbeat is due, if the producer runs.
    pub fn next_due(&self) -> Option<Instant> {
        if self.period.is_zero() {
            None
        } else {
            self.next
        }
    }

    /// The heartbeat frame if one is due at `now`.
    pub fn poll(&mut self, now: Instant, state: NmtState) -> Option<CanFrame> {
        if self.period.is_zero() {
            return None;
        }
        let due = *self.next.get_or_insert(now);
        if now < due {
            return None;
        }
        // No burst after a stall: the next one is a period from the due time, or from now.
        let mut next = due + self.period;
        if next <= now {
            next = now + self.period;
        }
        self.next = Some(next);
        Some(heartbeat_frame(self.node, state))
    }
}

/// What the heartbeat consumer noticed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeartbeatEvent {
    /// A boot-up message: the node was (re)started and is pre-operational.
    BootUp(NodeId),
    /// The node reports another NMT state than before.
    StateChanged(NodeId, NmtState),
    /// The node's heartbeat was missing for longer than its timeout.
    Timeout(NodeId),
    /// A heartbeat arrived again after a timeout.
    Resumed(NodeId),
}

#[derive(Debug, Clone)]
struct Monitored {
    timeout: Duration,
    last: Option<Instant>,
    state: Option<NmtState>,
    timed_out: bool,
}

/// Heartbeat consumer (object 0x1016): watches the heartbeats of a set of nodes.
///
/// As in CiA 301, monitoring of a node starts with its first heartbeat; a node never heard
/// of is not timed out (the driver's bring-up has its own deadline). A timeout is reported
/// once, until the heartbeat resumes.
#[derive(Debug, Clone, Default)]
pub struct HeartbeatConsumer {
    nodes: BTreeMap<NodeId, Monitored>,
}

impl HeartbeatConsumer {
    /// An empty consumer.
    pub fn new() -> Self {
        Self::default()
    }

    /// Watches `node` with `timeout` (typically 1.5 to 2 producer periods).
    pub fn watch(&mut self, node: NodeId, timeout: Duration) {
        self.nodes.insert(
            node,
            Monitored {
                timeout,
                last: None,
                state: None,
                timed_out: false,
            },
        );
    }

    /// Watches `node` from `now` on, as if a heartbeat had come at `now + grace`: unlike
    /// [`HeartbeatConsumer::watch`], a node that never sends its first heartbeat times out
    /// too. A master uses this right after it configured the node's heartbeat producer, with
    /// the producer period as `grace`.
    pub fn watch_from(&mut self, node: NodeId, timeout: Duration, now: Instant, grace: Duration) {
        self.nodes.insert(
            node,
            Monitored {
                timeout,
                last: Some(now + grace),
                state: None,
                timed_out: false,
            },
        );
    }

    /// Whether `node` is watched.
    pub fn is_watched(&self, node: NodeId) -> bool {
        self.nodes.contains_key(&node)
    }

    /// The last state `node` reported.
    pub fn state(&self, node: NodeId) -> Option<NmtState> {
        self.nodes.get(&node).and_then(|m| m.state)
    }

    /// When `node`'s heartbeat was last seen.
    pub fn last_seen(&self, node: NodeId) -> Option<Instant> {
        self.nodes.get(&node).and_then(|m| m.last)
    }

    /// Whether `node` is currently timed out.
    pub fn is_timed_out(&self, node: NodeId) -> bool {
        self.nodes.get(&node).is_some_and(|m| m.timed_out)
    }

    /// Forgets what was seen (after the bus was down): monitoring starts again with the
    /// next heartbeat.
    pub fn reset(&mut self) {
        for m in self.nodes.values_mut() {
            m.last = None;
            m.state = None;
            m.timed_out = false;
        }
    }

    /// Feeds a frame; returns the event it causes, if it is a heartbeat of a watched node.
    pub fn on_frame(&mut self, frame: &CanFrame, now: Instant) -> Option<HeartbeatEvent> {
        let (node, state) = decode_heartbeat(frame).ok()?;
        let m = self.nodes.get_mut(&node)?;
        m.last = Some(now);
        let previous = m.state.replace(state);
        let resumed = std::mem::take(&mut m.timed_out);
        if state == NmtState::BootUp {
            m.state = Some(NmtState::PreOperational);
            return Some(HeartbeatEvent::BootUp(node));
        }
        if resumed {
            return Some(HeartbeatEvent::Resumed(node));
        }
        (previous != Some(state)).then_some(HeartbeatEvent::StateChanged(node, state))
    }

    /// Reports the nodes whose heartbeat is overdue at `now` (each once).
    pub fn check(&mut self, now: Instant) -> Vec<HeartbeatEvent> {
        let mut events = Vec::new();
        for (&node, m) in &mut self.nodes {
            if let Some(last) = m.last
                && !m.timed_out
                && now.saturating_duration_since(last) > m.timeout
            {
                m.timed_out = true;
                events.push(HeartbeatEvent::Timeout(node));
            }
        }
        events
    }

    /// The earliest time a watched node can time out.
    pub fn next_deadline(&self) -> Option<Instant> {
        self.nodes
            .values()
            .filter(|m| !m.timed_out)
            .filter_map(|m| m.last.map(|l| l + m.timeout))
            .min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_frames_round_trip() {
        for c in [
            NmtCommand::Start,
            NmtCommand::Stop,
            NmtCommand::EnterPreOperational,
            NmtCommand::ResetNode,
            NmtCommand::ResetCommunication,
        ] {
            let f = command_frame(c, 7);
            assert_eq!(f.standard_id(), Some(0));
            assert_eq!(decode_command(&f), Ok((c, 7)));
        }
        let bad = CanFrame::new(0, &[0x03, 1]).unwrap();
        assert_eq!(decode_command(&bad), Err(NmtError::Unknown(3)));
        let short = CanFrame::new(0, &[0x01]).unwrap();
        assert_eq!(decode_command(&short), Err(NmtError::BadLength(1)));
    }

    #[test]
    fn slave_follows_commands_for_itself_and_broadcast() {
        let mut s = NmtSlave::new(3);
        let boot = s.boot_up();
        assert_eq!(boot.to_string(), "703#00");
        assert_eq!(s.state(), NmtState::PreOperational);
        assert_eq!(
            s.on_frame(&command_frame(NmtCommand::Start, 4)),
            None,
            "other node"
        );
        assert_eq!(s.state(), NmtState::PreOperational);
        assert_eq!(
            s.on_frame(&command_frame(NmtCommand::Start, 3)),
            Some(NmtAction::None)
        );
        assert_eq!(s.state(), NmtState::Operational);
        s.on_frame(&command_frame(NmtCommand::Stop, 0));
        assert_eq!(s.state(), NmtState::Stopped);
        s.on_frame(&command_frame(NmtCommand::EnterPreOperational, 0));
        assert_eq!(s.state(), NmtState::PreOperational);
        assert_eq!(
            s.on_frame(&command_frame(NmtCommand::ResetNode, 3)),
            Some(NmtAction::ResetNode)
        );
        assert_eq!(
            s.on_frame(&command_frame(NmtCommand::ResetCommunication, 0)),
            Some(NmtAction::ResetCommunication)
        );
    }

    #[test]
    fn producer_sends_on_period_without_bursts() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut p = HeartbeatProducer::new(5, ms(100));
        let f = p.poll(t0, NmtState::Operational).unwrap();
        assert_eq!(f.to_string(), "705#05");
        assert!(p.poll(t0 + ms(50), NmtState::Operational).is_none());
        assert!(p.poll(t0 + ms(100), NmtState::Operational).is_some());
        // A 1 s stall gives one heartbeat, not ten.
        assert!(p.poll(t0 + ms(1100), NmtState::Operational).is_some());
        assert!(p.poll(t0 + ms(1101), NmtState::Operational).is_none());
        assert_eq!(p.next_due(), Some(t0 + ms(1200)));
        p.set_period(Duration::ZERO, t0);
        assert!(p.poll(t0 + ms(5000), NmtState::Operational).is_none());
    }

    #[test]
    fn consumer_times_out_once_and_reports_boot_up() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut c = HeartbeatConsumer::new();
        c.watch(1, ms(150));
        c.watch(2, ms(150));
        // Never heard of: no timeout.
        assert!(c.check(t0 + ms(1000)).is_empty());
        let hb = heartbeat_frame(1, NmtState::PreOperational);
        assert_eq!(
            c.on_frame(&hb, t0),
            Some(HeartbeatEvent::StateChanged(1, NmtState::PreOperational))
        );
        assert_eq!(c.on_frame(&hb, t0 + ms(100)), None, "same state");
        assert_eq!(c.next_deadline(), Some(t0 + ms(250)));
        assert!(c.check(t0 + ms(250)).is_empty(), "exactly at the timeout");
        assert_eq!(c.check(t0 + ms(251)), vec![HeartbeatEvent::Timeout(1)]);
        assert!(c.check(t0 + ms(400)).is_empty(), "reported once");
        assert!(c.is_timed_out(1));
        assert_eq!(
            c.on_frame(&hb, t0 + ms(500)),
            Some(HeartbeatEvent::Resumed(1))
        );
        assert_eq!(
            c.on_frame(&heartbeat_frame(1, NmtState::BootUp), t0 + ms(510)),
            Some(HeartbeatEvent::BootUp(1))
        );
        assert_eq!(c.state(1), Some(NmtState::PreOperational));
        // Unwatched node and malformed heartbeat are ignored.
        assert_eq!(
            c.on_frame(&heartbeat_frame(9, NmtState::Operational), t0),
            None
        );
        let bad = CanFrame::new(0x701, &[5, 5]).unwrap();
        assert_eq!(c.on_frame(&bad, t0), None);
        // Armed at configuration: a first heartbeat that never comes times out too.
        c.watch_from(2, ms(150), t0, ms(100));
        assert!(c.check(t0 + ms(250)).is_empty());
        assert_eq!(c.check(t0 + ms(251)), vec![HeartbeatEvent::Timeout(2)]);
        assert_eq!(decode_heartbeat(&bad), Err(NmtError::BadLength(2)));
    }
}
