//! Service data objects: expedited upload and download (at most 4 bytes), client and server.
//!
//! Frames are always 8 bytes: `[command, index lo, index hi, subindex, data 0..4]`.
//!
//! | command byte | meaning |
//! | --- | --- |
//! | `0x23` / `0x27` / `0x2B` / `0x2F` | client: download 4 / 3 / 2 / 1 bytes (expedited, size given) |
//! | `0x60` | server: download done |
//! | `0x40` | client: upload request |
//! | `0x43` / `0x47` / `0x4B` / `0x4F` | server: upload response 4 / 3 / 2 / 1 bytes |
//! | `0x80` | either side: abort, bytes 4..8 the abort code (LE) |
//!
//! Segmented and block transfers are not supported: a server answers them with abort
//! `0x0504_0001` (command specifier not valid), a client aborts a non-expedited upload
//! response the same way.

use std::time::{Duration, Instant};

use crate::cob::{self, NodeId};
use crate::od::{Address, ObjectDictionary, Value};
use crate::{CanFrame, CobKind};

/// SDO abort codes (CiA 301 table 22) used here.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum AbortCode {
    /// `0x0504_0000` SDO protocol timed out.
    #[error("SDO protocol timed out (0x05040000)")]
    Timeout,
    /// `0x0504_0001` client/server command specifier not valid or unknown.
    #[error("command specifier not valid or unknown (0x05040001)")]
    CommandSpecifier,
    /// `0x0601_0000` unsupported access to an object.
    #[error("unsupported access to an object (0x06010000)")]
    UnsupportedAccess,
    /// `0x0601_0001` attempt to read a write only object.
    #[error("attempt to read a write-only object (0x06010001)")]
    WriteOnly,
    /// `0x0601_0002` attempt to write a read only object.
    #[error("attempt to write a read-only object (0x06010002)")]
    ReadOnly,
    /// `0x0602_0000` object does not exist in the object dictionary.
    #[error("object does not exist (0x06020000)")]
    NoSuchObject,
    /// `0x0604_0041` object cannot be mapped to the PDO.
    #[error("object cannot be mapped to the PDO (0x06040041)")]
    NotMappable,
    /// `0x0604_0042` the number and length of the objects to be mapped would exceed the
    /// PDO length.
    #[error("mapping exceeds the PDO length (0x06040042)")]
    MappingTooLong,
    /// `0x0607_0010` data type does not match, length of service parameter does not match.
    #[error("data type or length does not match (0x06070010)")]
    LengthMismatch,
    /// `0x0607_0012` data type does not match, length of service parameter too high.
    #[error("length of service parameter too high (0x06070012)")]
    LengthTooHigh,
    /// `0x0607_0013` data type does not match, length of service parameter too low.
    #[error("length of service parameter too low (0x06070013)")]
    LengthTooLow,
    /// `0x0609_0011` sub-index does not exist.
    #[error("sub-index does not exist (0x06090011)")]
    NoSuchSubindex,
    /// `0x0609_0030` invalid value for parameter.
    #[error("invalid value for parameter (0x06090030)")]
    InvalidValue,
    /// `0x0800_0000` general error.
    #[error("general error (0x08000000)")]
    General,
    /// `0x0800_0022` data cannot be transferred or stored because of the present device
    /// state.
    #[error("not possible in the present device state (0x08000022)")]
    DeviceState,
    /// Any other code.
    #[error("abort code {0:#010x}")]
    Other(u32),
}

impl AbortCode {
    /// The 32-bit code.
    pub fn code(self) -> u32 {
        match self {
            Self::Timeout => 0x0504_0000,
            Self::CommandSpecifier => 0x0504_0001,
            Self::UnsupportedAccess => 0x0601_0000,
            Self::WriteOnly => 0x0601_0001,
            Self::ReadOnly => 0x0601_0002,
            Self::NoSuchObject => 0x0602_0000,
            Self::NotMappable => 0x0604_0041,
            Self::MappingTooLong => 0x0604_0042,
            Self::LengthMismatch => 0x0607_0010,
            Self::LengthTooHigh => 0x0607_0012,
            Self::LengthTooLow => 0x0607_0013,
            Self::NoSuchSubindex => 0x0609_0011,
            Self::InvalidValue => 0x0609_0030,
            Self::General => 0x0800_0000,
            Self::DeviceState => 0x0800_0022,
            Self::Other(c) => c,
        }
    }

    /// The abort code named by a 32-bit code.
    pub fn from_code(code: u32) -> Self {
        [
            Self::Timeout,
            Self::CommandSpecifier,
            Self::UnsupportedAccess,
            Self::WriteOnly,
            Self::ReadOnly,
            Self::NoSuchObject,
            Self::NotMappable,
            Self::MappingTooLong,
            Self::LengthMismatch,
            Self::LengthTooHigh,
            Self::LengthTooLow,
            Self::NoSuchSubindex,
            Self::InvalidValue,
            Self::General,
            Self::DeviceState,
        ]
        .into_iter()
        .find(|a| a.code() == code)
        .unwrap_or(Self::Other(code))
    }
}

