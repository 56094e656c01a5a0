//! Emergency messages (EMCY): COB-ID `0x080 + node`, 8 bytes
//! `[error code lo, error code hi, error register, manufacturer-specific 5 bytes]`.
//!
//! Error code `0x0000` ("error reset or no error") tells that the node's errors are gone.

use crate::cob::{self, NodeId};
use crate::{CanFrame, CobKind};

/// EMCY error codes used here (CiA 301 table 21, CiA 402).
pub mod code {
    /// Error reset or no error.
    pub const NO_ERROR: u16 = 0x0000;
    /// Generic error.
    pub const GENERIC: u16 = 0x1000;
    /// Continuous over-current (motor side).
    pub const OVERCURRENT: u16 = 0x2310;
    /// Excess temperature of the device.
    pub const OVERTEMPERATURE: u16 = 0x4210;
    /// Device hardware.
    pub const HARDWARE: u16 = 0x5000;
    /// Heartbeat or life guard error (communication).
    pub const HEARTBEAT: u16 = 0x8130;
    /// PDO not processed due to length error.
    pub const PDO_LENGTH: u16 = 0x8210;
    /// CiA 402: following error (position deviation too large).
    pub const FOLLOWING_ERROR: u16 = 0x8611;
    /// CiA 402: position limit exceeded (software position limit).
    pub const POSITION_LIMIT: u16 = 0x8612;
}

/// Error register bits (object 0x1001).
pub mod register {
    /// Generic error (set whenever any error is present).
    pub const GENERIC: u8 = 0x01;
    /// Current.
    pub const CURRENT: u8 = 0x02;
    /// Voltage.
    pub const VOLTAGE: u8 = 0x04;
    /// Temperature.
    pub const TEMPERATURE: u8 = 0x08;
    /// Communication error (overrun, error state).
    pub const COMMUNICATION: u8 = 0x10;
    /// Device profile specific.
    pub const PROFILE: u8 = 0x20;
    /// Manufacturer specific.
    pub const MANUFACTURER: u8 = 0x80;
}

/// An emergency message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Emcy {
    /// Sending node.
    pub node: NodeId,
    /// Error code (see [`code`]).
    pub code: u16,
    /// Error register (see [`register`]).
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub manufacturer: [u8; 5],
}

impl Emcy {
    /// The frame.
    pub fn to_frame(&self) -> CanFrame {
        let c = self.code.to_le_bytes();
        let m = self.manufacturer;
        CanFrame::std(
            cob::EMCY_BASE + u16::from(self.node),
            &[c[0], c[1], self.register, m[0], m[1], m[2], m[3], m[4]],
        )
    }

    /// Decodes an EMCY frame; `None` if it is not one (wrong id or not 8 bytes).
    pub fn from_frame(frame: &CanFrame) -> Option<Self> {
        let Some(CobKind::Emcy(node)) = CobKind::of_frame(frame) else {
            return None;
        };
        if frame.len != 8 {
            return None;
        }
        let d = frame.data;
        Some(Self {
            node,
            code: u16::from_le_bytes([d[0], d[1]]),
            register: d[2],
            manufacturer: [d[3], d[4], d[5], d[6], d[7]],
        })
    }

    /// Whether this reports that the node's errors are gone.
    pub fn is_reset(&self) -> bool {
        self.code == code::NO_ERROR
    }
}

impl core::fmt::Display for Emcy {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let what = match self.code {
            code::NO_ERROR => "error reset",
            code::OVERCURRENT => "over-current",
            code::OVERTEMPERATURE => "over-temperature",
            code::HARDWARE => "device hardware",
            code::HEARTBEAT => "heartbeat error",
            code::PDO_LENGTH => "PDO length error",
            code::FOLLOWING_ERROR => "following error",
            code::POSITION_LIMIT => "position limit",
            c if c & 0xF000 == 0x1000 => "generic error",
            _ => "error",
        };
        write!(
            f,
            "EMCY node {} code {:#06x} ({what}) register {:#04x}",
            self.node, self.code, self.register
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_layout() {
        let e = Emcy {
            node: 3,
            code: code::FOLLOWING_ERROR,
            register: register::GENERIC | register::PROFILE,
            manufacturer: [1, 2, 3, 4, 5],
        };
        let f = e.to_frame();
        assert_eq!(f.to_string(), "083#1186210102030405");
        assert_eq!(Emcy::from_frame(&f), Some(e));
        assert!(e.to_string().contains("following error"), "{e}");
        let short = CanFrame::new(0x083, &[0x11, 0x86]).unwrap();
        assert_eq!(Emcy::from_frame(&short), None);
        assert_eq!(Emcy::from_frame(&CanFrame::new(0x080, &[]).unwrap()), None);
    }
}
