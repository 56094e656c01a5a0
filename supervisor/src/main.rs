//! `supervisor`: runs the rescue-grasp pipeline and answers for it.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use supervisor::control::{self, Request};

/// Starts the processes of a pipeline file, restarts failed ones without disturbing the
/// others, and shuts the pipeline down in order.
///
/// Processes exchange data over iceoryx2 shared memory; each publishes a heartbeat the
/// supervisor watches. `supervisor status` and `supervisor stop` talk to a running
/// supervisor over its control socket (`[pipeline].control_socket`).
#[derive(Parser, Debug)]
#[command(version, about, long_about = None, after_help = "Logging: RUST_LOG (default info).\nExit codes: 0 orderly stop; 1 error; 3 a critical process failed and the pipeline was stopped.")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the pipeline in the foreground until `supervisor stop`, SIGTERM or Ctrl-C.
    Run {
        /// Pipeline file [default: config/pipeline.toml].
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Folder for the recorder's MCAP files.
        #[arg(long, default_value = "recordings")]
        recordings: PathBuf,
    },
    /// Show every process: pid, state, restarts, last exit, uptime, heartbeat age.
    Status {
        /// Pipeline file, for the control socket path [default: config/pipeline.toml].
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Control socket (overrides the config's).
        #[arg(long)]
        socket: Option<PathBuf>,
        /// Print a JSON array of objects (name, pid, state, restarts, last_exit, ...).
        #[arg(long)]
        json: bool,
    },
    /// Soak the pipeline under faults: runs `operator soak` (the binary beside this one)
    /// with these arguments, e.g. `supervisor soak --minutes 30 --seed 1`; see
    /// `operator soak --help` for every option and the report.
    #[command(disable_help_flag = true)]
    Soak {
        /// Arguments of `operator soak` (`--minutes M`, `--seed S`, `--faults ...`, `--help`).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// Stop the running pipeline in order and wait until it is down.
    Stop {
        /// Pipeline file, for the control socket path [default: config/pipeline.toml].
        #[arg(long, short)]
        config: Option<PathBuf>,
        /// Control socket (overrides the config's).
        #[arg(long)]
        socket: Option<PathBuf>,
    },
}

fn socket_path(config: Option<PathBuf>, socket: Option<PathBuf>) -> anyhow::Result<PathBuf> {
    if let Some(s) = socket {
        return Ok(s);
    }
    let path = config.unwrap_or_else(supervisor::default_config_path);
    let loaded = transport::LoadedConfig::load(&path)?;
    Ok(loaded.config.pipeline.control_socket_path())
}

fn main() -> ExitCode {
    transport::init_logging();
    match try_main() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("supervisor: error: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn try_main() -> anyhow::Result<ExitCode> {
    match Cli::parse().command {
        Command::Run { config, recordings } => {
            let config_path = config.unwrap_or_else(supervisor::default_config_path);
            let opts = supervisor::RunOptions {
                config_path,
                recordings,
            };
            match supervisor::run(opts) {
                Ok(()) => Ok(ExitCode::SUCCESS),
                Err(e @ supervisor::SupervisorError::CriticalFailure { .. }) => {
                    eprintln!("supervisor: {e}");
                    Ok(ExitCode::from(3))
                }
                Err(e) => Err(e.into()),
            }
        }
        Command::Status {
            config,
            socket,
            json,
        } => {
            let path = socket_path(config, socket)?;
            let resp = control::call(&path, &Request::Status)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&resp.processes)?);
            } else {
                print_table(&resp);
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Soak { args } => {
            let exe = std::env::current_exe().context("locating this binary")?;
            let op = exe
                .parent()
                .context("this binary's folder")?
                .join("operator");
            if !op.is_file() {
                // Built with this binary's profile, as the supervisor builds missing process
                // binaries (`build_missing`).
                let profile = match exe
                    .parent()
                    .and_then(|d| d.file_name())
                    .and_then(|n| n.to_str())
                {
                    Some("debug") => "dev".to_string(),
                    Some(p) => p.to_string(),
                    None => anyhow::bail!("cannot tell the build profile of {}", exe.display()),
                };
                eprintln!(
                    "supervisor: building the operator: cargo build --profile {profile} -p operator"
                );
                let ok = std::process::Command::new(
                    std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()),
                )
                .args(["build", "--profile", &profile, "-p", "operator"])
                .current_dir(env!("CARGO_MANIFEST_DIR"))
                .status()
                .context("running cargo")?;
                anyhow::ensure!(
                    ok.success() && op.is_file(),
                    "building the operator failed; build it with `cargo build --profile {profile} -p operator`"
                );
            }
            let status = std::process::Command::new(&op)
                .arg("soak")
                .args(&args)
                .status()
                .with_context(|| format!("running {}", op.display()))?;
            Ok(ExitCode::from(
                status.code().unwrap_or(1).clamp(0, 255) as u8
            ))
        }
        Command::Stop { config, socket } => {
            let path = socket_path(config, socket)?;
            control::call(&path, &Request::Stop).context("asking the supervisor to stop")?;
            // The socket disappears when the supervisor has finished its shutdown.
            let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
            while path.exists() && std::time::Instant::now() < deadline {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            anyhow::ensure!(
                !path.exists(),
                "the supervisor did not finish its shutdown within 60 s"
            );
            eprintln!("pipeline stopped");
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn print_table(resp: &control::Response) {
    println!("pipeline {}", resp.pipeline);
    println!(
        "{:<16} {:>8} {:<12} {:>8} {:>10} {:>10}  {:<22} DETAIL",
        "NAME", "PID", "STATE", "RESTARTS", "UPTIME", "HEARTBEAT", "LAST EXIT"
    );
    for p in &resp.processes {
        let pid = p.pid.map(|p| p.to_string()).unwrap_or_else(|| "-".into());
        let uptime = p
            .uptime_s
            .map(|s| format!("{s:.1} s"))
            .unwrap_or_else(|| "-".into());
        let hb = p
            .heartbeat_age_ms
            .map(|s| format!("{s:.0} ms"))
            .unwrap_or_else(|| "-".into());
        let name = if p.critical {
            format!("{}*", p.name)
        } else {
            p.name.clone()
        };
        println!(
            "{:<16} {:>8} {:<12} {:>8} {:>10} {:>10}  {:<22} {}",
            name,
            pid,
            p.state,
            p.restarts,
            uptime,
            hb,
            p.last_exit.as_deref().unwrap_or("-"),
            p.detail
        );
    }
    if resp.processes.iter().any(|p| p.critical) {
        println!("(* critical: its failure stops the pipeline)");
    }
}
