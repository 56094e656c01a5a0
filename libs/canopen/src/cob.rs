//! COB-IDs of the CiA 301 predefined connection set.
//!
//! | object | COB-ID | direction (from the node's view) |
//! | --- | --- | --- |
//! | NMT | `0x000` | receive |
//! | SYNC | `0x080` | receive |
//! | EMCY | `0x080 + node` | transmit |
//! | TPDO1..4 | `0x180`, `0x280`, `0x380`, `0x480` `+ node` | transmit |
//! | RPDO1..4 | `0x200`, `0x300`, `0x400`, `0x500` `+ node` | receive |
//! | SDO server → client (TSDO) | `0x580 + node` | transmit |
//! | SDO client → server (RSDO) | `0x600 + node` | receive |
//! | heartbeat / boot-up (NMT error control) | `0x700 + node` | transmit |
//!
//! Node ids are `1..=127`.

use crate::CanFrame;

/// A node id, `1..=127`.
pub type NodeId = u8;

/// Whether `node` is a valid CANopen node id.
pub fn is_valid_node(node: u8) -> bool {
    (1..=127).contains(&node)
}

/// NMT command COB-ID.
pub const NMT: u16 = 0x000;
/// SYNC COB-ID.
pub const SYNC: u16 = 0x080;
/// EMCY base (+ node).
pub const EMCY_BASE: u16 = 0x080;
/// TPDO1 base (+ node); TPDO n is `0x180 + 0x100 * (n - 1)`.
pub const TPDO1_BASE: u16 = 0x180;
/// RPDO1 base (+ node); RPDO n is `0x200 + 0x100 * (n - 1)`.
pub const RPDO1_BASE: u16 = 0x200;
/// SDO server → client base (+ node).
pub const TSDO_BASE: u16 = 0x580;
/// SDO client → server base (+ node).
pub const RSDO_BASE: u16 = 0x600;
/// Heartbeat / boot-up base (+ node).
pub const HEARTBEAT_BASE: u16 = 0x700;

/// Default COB-ID of TPDO `n` (`1..=4`) of `node`.
pub fn tpdo(n: u8, node: NodeId) -> u16 {
    TPDO1_BASE + 0x100 * u16::from(n.saturating_sub(1)) + u16::from(node)
}

/// Default COB-ID of RPDO `n` (`1..=4`) of `node`.
pub fn rpdo(n: u8, node: NodeId) -> u16 {
    RPDO1_BASE + 0x100 * u16::from(n.saturating_sub(1)) + u16::from(node)
}

/// What a standard identifier means in the predefined connection set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CobKind {
    /// NMT command.
    Nmt,
    /// SYNC.
    Sync,
    /// EMCY of a node.
    Emcy(NodeId),
    /// TPDO `n` (1..=4) of a node.
    Tpdo(u8, NodeId),
    /// RPDO `n` (1..=4) of a node.
    Rpdo(u8, NodeId),
    /// SDO response (server → client) of a node.
    SdoTx(NodeId),
    /// SDO request (client → server) to a node.
    SdoRx(NodeId),
    /// Heartbeat or boot-up of a node.
    Heartbeat(NodeId),
}

impl CobKind {
    /// Classifies a standard identifier; `None` for ids outside the predefined set (LSS,
    /// TIME, node id 0 or above 127, extended or remote frames).
    pub fn of_frame(frame: &CanFrame) -> Option<Self> {
        Self::of_id(frame.standard_id()?)
    }

    /// Classifies a standard identifier.
    pub fn of_id(id: u16) -> Option<Self> {
        if id == NMT {
            return Some(Self::Nmt);
        }
        if id == SYNC {
            return Some(Self::Sync);
        }
        let function = id & 0x780;
        let node = (id & 0x7F) as u8;
        if node == 0 {
            return None;
        }
        Some(match function {
            0x080 => Self::Emcy(node),
            0x180 => Self::Tpdo(1, node),
            0x200 => Self::Rpdo(1, node),
            0x280 => Self::Tpdo(2, node),
            0x300 => Self::Rpdo(2, node),
            0x380 => Self::Tpdo(3, node),
            0x400 => Self::Rpdo(3, node),
            0x480 => Self::Tpdo(4, node),
            0x500 => Self::Rpdo(4, node),
            0x580 => Self::SdoTx(node),
            0x600 => Self::SdoRx(node),
            0x700 => Self::Heartbeat(node),
            _ => return None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classify_round_trips_the_predefined_set() {
        for node in [1u8, 5, 127] {
            let n = u16::from(node);
            assert_eq!(CobKind::of_id(EMCY_BASE + n), Some(CobKind::Emcy(node)));
            for p in 1..=4 {
                assert_eq!(CobKind::of_id(tpdo(p, node)), Some(CobKind::Tpdo(p, node)));
                assert_eq!(CobKind::of_id(rpdo(p, node)), Some(CobKind::Rpdo(p, node)));
            }
            assert_eq!(CobKind::of_id(TSDO_BASE + n), Some(CobKind::SdoTx(node)));
            assert_eq!(CobKind::of_id(RSDO_BASE + n), Some(CobKind::SdoRx(node)));
            assert_eq!(
                CobKind::of_id(HEARTBEAT_BASE + n),
                Some(CobKind::Heartbeat(node))
            );
        }
        assert_eq!(CobKind::of_id(0), Some(CobKind::Nmt));
        assert_eq!(CobKind::of_id(0x80), Some(CobKind::Sync));
        assert_eq!(tpdo(2, 3), 0x283);
        assert_eq!(rpdo(1, 3), 0x203);
    }

    #[test]
    fn ids_outside_the_set_are_unknown() {
        for id in [0x100u16, 0x7E5, 0x7E4, 0x180, 0x700, 0x001, 0x07F] {
            assert_eq!(CobKind::of_id(id), None, "{id:#x}");
        }
        let ext = CanFrame::new_extended(0x181, &[]).unwrap();
        assert_eq!(CobKind::of_frame(&ext), None);
    }
}
