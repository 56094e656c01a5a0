//! CAN frames and error frames as plain values.
//!
//! [`CanFrame`] is a classical CAN data frame (up to 8 bytes). Its `id` holds the 11-bit
//! standard identifier in the low bits; [`CanFrame::EXTENDED`] marks a 29-bit identifier and
//! [`CanFrame::RTR`] a remote request, the same flag bits as Linux's `can_id`, so a frame
//! converts to and from SocketCAN without translation. CANopen uses standard ids only; the
//! protocol code ignores extended and remote frames (and counts them as foreign).
//!
//! [`ErrorFrame`] is what a CAN controller reports about the bus (Linux error frames,
//! `CAN_ERR_FLAG`): error class bits plus detail bytes, decoded by its accessors.

use core::fmt;

/// A frame that cannot be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// More than 8 data bytes.
    #[error("a classical CAN frame carries at most 8 data bytes, got {0}")]
    TooLong(usize),
    /// The identifier does not fit 11 (standard) or 29 (extended) bits.
    #[error("CAN identifier {id:#x} does not fit {bits} bits")]
    IdTooLarge {
        /// The identifier asked for.
        id: u32,
        /// The bits available.
        bits: u32,
    },
}

/// A classical CAN data frame.
#[derive(Clone, Copy, PartialEq, Eq, Default)]
pub struct CanFrame {
    /// Identifier: 11-bit standard id, or 29-bit id with [`CanFrame::EXTENDED`] set;
    /// [`CanFrame::RTR`] marks a remote request.
    pub id: u32,
    /// Data bytes; only the first `len` are meaningful, the rest are zero.
    pub data: [u8; 8],
    /// Number of data bytes, `0..=8`.
    pub len: u8,
}

impl CanFrame {
    /// Flag bit of a 29-bit (extended) identifier (Linux `CAN_EFF_FLAG`).
    pub const EXTENDED: u32 = 0x8000_0000;
    /// Flag bit of a remote transmission request (Linux `CAN_RTR_FLAG`).
    pub const RTR: u32 = 0x4000_0000;
    /// Mask of a standard identifier.
    pub const STANDARD_MASK: u32 = 0x7FF;
    /// Mask of an extended identifier.
    pub const EXTENDED_MASK: u32 = 0x1FFF_FFFF;

    /// A standard-id data frame.
    pub fn new(id: u16, data: &[u8]) -> Result<Self, FrameError> {
        if u32::from(id) > Self::STANDARD_MASK {
            return Err(FrameError::IdTooLarge {
                id: id.into(),
                bits: 11,
            });
        }
        Self::with_raw_id(u32::from(id), data)
    }

    /// An extended-id (29-bit) data frame.
    pub fn new_extended(id: u32, data: &[u8]) -> Result<Self, FrameError> {
        if id > Self::EXTENDED_MASK {
            return Err(FrameError::IdTooLarge { id, bits: 29 });
        }
        Self::with_raw_id(id | Self::EXTENDED, data)
    }

    /// A frame with the raw `id` (flag bits included) as it is.
    pub fn with_raw_id(id: u32, data: &[u8]) -> Result<Self, FrameError> {
        if data.len() > 8 {
            return Err(FrameError::TooLong(data.len()));
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Ok(Self {
            id,
            data: d,
            len: data.len() as u8,
        })
    }

    /// A standard-id frame from protocol code whose id and length are known to be valid.
    ///
    /// # Panics
    /// When `id` exceeds 11 bits or `data` 8 bytes (a bug in the caller).
    pub(crate) fn std(id: u16, data: &[u8]) -> Self {
        Self::new(id, data).expect("protocol frame within limits")
    }

    /// The meaningful data bytes (`len` clamped to 8, so a corrupt length cannot panic).
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }

    /// Whether the identifier is a 29-bit one.
    pub fn is_extended(&self) -> bool {
        self.id & Self::EXTENDED != 0
    }

    /// Whether this is a remote transmission request.
    pub fn is_rtr(&self) -> bool {
        self.id & Self::RTR != 0
    }

    /// The standard identifier, if this is a standard data frame (the only kind CANopen uses).
    pub fn standard_id(&self) -> Option<u16> {
        if self.is_extended() || self.is_rtr() {
            None
        } else {
            Some((self.id & Self::STANDARD_MASK) as u16)
        }
    }
}

impl fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

/// `candump`'s compact notation: `181#2700E8030000`, `12345678#..` for extended ids.
impl fmt::Display for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_extended() {
            write!(f, "{:08X}#", self.id & Self::EXTENDED_MASK)?;
        } else {
            write!(f, "{:03X}#", self.id & Self::STANDARD_MASK)?;
        }
        if self.is_rtr() {
            return write!(f, "R");
        }
        for b in self.payload() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// Error classes of an [`ErrorFrame`] (bits of its `class`, Linux `CAN_ERR_*`).
