//! The recorder of rescue-grasp: every topic of the pipeline to MCAP.
//!
//! - [`writer`]: a recording — one raw channel per topic whose schema fully describes the
//!   message layout (so any language can decode it), Foxglove channels next to it
//!   ([`foxglove_out`]), chunks closed by size and at least every second, rotation, drop
//!   counts in the metadata, a clean stop on a full disk.
//! - [`info`], [`repair`]: summarise any MCAP file; rewrite an unfinished one as a valid,
//!   indexed file. Both read through [`scan`], which reports exactly where a damaged file
//!   stops being readable.
//! - [`replay`]: the messages of a recording in order, with their timing, for republishing.
//!
//! The library knows nothing of iceoryx2; `main.rs` wires it to the pipeline.
#![warn(missing_docs)]

pub mod config;
pub mod foxglove_out;
pub mod info;
pub mod repair;
pub mod replay;
pub mod scan;
pub mod writer;
