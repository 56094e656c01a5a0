//! Harness: a real `supervisor run` process on a throw-away pipeline file.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use supervisor::control::{self, ProcessStatus, Request};
use transport::testing::{TestPipeline, wait_for};

/// The probe binary built with this package.
pub const PROBE: &str = env!("CARGO_BIN_EXE_rg-probe");
/// The supervisor binary.
pub const SUPERVISOR: &str = env!("CARGO_BIN_EXE_supervisor");

/// A supervisor running a test pipeline; killed (with its children) on drop.
pub struct Sup {
    pub tp: TestPipeline,
    child: Option<Child>,
    pub log: PathBuf,
}

impl Sup {
    /// Writes the pipeline (`body` = topics, processes; a fast `[supervisor]` section is
    /// added unless `body` has one) and starts `supervisor run` on it.
    pub fn start(tag: &str, body: &str) -> Self {
        let mut text = String::new();
        if !body.contains("[supervisor]") {
            text.push_str(
                "[supervisor]\ntick_ms = 5\nshutdown_grace_ms = 1000\nstartup_timeout_ms = 5000\n\
                 heartbeat_deadline_ms = 500\nbuild_missing = false\n\n",
            );
        }
        text.push_str(body);
        let tp = TestPipeline::new(tag, &text);
        let log = tp.path("supervisor.log");
        let out = std::fs::File::create(&log).unwrap();
        let child = Command::new(SUPERVISOR)
            .args(["run", "--config"])
            .arg(&tp.config_path)
            .arg("--recordings")
            .arg(tp.path("recordings"))
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .unwrap();
        let sup = Self {
            tp,
            child: Some(child),
            log,
        };
        wait_for(Duration::from_secs(20), "control socket", || {
            sup.try_status()
        });
        sup
    }

    pub fn socket(&self) -> PathBuf {
        self.tp.load().config.pipeline.control_socket_path()
    }

    pub fn try_status(&self) -> Option<Vec<ProcessStatus>> {
        control::call(&self.socket(), &Request::Status)
            .ok()
            .map(|r| r.processes)
    }

    pub fn status(&self) -> Vec<ProcessStatus> {
        self.try_status()
            .unwrap_or_else(|| panic!("supervisor does not answer; log:\n{}", self.log_text()))
    }

    pub fn process(&self, name: &str) -> ProcessStatus {
        self.status()
            .into_iter()
            .find(|p| p.name == name)
            .expect("process in status")
    }

    /// Waits until `name` satisfies `pred`.
    pub fn wait_process(
        &self,
        name: &str,
        timeout: Duration,
        what: &str,
        pred: impl Fn(&ProcessStatus) -> bool,
    ) -> ProcessStatus {
        let deadline = Instant::now() + timeout;
        loop {
            let p = self.process(name);
            if pred(&p) {
                return p;
            }
            if Instant::now() > deadline {
                panic!(
                    "timed out waiting for {name} to be {what}; last status {p:?}\nlog:\n{}",
                    self.log_text()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    pub fn wait_running(&self, name: &str) -> ProcessStatus {
        self.wait_process(name, Duration::from_secs(20), "running", |p| {
            p.state == "running"
        })
    }

    pub fn pid_of(&self, name: &str) -> Pid {
        Pid::from_raw(self.wait_running(name).pid.expect("running has a pid"))
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    pub fn signal(&self, sig: Signal) {
        kill(Pid::from_raw(self.child.as_ref().unwrap().id() as i32), sig).unwrap();
    }

    /// Waits for the supervisor to exit.
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let child = self.child.as_mut().unwrap();
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                self.child = None;
                return status;
            }
            if Instant::now() > deadline {
                panic!(
                    "supervisor did not exit within {timeout:?}; log:\n{}",
                    self.log_text()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// `supervisor stop --config ...` as a user would run it.
    pub fn stop_cli(&mut self) -> (std::process::Output, ExitStatus) {
        let out = Command::new(SUPERVISOR)
            .args(["stop", "--config"])
            .arg(&self.tp.config_path)
            .output()
            .unwrap();
        let status = self.wait_exit(Duration::from_secs(20));
        (out, status)
    }
}

impl Drop for Sup {
    fn drop(&mut self) {
        if let Some(child) = self.child.as_mut() {
            let pid = Pid::from_raw(child.id() as i32);
            let _ = kill(pid, Signal::SIGTERM);
            let deadline = Instant::now() + Duration::from_secs(10);
            while child.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// A `[[process]]` entry running the probe.
pub fn probe(name: &str, extra: &str) -> String {
    format!("[[process]]\nname = \"{name}\"\nbinary = \"{PROBE}\"\n{extra}\n")
}

/// Samples received on one topic: (pid, start_count, sequence).
#[derive(Debug, Default)]
pub struct Stream {
    pub samples: Vec<(u32, u32, u64)>,
}

impl Stream {
    pub fn drain(&mut self, sub: &transport::Subscriber<shared_types::ProbeSample>) {
        while let Some(s) = sub.receive().unwrap() {
            self.samples.push((s.pid, s.start_count, s.header.sequence));
        }
    }

    /// Sequence gaps within each publisher instance (keyed by pid).
    pub fn gaps(&self) -> u64 {
        let mut gaps = 0;
        for w in self.samples.windows(2) {
            let (a, b) = (w[0], w[1]);
            if a.0 == b.0 && b.2 != a.2 + 1 {
                gaps += b.2.saturating_sub(a.2 + 1).max(1);
            }
        }
        gaps
    }

    pub fn pids(&self) -> Vec<u32> {
        let mut p: Vec<u32> = self.samples.iter().map(|s| s.0).collect();
        p.dedup();
        p
    }
}
