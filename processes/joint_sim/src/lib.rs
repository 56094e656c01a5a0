//! `joint_sim`: simulated CiA 402 drives of the arm and the gripper on a CAN bus.
//!
//! Every drive of `config/canopen.toml` becomes a [`drive::SimDrive`]: NMT slave with
//! boot-up, heartbeat producer (period from 0x1017), SDO server that checks writes like a
//! drive (PDO rules, supported modes, read-only objects), RPDOs applied and TPDOs sent at
//! SYNC, the CiA 402 power state machine, cyclic synchronous position tracking with
//! velocity and acceleration limits (first- or second-order model), following error and
//! RPDO time-out detection with EMCY. Faults are injected from the config, the command line
//! or at run time over a Unix datagram socket ([`control`]).
//!
//! The library has no I/O: [`sim::Simulator`] takes frames and times and returns frames;
//! `main.rs` wires it to a [`canbus::CanBus`] and the pipeline.
#![warn(missing_docs)]

pub mod config;
pub mod control;
pub mod drive;
pub mod sim;
