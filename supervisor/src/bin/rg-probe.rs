//! `rg-probe`: a diagnostic pipeline process.
//!
//! Publishes `ProbeSample`s at a fixed rate through the transport layer (so it heartbeats,
//! restarts and shuts down like every real process). Used by the supervisor's tests and
//! benchmarks, and by the default pipeline until the real processes exist. Fault switches
//! make it exit or crash on purpose.

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use shared_types::ProbeSample;
use transport::{Flow, Runtime};

/// Publishes ProbeSample messages at a fixed rate, as a supervised pipeline process.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Topic key (of the pipeline config) to publish on; none: heartbeat only.
    #[arg(long)]
    topic: Option<String>,
    /// Publish rate, Hz.
    #[arg(long, default_value_t = 50.0)]
    rate_hz: f64,
    /// Exit on purpose this long after start, milliseconds (crash-loop tests).
    #[arg(long)]
    exit_after_ms: Option<u64>,
    /// Exit code used with --exit-after-ms.
    #[arg(long, default_value_t = 3)]
    exit_code: u8,
    /// Append "start <start_count> <pid> <unix_ns>" to this file at every start, and
    /// "exit <start_count> <pid> <unix_ns>" before an exit on purpose.
    #[arg(long)]
    starts_log: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    transport::init_logging();
    let args = Args::parse();
    anyhow::ensure!(
        args.rate_hz > 0.0 && args.rate_hz.is_finite(),
        "--rate-hz must be positive, got {}",
        args.rate_hz
    );
    let start_count: u32 = std::env::var(transport::ENV_START_COUNT)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let log_event = |event: &str| -> anyhow::Result<()> {
        if let Some(path) = &args.starts_log {
            let mut f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path)
                .with_context(|| format!("opening {}", path.display()))?;
            writeln!(
                f,
                "{event} {start_count} {} {}",
                std::process::id(),
                shared_types::now_ns()
            )?;
        }
        Ok(())
    };
    log_event("start")?;
    let rt = Runtime::from_env("probe").context("joining the pipeline")?;
    let publisher = args
        .topic
        .as_deref()
        .map(|t| rt.publisher::<ProbeSample>(t))
        .transpose()
        .context("creating the publisher")?;
    let started = Instant::now();
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let send = |p: &transport::Publisher<ProbeSample>| {
        p.publish_with(|s| {
            s.header.stamp_ns = shared_types::now_ns();
            s.pid = std::process::id();
            s.start_count = start_count;
            s.monotonic_ns = monotonic_ns();
        })
    };
    // The first sample goes out at once (restart latency is measured to it).
    if let Some(p) = &publisher {
        send(p)?;
    }
    rt.run(&[], Some(period), |_, _| {
        if let Some(limit) = args.exit_after_ms
            && started.elapsed() >= Duration::from_millis(limit)
        {
            tracing::warn!(
                "exiting on purpose with code {} (--exit-after-ms)",
                args.exit_code
            );
            log_event("exit")?;
            std::process::exit(i32::from(args.exit_code));
        }
        if let Some(p) = &publisher {
            send(p)?;
        }
        Ok::<_, anyhow::Error>(Flow::Continue)
    })?;
    tracing::info!("terminated in order");
    Ok(())
}

/// `CLOCK_MONOTONIC`, nanoseconds.
fn monotonic_ns() -> u64 {
    let t = nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC).expect("monotonic clock");
    t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64
}