/// What the application behind an SDO server does with reads and writes.
pub trait SdoHandler {
    /// An upload of `addr`.
    fn sdo_read(&mut self, addr: Address) -> Result<Value, AbortCode>;
    /// A download of `bytes` to `addr`.
    fn sdo_write(&mut self, addr: Address, bytes: &[u8]) -> Result<(), AbortCode>;
}

impl SdoHandler for ObjectDictionary {
    fn sdo_read(&mut self, addr: Address) -> Result<Value, AbortCode> {
        ObjectDictionary::sdo_read(self, addr)
    }
    fn sdo_write(&mut self, addr: Address, bytes: &[u8]) -> Result<(), AbortCode> {
        ObjectDictionary::sdo_write(self, addr, bytes).map(|_| ())
    }
}

fn frame(id: u16, command: u8, addr: Address, data: [u8; 4]) -> CanFrame {
    let i = addr.index.to_le_bytes();
    CanFrame::std(
        id,
        &[
            command, i[0], i[1], addr.sub, data[0], data[1], data[2], data[3],
        ],
    )
}

fn address_of(f: &CanFrame) -> Address {
    Address::new(u16::from_le_bytes([f.data[1], f.data[2]]), f.data[3])
}

/// The abort frame from `from` about `addr`.
pub fn abort_frame(id: u16, addr: Address, code: AbortCode) -> CanFrame {
    frame(id, 0x80, addr, code.code().to_le_bytes())
}

/// The SDO server of one node.
#[derive(Debug, Clone)]
pub struct SdoServer {
    node: NodeId,
}

impl SdoServer {
    /// The server of `node` (requests on `0x600 + node`, responses on `0x580 + node`).
    pub fn new(node: NodeId) -> Self {
        Self { node }
    }

    /// Handles a request frame; returns the response, or `None` when the frame is not an
    /// SDO request to this node (or is an abort, which needs no answer).
    pub fn on_frame(&self, f: &CanFrame, handler: &mut impl SdoHandler) -> Option<CanFrame> {
        if CobKind::of_frame(f) != Some(CobKind::SdoRx(self.node)) {
            return None;
        }
        let tx = cob::TSDO_BASE + u16::from(self.node);
        let addr = address_of(f);
        if f.len != 8 {
            return Some(abort_frame(tx, addr, AbortCode::CommandSpecifier));
        }
        let command = f.data[0];
        match command >> 5 {
            // Initiate download.
            1 => {
                let expedited = command & 0x02 != 0;
                let size_given = command & 0x01 != 0;
                if !expedited {
                    return Some(abort_frame(tx, addr, AbortCode::CommandSpecifier));
                }
                let n = if size_given {
                    4 - usize::from((command >> 2) & 0x03)
                } else {
                    4
                };
                match handler.sdo_write(addr, &f.data[4..4 + n]) {
                    Ok(()) => Some(frame(tx, 0x60, addr, [0; 4])),
                    Err(code) => Some(abort_frame(tx, addr, code)),
                }
            }
            // Initiate upload.
            2 => match handler.sdo_read(addr) {
                Ok(v) => {
                    let (bytes, n) = v.to_le_bytes();
                    let command = 0x43 | (((4 - n) as u8) << 2);
                    let mut data = [0u8; 4];
                    data[..n].copy_from_slice(&bytes[..n]);
                    Some(frame(tx, command, addr, data))
                }
                Err(code) => Some(abort_frame(tx, addr, code)),
            },
            // Abort from the client: nothing to answer.
            4 => None,
            _ => Some(abort_frame(tx, addr, AbortCode::CommandSpecifier)),
        }
    }
}

/// A client transfer that cannot start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SdoClientError {
    /// A transfer is still pending (one at a time per server).
    #[error("an SDO transfer to {0} is still pending")]
    Busy(Address),
}

/// How a client transfer ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoOutcome {
    /// The server confirmed the download.
    Downloaded(Address),
    /// The server sent the value: raw little-endian bits and the byte count.
    Uploaded(Address, u32, usize),
    /// The server (or, on timeout, this client) aborted the transfer.
    Aborted(Address, AbortCode),
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    addr: Address,
    upload: bool,
    deadline: Instant,
}

/// The SDO client for one server node: one expedited transfer at a time, with a timeout.
#[derive(Debug, Clone)]
pub struct SdoClient {
    node: NodeId,
    timeout: Duration,
    pending: Option<Pending>,
}

