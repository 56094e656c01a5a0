//! CANopen for the rescue-grasp arm: a CiA 301 subset and the CiA 402 drive profile subset
//! for cyclic synchronous position control, on plain [`CanFrame`] values.
//!
//! No I/O, no clocks of its own (every time-dependent function takes an
//! [`Instant`](std::time::Instant)), no iceoryx2: the protocol is unit-tested on frames.
//!
//! - [`frame`]: [`CanFrame`], [`ErrorFrame`] (controller error reports), [`BusFrame`];
//! - [`cob`]: COB-IDs of the predefined connection set, [`CobKind`];
//! - [`nmt`]: NMT commands and slave state machine, heartbeat producer and consumer;
//! - [`sdo`]: expedited SDO client and server with abort codes;
//! - [`od`]: object dictionary; [`pdo`]: PDO parameters, mapping, packing;
//! - [`sync`]: SYNC producer; [`emcy`]: emergency messages;
//! - [`cia402`]: the drive state machine, controlword/statusword, CSP objects;
//! - [`config`]: the network description (`config/canopen.toml`); [`profile`]: the objects,
//!   PDO plan, power-up dictionary and bring-up of this project's drives;
//! - [`busload`]: worst-case bus load of a frame set.
//!
//! ```
//! use canopen::{CanFrame, nmt::{self, NmtCommand}};
//! let start = nmt::command_frame(NmtCommand::Start, 0);
//! assert_eq!(start.to_string(), "000#0100");
//! assert_eq!(nmt::decode_command(&start), Ok((NmtCommand::Start, 0)));
//! # let _ = CanFrame::default();
//! ```
#![warn(missing_docs)]

pub mod busload;
pub mod cia402;
pub mod cob;
pub mod config;
pub mod emcy;
pub mod frame;
pub mod nmt;
pub mod od;
pub mod pdo;
pub mod profile;
pub mod sdo;
pub mod sync;

pub use cob::{CobKind, NodeId};
pub use frame::{BusFrame, CanFrame, ErrorFrame, FrameError};
