//! The transport layer of the rescue-grasp processes.
//!
//! Everything a process needs to take part in the pipeline, so that its `main` is a short
//! loop over plain algorithm code:
//!
//! - [`config`]: the pipeline file, with topics and QoS defined once;
//! - [`Runtime`]: the iceoryx2 node, typed [`Publisher`]s and [`Subscriber`]s by topic key,
//!   the heartbeat to the supervisor (`health/<name>`), an event-driven [`Runtime::run`] loop
//!   (iceoryx2 WaitSet) and an orderly exit on SIGTERM/SIGINT;
//! - [`cleanup`]: removal of a dead process's iceoryx2 resources and the residue check used
//!   after shutdown.
//!
//! Payloads are written in place into loaned shared memory ([`Publisher::loan`]); a megabyte
//! depth frame is never built on the stack or copied.
//!
//! ```no_run
//! use shared_types::ProbeSample;
//! use transport::{Flow, Runtime};
//!
//! # fn main() -> anyhow::Result<()> {
//! let rt = Runtime::from_env("probe")?;
//! let out = rt.publisher::<ProbeSample>("probe")?;
//! rt.run(&[], Some(std::time::Duration::from_millis(33)), |_rt, _wake| {
//!     out.publish_with(|s| s.pid = std::process::id())?;
//!     Ok::<_, anyhow::Error>(Flow::Continue)
//! })?;
//! # Ok(())
//! # }
//! ```
#![warn(missing_docs)]

pub mod cleanup;
pub mod config;
mod error;
mod ports;
mod runtime;
pub mod service;
pub mod testing;

pub use config::{ConfigError, LoadedConfig, PipelineConfig, ProcessSpec, TopicConfig};
pub use error::TransportError;
pub use ports::{Input, Loan, Publisher, Sample, Subscriber, open_publisher, open_subscriber};
pub use runtime::{ExitReason, Flow, Runtime, Wake, install_signal_handling, shutdown_requested};

/// Sets up `tracing` output for a process: stderr, `RUST_LOG` filter (default `info`),
/// colours only on a terminal (under the supervisor, output goes through a pipe).
pub fn init_logging() {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
}

/// Restores the default SIGPIPE action, so that a command-line tool whose output is piped
/// into `head` ends quietly like any Unix tool instead of panicking in `println!`.
pub fn default_sigpipe() {
    // SAFETY: resetting a signal disposition to its default has no preconditions.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// The iceoryx2 service flavour of the pipeline: inter-process, shared memory.
pub type IoxService = iceoryx2::service::ipc::Service;

/// Environment variable with the path of the pipeline file (set by the supervisor for each
/// child; default `config/pipeline.toml`).
pub const ENV_PIPELINE_CONFIG: &str = "RG_PIPELINE_CONFIG";
/// Environment variable with the process's name in the pipeline file.
pub const ENV_PROCESS_NAME: &str = "RG_PROCESS_NAME";
/// Environment variable with how often the supervisor has started this process (1 = first).
pub const ENV_START_COUNT: &str = "RG_START_COUNT";
/// Environment variable with the recordings folder (`supervisor run --recordings`).
pub const ENV_RECORDINGS_DIR: &str = "RG_RECORDINGS_DIR";

/// The iceoryx2 config of a pipeline: iceoryx2's defaults with the pipeline's file prefix.
pub fn iox_config(
    pipeline: &config::PipelineSection,
) -> Result<iceoryx2::config::Config, TransportError> {
    use iceoryx2::prelude::{FileName, SemanticString};
    let mut cfg = iceoryx2::config::Config::default();
    cfg.global.prefix =
        FileName::new(pipeline.iox_prefix.as_bytes()).map_err(|e| TransportError::Node {
            message: format!(
                "iox_prefix {:?} is not a valid file name: {e:?}",
                pipeline.iox_prefix
            ),
        })?;
    Ok(cfg)
}

/// Creates an iceoryx2 node named `name` for the pipeline.
pub fn create_node(
    pipeline: &config::PipelineSection,
    name: &str,
) -> Result<iceoryx2::node::Node<IoxService>, TransportError> {
    use iceoryx2::prelude::*;
    let cfg = iox_config(pipeline)?;
    let node_name: NodeName = name.try_into().map_err(|e| TransportError::Node {
        message: format!("node name {name:?}: {e:?}"),
    })?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&cfg)
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<IoxService>()
        .map_err(|e| TransportError::Node {
            message: format!("cannot create node {name:?}: {e:?}"),
        })
}