impl SdoClient {
    /// A client of `node`'s server with the given response timeout.
    pub fn new(node: NodeId, timeout: Duration) -> Self {
        Self {
            node,
            timeout,
            pending: None,
        }
    }

    /// Whether a transfer is pending.
    pub fn is_busy(&self) -> bool {
        self.pending.is_some()
    }

    /// Forgets a pending transfer (the node rebooted, the bus went down).
    pub fn cancel(&mut self) {
        self.pending = None;
    }

    fn rx(&self) -> u16 {
        cob::RSDO_BASE + u16::from(self.node)
    }

    /// Starts a download of `value` to `addr`; returns the request frame.
    pub fn download(
        &mut self,
        addr: Address,
        value: Value,
        now: Instant,
    ) -> Result<CanFrame, SdoClientError> {
        if let Some(p) = self.pending {
            return Err(SdoClientError::Busy(p.addr));
        }
        let (bytes, n) = value.to_le_bytes();
        let command = 0x23 | (((4 - n) as u8) << 2);
        let mut data = [0u8; 4];
        data[..n].copy_from_slice(&bytes[..n]);
        self.pending = Some(Pending {
            addr,
            upload: false,
            deadline: now + self.timeout,
        });
        Ok(frame(self.rx(), command, addr, data))
    }

    /// Starts an upload of `addr`; returns the request frame.
    pub fn upload(&mut self, addr: Address, now: Instant) -> Result<CanFrame, SdoClientError> {
        if let Some(p) = self.pending {
            return Err(SdoClientError::Busy(p.addr));
        }
        self.pending = Some(Pending {
            addr,
            upload: true,
            deadline: now + self.timeout,
        });
        Ok(frame(self.rx(), 0x40, addr, [0; 4]))
    }

    /// Feeds a frame. Returns the outcome when it is the server's answer to the pending
    /// transfer, plus a frame to send back (an abort for an unsupported answer).
    pub fn on_frame(&mut self, f: &CanFrame) -> Option<(SdoOutcome, Option<CanFrame>)> {
        if CobKind::of_frame(f) != Some(CobKind::SdoTx(self.node)) {
            return None;
        }
        let p = self.pending?;
        let addr = address_of(f);
        if f.len != 8 || addr != p.addr {
            // A stray answer (another client, an earlier transfer): not ours.
            return None;
        }
        let command = f.data[0];
        let result = match (command >> 5, p.upload) {
            (4, _) => {
                let code = u32::from_le_bytes([f.data[4], f.data[5], f.data[6], f.data[7]]);
                (SdoOutcome::Aborted(addr, AbortCode::from_code(code)), None)
            }
            (3, false) => (SdoOutcome::Downloaded(addr), None),
            (2, true) if command & 0x02 != 0 => {
                let n = if command & 0x01 != 0 {
                    4 - usize::from((command >> 2) & 0x03)
                } else {
                    4
                };
                let mut b = [0u8; 4];
                b[..n].copy_from_slice(&f.data[4..4 + n]);
                (SdoOutcome::Uploaded(addr, u32::from_le_bytes(b), n), None)
            }
            _ => (
                SdoOutcome::Aborted(addr, AbortCode::CommandSpecifier),
                Some(abort_frame(self.rx(), addr, AbortCode::CommandSpecifier)),
            ),
        };
        self.pending = None;
        Some(result)
    }

    /// The time-out outcome and the abort frame to send, if the pending transfer is overdue.
    pub fn check_timeout(&mut self, now: Instant) -> Option<(SdoOutcome, CanFrame)> {
        let p = self.pending?;
        if now < p.deadline {
            return None;
        }
        self.pending = None;
        Some((
            SdoOutcome::Aborted(p.addr, AbortCode::Timeout),
            abort_frame(self.rx(), p.addr, AbortCode::Timeout),
        ))
    }

    /// The deadline of the pending transfer.
    pub fn deadline(&self) -> Option<Instant> {
        self.pending.map(|p| p.deadline)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::od::{Access, DataType};

    fn od() -> ObjectDictionary {
        let mut od = ObjectDictionary::new();
        od.insert(Address::new(0x6060, 0), Access::Rw, Value::i8(0), false);
        od.insert(
            Address::new(0x6041, 0),
            Access::Ro,
            Value::u16(0x0250),
            true,
        );
        od.insert(Address::new(0x1017, 0), Access::Rw, Value::u16(0), false);
        od.insert(Address::new(0x607A, 0), Access::Rw, Value::i32(0), true);
        od
    }

    /// `check(request, expected response)` in candump notation.
    fn check(request: &str, expected: &str) {
        let mut od = od();
        let server = SdoServer::new(2);
        let (id, data) = request.split_once('#').unwrap();
        let bytes: Vec<u8> = (0..data.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&data[i..i + 2], 16).unwrap())
            .collect();
        let f = CanFrame::new(u16::from_str_radix(id, 16).unwrap(), &bytes).unwrap();
        let got = server.on_frame(&f, &mut od).map(|r| r.to_string());
        assert_eq!(got.as_deref(), Some(expected), "request {request}");
    }

