//! Finding, building and spawning process binaries.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use nix::unistd::Pid;
use transport::ProcessSpec;

/// Where binaries are looked up: the configured `bin_dir`, else the supervisor's own folder,
/// then `PATH`.
#[derive(Debug, Clone)]
pub struct BinarySearch {
    /// Folder of the pipeline file (relative binary paths start there).
    pub config_dir: PathBuf,
    /// Folders tried in order for a bare binary name.
    pub dirs: Vec<PathBuf>,
}

impl BinarySearch {
    /// The search order for a pipeline.
    pub fn new(config_dir: &Path, bin_dir: Option<&Path>) -> Self {
        let mut dirs = Vec::new();
        match bin_dir {
            Some(d) if d.is_relative() => dirs.push(config_dir.join(d)),
            Some(d) => dirs.push(d.to_path_buf()),
            None => {
                if let Some(d) = std::env::current_exe()
                    .ok()
                    .and_then(|e| e.parent().map(Path::to_path_buf))
                {
                    dirs.push(d);
                }
            }
        }
        if let Some(path) = std::env::var_os("PATH") {
            dirs.extend(std::env::split_paths(&path));
        }
        Self {
            config_dir: config_dir.to_path_buf(),
            dirs,
        }
    }

    /// The executable for `binary`, or a message saying where it was looked for.
    pub fn resolve(&self, binary: &str) -> Result<PathBuf, String> {
        if binary.contains('/') {
            let p = Path::new(binary);
            let p = if p.is_relative() {
                self.config_dir.join(p)
            } else {
                p.to_path_buf()
            };
            return if is_executable(&p) {
                Ok(p)
            } else {
                Err(format!(
                    "binary {} does not exist or is not executable",
                    p.display()
                ))
            };
        }
        self.dirs
            .iter()
            .map(|d| d.join(binary))
            .find(|p| is_executable(p))
            .ok_or_else(|| {
                format!(
                    "binary `{binary}` not found in {}",
                    self.dirs
                        .iter()
                        .take(3)
                        .map(|d| d.display().to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                        + if self.dirs.len() > 3 { " or PATH" } else { "" }
                )
            })
    }
}

fn is_executable(p: &Path) -> bool {
    std::fs::metadata(p)
        .map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        .unwrap_or(false)
}

/// When running under `cargo run` (cargo sets `CARGO` and `CARGO_MANIFEST_DIR`), builds the
/// packages of the missing binaries with the same profile as the supervisor, showing cargo's
/// progress. Returns whether a build ran. Must run before the reaper thread starts.
pub fn build_missing(packages: &[String]) -> Result<bool, String> {
    if packages.is_empty() {
        return Ok(false);
    }
    let (Some(cargo), Some(manifest_dir)) = (
        std::env::var_os("CARGO"),
        std::env::var_os("CARGO_MANIFEST_DIR"),
    ) else {
        return Ok(false);
    };
    let profile_dir = std::env::current_exe()
        .ok()
        .and_then(|e| {
            e.parent()
                .and_then(|p| p.file_name())
                .map(|n| n.to_string_lossy().into_owned())
        })
        .unwrap_or_else(|| "debug".into());
    let profile = if profile_dir == "debug" {
        "dev".to_string()
    } else {
        profile_dir
    };
    let mut cmd = Command::new(cargo);
    cmd.current_dir(manifest_dir)
        .args(["build", "--profile", &profile]);
    for p in packages {
        cmd.args(["-p", p]);
    }
    tracing::info!(
        "building missing process binaries: cargo build --profile {profile} -p {}",
        packages.join(" -p ")
    );
    let status = cmd.status().map_err(|e| format!("cannot run cargo: {e}"))?;
    if status.success() {
        Ok(true)
    } else {
        Err(format!(
            "cargo build of {} failed: {status}",
            packages.join(", ")
        ))
    }
}

/// Spawns one process instance: own process group (so a terminal's Ctrl-C reaches only the
/// supervisor, which then stops the pipeline in order), SIGTERM if the supervisor dies,
/// stdout and stderr forwarded line by line with a `name |` prefix.
pub fn spawn(
    spec: &ProcessSpec,
    binary: &Path,
    env: &BTreeMap<String, String>,
    workdir: &Path,
) -> std::io::Result<Pid> {
    let mut cmd = Command::new(binary);
    cmd.args(&spec.args)
        .envs(env)
        .envs(&spec.env)
        .current_dir(workdir)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0);
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = cmd.spawn()?;
    let pid = Pid::from_raw(child.id() as i32);
    for (stream, is_err) in [
        (
            child
                .stdout
                .take()
                .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
            false,
        ),
        (
            child
                .stderr
                .take()
                .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
            true,
        ),
    ] {
        let Some(stream) = stream else { continue };
        let name = spec.name.clone();
        let _ = std::thread::Builder::new()
            .name(format!("out-{name}"))
            .spawn(move || forward(stream, &name, is_err));
    }
    // The child is reaped by the reaper thread; dropping `Child` neither waits nor kills.
    drop(child);
    Ok(pid)
}

fn forward(stream: Box<dyn std::io::Read + Send>, name: &str, is_err: bool) {
    let reader = BufReader::new(stream);
    for line in reader.split(b'\n') {
        let Ok(line) = line else { return };
        let text = String::from_utf8_lossy(&line);
        if is_err {
            let _ = writeln!(std::io::stderr().lock(), "{name:>14} | {text}");
        } else {
            let _ = writeln!(std::io::stdout().lock(), "{name:>14} | {text}");
        }
    }
}