pub mod error_class {
    /// TX timeout (by the netdevice driver).
    pub const TX_TIMEOUT: u32 = 0x0001;
    /// Lost arbitration (detail: bit number in `data[0]`).
    pub const LOST_ARBITRATION: u32 = 0x0002;
    /// Controller problems (detail in `data[1]`).
    pub const CONTROLLER: u32 = 0x0004;
    /// Protocol violations (detail in `data[2]`, `data[3]`).
    pub const PROTOCOL: u32 = 0x0008;
    /// Transceiver status (detail in `data[4]`).
    pub const TRANSCEIVER: u32 = 0x0010;
    /// No acknowledgement on transmission.
    pub const NO_ACK: u32 = 0x0020;
    /// Bus off.
    pub const BUS_OFF: u32 = 0x0040;
    /// Bus error (may flood).
    pub const BUS_ERROR: u32 = 0x0080;
    /// The controller restarted (after bus off).
    pub const RESTARTED: u32 = 0x0100;
    /// TX/RX error counters in `data[6]`/`data[7]` are valid.
    pub const COUNTERS: u32 = 0x0200;
    /// All classes.
    pub const ALL: u32 = 0x1FFF_FFFF;
}

/// Controller status bits in `data[1]` of an [`ErrorFrame`] with class `CONTROLLER`.
pub mod controller_status {
    /// RX buffer overflow.
    pub const RX_OVERFLOW: u8 = 0x01;
    /// TX buffer overflow.
    pub const TX_OVERFLOW: u8 = 0x02;
    /// Reached the warning level for RX errors.
    pub const RX_WARNING: u8 = 0x04;
    /// Reached the warning level for TX errors.
    pub const TX_WARNING: u8 = 0x08;
    /// Reached the error passive level for RX.
    pub const RX_PASSIVE: u8 = 0x10;
    /// Reached the error passive level for TX.
    pub const TX_PASSIVE: u8 = 0x20;
    /// Recovered to error active.
    pub const ACTIVE: u8 = 0x40;
}

/// The state of a CAN controller as error frames report it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerState {
    /// Normal operation.
    ErrorActive,
    /// Error counters above 96.
    ErrorWarning,
    /// Error counters above 127: the node may only send passive error flags.
    ErrorPassive,
    /// Error counter above 255: the node has left the bus.
    BusOff,
}

/// An error frame: the CAN controller's report of a bus problem.
#[derive(Clone, Copy, PartialEq, Eq, Default)]
pub struct ErrorFrame {
    /// Error classes, bits of [`error_class`].
    pub class: u32,
    /// Detail bytes (layout of Linux `<linux/can/error.h>`).
    pub data: [u8; 8],
}

impl ErrorFrame {
    /// Flag bit in a raw Linux `can_id` that marks an error frame (`CAN_ERR_FLAG`).
    pub const FLAG: u32 = 0x2000_0000;

    /// An error frame of the given classes with zero detail.
    pub fn new(class: u32) -> Self {
        Self {
            class: class & error_class::ALL,
            data: [0; 8],
        }
    }

    /// An error frame from a raw Linux `can_id` (with [`ErrorFrame::FLAG`]) and data.
    pub fn from_raw(can_id: u32, data: [u8; 8]) -> Self {
        Self {
            class: can_id & error_class::ALL,
            data,
        }
    }

    /// The raw Linux `can_id` of this error frame (class bits plus [`ErrorFrame::FLAG`]).
    pub fn raw_id(&self) -> u32 {
        (self.class & error_class::ALL) | Self::FLAG
    }

    /// Whether the controller went bus off.
    pub fn is_bus_off(&self) -> bool {
        self.class & error_class::BUS_OFF != 0
    }

    /// Whether the controller reports a restart (it is back on the bus).
    pub fn is_restarted(&self) -> bool {
        self.class & error_class::RESTARTED != 0
    }

    /// The controller state this frame reports, if it reports one.
    pub fn controller_state(&self) -> Option<ControllerState> {
        use controller_status as cs;
        if self.is_bus_off() {
            return Some(ControllerState::BusOff);
        }
        if self.class & error_class::CONTROLLER == 0 {
            return None;
        }
        let d = self.data[1];
        if d & (cs::RX_PASSIVE | cs::TX_PASSIVE) != 0 {
            Some(ControllerState::ErrorPassive)
        } else if d & (cs::RX_WARNING | cs::TX_WARNING) != 0 {
            Some(ControllerState::ErrorWarning)
        } else if d & cs::ACTIVE != 0 {
            Some(ControllerState::ErrorActive)
        } else {
            None
        }
    }