    #[test]
    fn server_answers_expedited_transfers_and_aborts() {
        // Download i8 mode 8, u16 heartbeat 50 ms, i32 target.
        check("602#2F60600008000000", "582#6060600000000000");
        check("602#2B17100032000000", "582#6017100000000000");
        check("602#237A6000FFFFFFFF", "582#607A600000000000");
        // Upload u16 statusword: 2 bytes.
        check("602#4041600000000000", "582#4B41600050020000");
        // Write to read-only, missing object, missing subindex, wrong length.
        check("602#2B41600000000000", "582#8041600002000106");
        check("602#4000200000000000", "582#8000200000000206");
        check("602#4060600100000000", "582#8060600111000906");
        check("602#2360600008000000", "582#8060600012000706");
        // Segmented download initiate and an unknown command specifier.
        check("602#2160600004000000", "582#8060600001000405");
        check("602#E060600000000000", "582#8060600001000405");
    }

    #[test]
    fn server_ignores_other_nodes_and_client_aborts() {
        let mut od = od();
        let server = SdoServer::new(2);
        let other = CanFrame::new(0x603, &[0x40, 0x41, 0x60, 0, 0, 0, 0, 0]).unwrap();
        assert!(server.on_frame(&other, &mut od).is_none());
        let abort = abort_frame(0x602, Address::new(0x6041, 0), AbortCode::Timeout);
        assert!(server.on_frame(&abort, &mut od).is_none());
    }

    #[test]
    fn client_and_server_round_trip() {
        let t0 = Instant::now();
        let mut od = od();
        let server = SdoServer::new(2);
        let mut client = SdoClient::new(2, Duration::from_millis(50));
        let a = Address::new(0x607A, 0);
        let req = client.download(a, Value::i32(-123_456), t0).unwrap();
        assert_eq!(
            client.upload(a, t0),
            Err(SdoClientError::Busy(a)),
            "one at a time"
        );
        let resp = server.on_frame(&req, &mut od).unwrap();
        assert_eq!(
            client.on_frame(&resp),
            Some((SdoOutcome::Downloaded(a), None))
        );
        let req = client.upload(a, t0).unwrap();
        let resp = server.on_frame(&req, &mut od).unwrap();
        let (outcome, _) = client.on_frame(&resp).unwrap();
        let SdoOutcome::Uploaded(_, raw, n) = outcome else {
            panic!("{outcome:?}")
        };
        assert_eq!(n, 4);
        assert_eq!(Value::from_raw(DataType::I32, raw).as_i64(), -123_456);
        // Server abort reaches the client as an outcome.
        let ro = Address::new(0x6041, 0);
        let req = client.download(ro, Value::u16(1), t0).unwrap();
        let resp = server.on_frame(&req, &mut od).unwrap();
        assert_eq!(
            client.on_frame(&resp),
            Some((SdoOutcome::Aborted(ro, AbortCode::ReadOnly), None))
        );
    }

    #[test]
    fn client_times_out_and_ignores_stray_answers() {
        let t0 = Instant::now();
        let mut client = SdoClient::new(4, Duration::from_millis(50));
        let a = Address::new(0x6060, 0);
        client.upload(a, t0).unwrap();
        let stray = frame(0x584, 0x60, Address::new(0x1017, 0), [0; 4]);
        assert_eq!(client.on_frame(&stray), None);
        assert!(
            client
                .check_timeout(t0 + Duration::from_millis(49))
                .is_none()
        );
        let (outcome, abort) = client
            .check_timeout(t0 + Duration::from_millis(50))
            .unwrap();
        assert_eq!(outcome, SdoOutcome::Aborted(a, AbortCode::Timeout));
        assert_eq!(abort.to_string(), "604#8060600000000405");
        assert!(!client.is_busy());
        // A segmented upload answer is refused with an abort.
        client.upload(a, t0).unwrap();
        let seg = frame(0x584, 0x41, a, [4, 0, 0, 0]);
        let (outcome, reply) = client.on_frame(&seg).unwrap();
        assert_eq!(outcome, SdoOutcome::Aborted(a, AbortCode::CommandSpecifier));
        assert!(reply.is_some());
    }

    #[test]
    fn abort_codes_round_trip() {
        for code in [0x0504_0000u32, 0x0602_0000, 0x0800_0022, 0x1234_5678] {
            assert_eq!(AbortCode::from_code(code).code(), code);
        }
    }
}
