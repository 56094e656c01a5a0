//! Helpers for tests that run real processes on real shared memory.
//!
//! Each [`TestPipeline`] gets its own pipeline name, service prefix, iceoryx2 file prefix and
//! control socket, so parallel test runs (and a pipeline running on the same machine) never
//! see each other, and its shared-memory residue can be checked exactly.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

use crate::config::LoadedConfig;

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// A throw-away pipeline config in its own temporary folder.
#[derive(Debug)]
pub struct TestPipeline {
    /// Unique id of this test pipeline (letters and digits).
    pub id: String,
    /// Temporary folder holding the config (and anything else the test writes).
    pub dir: PathBuf,
    /// The written pipeline file.
    pub config_path: PathBuf,
}

impl TestPipeline {
    /// Writes a pipeline file with a unique `[pipeline]` section followed by `body` (topics,
    /// processes, `[supervisor]`). `tag` is a short letters-only name for the test.
    pub fn new(tag: &str, body: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let id = format!(
            "t{tag}{}x{}x{}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed),
            nanos % 1_000_000
        );
        let dir = std::env::temp_dir().join("rescue-grasp-tests").join(&id);
        std::fs::create_dir_all(&dir).expect("create test dir");
        let config_path = dir.join("pipeline.toml");
        let text = format!(
            "[pipeline]\nname = \"{id}\"\nservice_prefix = \"{id}\"\niox_prefix = \"{id}_\"\n\
             heartbeat_period_ms = 20\ncontrol_socket = \"{}\"\n\n{body}",
            dir.join("supervisor.sock").display()
        );
        std::fs::write(&config_path, text).expect("write test config");
        Self {
            id,
            dir,
            config_path,
        }
    }

    /// Loads the written config.
    pub fn load(&self) -> LoadedConfig {
        LoadedConfig::load(&self.config_path).expect("test config loads")
    }

    /// The iceoryx2 file prefix of this pipeline.
    pub fn iox_prefix(&self) -> String {
        format!("{}_", self.id)
    }

    /// Files of this pipeline left in `/dev/shm` and `/tmp/iceoryx2`.
    pub fn residue(&self) -> Vec<PathBuf> {
        crate::cleanup::residue(&self.load().config.pipeline)
    }

    /// The folder of the test.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }
}

impl Drop for TestPipeline {
    fn drop(&mut self) {
        // Leave nothing behind even when a test failed half-way.
        if let Ok(cfg) = LoadedConfig::load(&self.config_path) {
            let _ = crate::cleanup::remove_domain_if_unused(&cfg.config.pipeline);
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Runs `f` until it returns `Some`, or panics after `timeout` with `what`.
pub fn wait_for<T>(
    timeout: std::time::Duration,
    what: &str,
    mut f: impl FnMut() -> Option<T>,
) -> T {
    let deadline = std::time::Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
}

/// Whether `path` exists (for assertions with a readable message).
pub fn exists(path: &Path) -> bool {
    path.exists()
}

/// A binary of another workspace package (e.g. `supervisor`, `rg-probe`) in the same target
/// folder as the running test. `cargo test --workspace` builds every package's binaries
/// before running tests; when only one package is tested, the binary must have been built
/// before, and this says which command does it.
pub fn workspace_binary(name: &str, package: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target/<profile>
    let dir = exe
        .parent()
        .and_then(|d| {
            if d.ends_with("deps") {
                d.parent()
            } else {
                Some(d)
            }
        })
        .expect("target folder");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing: run `cargo build -p {package}` (or `cargo test --workspace`, which builds it) first",
        path.display()
    );
    path
}

/// A child process of a test, killed (and reaped) when dropped unless it has exited: a failing
/// test never leaves a process behind.
#[derive(Debug)]
pub struct ChildGuard(pub std::process::Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

impl TestPipeline {
    /// Starts `exe args` as process `name` of this pipeline (its environment names the
    /// pipeline file, the process name and start count 1), in `workdir`, stdout discarded.
    pub fn spawn(&self, name: &str, exe: &Path, args: &[&str], workdir: &Path) -> ChildGuard {
        let child = std::process::Command::new(exe)
            .args(args)
            .current_dir(workdir)
            .env(crate::ENV_PIPELINE_CONFIG, &self.config_path)
            .env(crate::ENV_PROCESS_NAME, name)
            .env(crate::ENV_START_COUNT, "1")
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {}: {e}", exe.display()));
        ChildGuard(child)
    }
}