    /// TX and RX error counters, when the frame carries them.
    pub fn error_counters(&self) -> Option<(u8, u8)> {
        (self.class & error_class::COUNTERS != 0).then_some((self.data[6], self.data[7]))
    }

    /// Whether this frame only reports good news (restart, back to error active), so that a
    /// driver need not stop for it.
    pub fn is_recovery(&self) -> bool {
        let bad = error_class::ALL & !(error_class::RESTARTED | error_class::COUNTERS);
        if self.class & bad == 0 {
            return self.class & error_class::RESTARTED != 0;
        }
        self.class & bad == error_class::CONTROLLER
            && self.controller_state() == Some(ControllerState::ErrorActive)
    }
}

impl fmt::Debug for ErrorFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

impl fmt::Display for ErrorFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use error_class as c;
        write!(f, "error frame {:#x}:", self.class)?;
        let names = [
            (c::TX_TIMEOUT, "tx-timeout"),
            (c::LOST_ARBITRATION, "lost-arbitration"),
            (c::CONTROLLER, "controller"),
            (c::PROTOCOL, "protocol-violation"),
            (c::TRANSCEIVER, "transceiver"),
            (c::NO_ACK, "no-ack"),
            (c::BUS_OFF, "bus-off"),
            (c::BUS_ERROR, "bus-error"),
            (c::RESTARTED, "restarted"),
        ];
        for (bit, name) in names {
            if self.class & bit != 0 {
                write!(f, " {name}")?;
            }
        }
        if let Some(s) = self.controller_state() {
            write!(f, " ({s:?})")?;
        }
        if let Some((tx, rx)) = self.error_counters() {
            write!(f, " tec={tx} rec={rx}")?;
        }
        Ok(())
    }
}

/// What a bus delivers: a data frame or an error frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusFrame {
    /// A data (or remote) frame.
    Data(CanFrame),
    /// An error frame from the controller.
    Error(ErrorFrame),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standard_frame_limits() {
        let f = CanFrame::new(0x181, &[1, 2, 3]).unwrap();
        assert_eq!(f.payload(), &[1, 2, 3]);
        assert_eq!(f.standard_id(), Some(0x181));
        assert_eq!(f.to_string(), "181#010203");
        assert_eq!(
            CanFrame::new(0x800, &[]),
            Err(FrameError::IdTooLarge {
                id: 0x800,
                bits: 11
            })
        );
        assert_eq!(CanFrame::new(1, &[0; 9]), Err(FrameError::TooLong(9)));
    }

    #[test]
    fn extended_and_remote_frames_have_no_standard_id() {
        let e = CanFrame::new_extended(0x1234_5678, &[0xAA]).unwrap();
        assert!(e.is_extended());
        assert_eq!(e.standard_id(), None);
        assert_eq!(e.to_string(), "12345678#AA");
        assert!(CanFrame::new_extended(0x2000_0000, &[]).is_err());
        let r = CanFrame::with_raw_id(0x701 | CanFrame::RTR, &[]).unwrap();
        assert_eq!(r.standard_id(), None);
        assert_eq!(r.to_string(), "701#R");
    }

    #[test]
    fn corrupt_length_does_not_panic() {
        let f = CanFrame {
            id: 1,
            data: [7; 8],
            len: 200,
        };
        assert_eq!(f.payload().len(), 8);
    }

    #[test]
    fn error_frame_decoding() {
        let b = ErrorFrame::new(error_class::BUS_OFF);
        assert!(b.is_bus_off());
        assert_eq!(b.controller_state(), Some(ControllerState::BusOff));
        assert!(!b.is_recovery());
        assert_eq!(b.raw_id(), 0x2000_0040);

        let mut p = ErrorFrame::new(error_class::CONTROLLER | error_class::COUNTERS);
        p.data[1] = controller_status::TX_PASSIVE;
        p.data[6] = 130;
        p.data[7] = 4;
        assert_eq!(p.controller_state(), Some(ControllerState::ErrorPassive));
        assert_eq!(p.error_counters(), Some((130, 4)));
        assert!(!p.is_recovery());
        assert!(p.to_string().contains("tec=130"), "{p}");

        let mut a = ErrorFrame::new(error_class::CONTROLLER);
        a.data[1] = controller_status::ACTIVE;
        assert!(a.is_recovery());
        assert!(ErrorFrame::new(error_class::RESTARTED).is_recovery());
        assert!(!ErrorFrame::new(error_class::NO_ACK).is_recovery());
        let raw = ErrorFrame::from_raw(0x2000_0020, [0; 8]);
        assert_eq!(raw.class, error_class::NO_ACK);
    }
}
