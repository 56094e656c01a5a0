//! `arm_driver`: drives the arm's CANopen (CiA 402) joint drives and the gripper.
//!
//! [`driver::Driver`] holds the whole protocol side on plain data: bring-up of every drive
//! (NMT, SDO configuration of CSP mode and the PDO mapping, the CiA 402 enable sequence),
//! the SYNC cycle (interpolated trajectory setpoints out in RPDOs, joint states in from
//! TPDOs), the limit checks before anything is sent, and the safety reactions (quick stop
//! on heartbeat loss, EMCY, error frames, operator abort, shutdown). [`trajectory`] checks
//! and samples trajectories. `main.rs` wires it to a [`canbus::CanBus`] and the pipeline.
#![warn(missing_docs)]

pub mod config;
pub mod driver;
pub mod trajectory;
