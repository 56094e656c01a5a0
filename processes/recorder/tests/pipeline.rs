//! The recorder as a pipeline process under the supervisor: a recording replayed into a
//! second recorder is identical; a SIGKILLed recorder leaves a file readable up to its last
//! chunk that repair makes valid; a full disk stops recording while the pipeline runs on.

mod common;

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{Scratch, python_check};
use transport::testing::{TestPipeline, wait_for, workspace_binary};

const RECORDER: &str = env!("CARGO_BIN_EXE_recorder");

struct Supervisor {
    child: Child,
    socket: PathBuf,
    log: PathBuf,
}

impl Supervisor {
    fn start(tp: &TestPipeline, recordings: &Path) -> Self {
        let log = tp.path("supervisor.log");
        let out = std::fs::File::create(&log).unwrap();
        let child = Command::new(workspace_binary("supervisor", "supervisor"))
            .args(["run", "--config"])
            .arg(&tp.config_path)
            .arg("--recordings")
            .arg(recordings)
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .stdin(Stdio::null())
            .spawn()
            .unwrap();
        let socket = tp.load().config.pipeline.control_socket_path();
        let s = Self { child, socket, log };
        wait_for(Duration::from_secs(20), "supervisor control socket", || {
            s.status_of("recorder")
        });
        s
    }

    fn status_of(&self, name: &str) -> Option<supervisor_status::Row> {
        supervisor_status::get(&self.socket, name)
    }

    fn wait(
        &self,
        name: &str,
        what: &str,
        pred: impl Fn(&supervisor_status::Row) -> bool,
    ) -> supervisor_status::Row {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(r) = self.status_of(name).filter(|r| pred(r)) {
                return r;
            }
            assert!(
                Instant::now() < deadline,
                "{name} never became {what}; log:\n{}",
                std::fs::read_to_string(&self.log).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn stop(mut self) {
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.child.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        )
        .unwrap();
        let status = self.child.wait().unwrap();
        assert!(
            status.success(),
            "supervisor: {status}; log:\n{}",
            std::fs::read_to_string(&self.log).unwrap_or_default()
        );
    }
}

impl Drop for Supervisor {
    /// After a failed assertion: an orderly stop first, so that nothing is left in shared
    /// memory, SIGKILL only if that hangs.
    fn drop(&mut self) {
        let pid = nix::unistd::Pid::from_raw(self.child.id() as i32);
        let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
        let deadline = Instant::now() + Duration::from_secs(10);
        while self.child.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `supervisor status --json`, parsed.
mod supervisor_status {
    use std::path::Path;

    #[derive(Debug, Clone)]
    pub struct Row {
        pub pid: Option<i64>,
        pub state: String,
        pub detail: String,
        pub health: Option<String>,
    }

    pub fn get(socket: &Path, name: &str) -> Option<Row> {
        let out = std::process::Command::new(transport::testing::workspace_binary(
            "supervisor",
            "supervisor",
        ))
        .args(["status", "--json", "--socket"])
        .arg(socket)
        .output()
        .ok()?;
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
        let p = v.as_array()?.iter().find(|p| p["name"] == name)?;
        Some(Row {
            pid: p["pid"].as_i64(),
            state: p["state"].as_str()?.to_string(),
            detail: p["detail"].as_str().unwrap_or_default().to_string(),
            health: p["health"].as_str().map(str::to_string),
        })
    }
}

fn pipeline(tag: &str, probe_rate: u32, recorder_args: &str, with_probe: bool) -> TestPipeline {
    let probe = workspace_binary("rg-probe", "supervisor");
    let mut body = String::from(
        "[supervisor]\ntick_ms = 5\nshutdown_grace_ms = 3000\nbuild_missing = false\n\n\
         [topics.probe]\ntype = \"rescue_grasp/ProbeSample/v1\"\nsubscriber_buffer = 256\n\n",
    );
    if with_probe {
        body.push_str(&format!(
            "[[process]]\nname = \"probe\"\nbinary = \"{}\"\nargs = [\"--topic\", \"probe\", \"--rate-hz\", \"{probe_rate}\"]\npublishes = [\"probe\"]\n\n",
            probe.display()
        ));
    }
    body.push_str(&format!(
        "[[process]]\nname = \"recorder\"\nbinary = \"{RECORDER}\"\nargs = [{recorder_args}]\n"
    ));
    TestPipeline::new(tag, &body)
}

fn mcap_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|r| {
            r.flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// The raw messages of one topic: wire bytes in file order.
fn raw_messages(file: &Path, topic: &str) -> Vec<Vec<u8>> {
    let map = std::fs::read(file).unwrap();
    let (channels, _) = recorder::replay::channels(&map, file).unwrap();
    let wanted: Vec<_> = channels.into_iter().filter(|c| c.topic == topic).collect();
    assert_eq!(wanted.len(), 1, "{topic} in {}", file.display());
    let mut out = Vec::new();
    recorder::replay::for_each_message(&map, &wanted, |m| {
        out.push(m.data.to_vec());
        ControlFlow::Continue(())
    });
    out
}

#[test]
fn a_recording_replayed_into_a_second_recorder_is_identical() {
    let rec1 = Scratch::new("rec1");
    let tp1 = pipeline("recone", 100, "", true);
    let sup = Supervisor::start(&tp1, &rec1.0);
    sup.wait("recorder", "running", |r| r.state == "running");
    sup.wait("probe", "running", |r| r.state == "running");
    std::thread::sleep(Duration::from_millis(1500));
    sup.stop();
    let files = mcap_files(&rec1.0);
    assert_eq!(files.len(), 1, "{files:?}");
    let info = recorder::info::info(&files[0]).unwrap();
    assert!(info.summary_present);
    let n = info.per_topic_counts["/probe"];
    assert!(n >= 50, "{info:?}");
    assert!(
        info.per_topic_counts["/health/probe"] > 5 && info.per_topic_counts["/health/recorder"] > 5
    );
    python_check(&[files[0].to_str().unwrap()]);

    // A second pipeline with only a recorder; replay the first file into it.
    let rec2 = Scratch::new("rec2");
    let tp2 = pipeline("rectwo", 100, "", false);
    let sup2 = Supervisor::start(&tp2, &rec2.0);
    sup2.wait("recorder", "running", |r| r.state == "running");
    let out = Command::new(RECORDER)
        .args(["replay", "--speed", "4"])
        .arg(&files[0])
        .env(transport::ENV_PIPELINE_CONFIG, &tp2.config_path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "replay failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains(&format!("{n} messages")),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    // Let the second recorder write the last chunk, then stop it.
    std::thread::sleep(Duration::from_millis(300));
    sup2.stop();
    let files2 = mcap_files(&rec2.0);
    assert_eq!(files2.len(), 1);
    let a = raw_messages(&files[0], "/probe");
    let b = raw_messages(&files2[0], "/probe");
    assert_eq!(a.len(), b.len(), "same message count");
    assert!(a == b, "identical payload bytes");
    let info2 = recorder::info::info(&files2[0]).unwrap();
    let topics1: Vec<_> = info
        .topics
        .iter()
        .map(|t| &t.topic)
        .filter(|t| !t.starts_with("/health"))
        .collect();
    let topics2: Vec<_> = info2
        .topics
        .iter()
        .map(|t| &t.topic)
        .filter(|t| !t.starts_with("/health"))
        .collect();
    assert_eq!(
        topics1, topics2,
        "same data topics (heartbeats are live-only)"
    );
}

#[test]
fn a_sigkilled_recorder_leaves_a_file_readable_to_its_last_chunk_and_repair_makes_it_valid() {
    let rec = Scratch::new("kill");
    let cfg = rec.0.join("recorder.toml");
    std::fs::write(&cfg, "chunk_max_age_ms = 200\n").unwrap();
    let tp = pipeline(
        "reckill",
        200,
        &format!("\"--config\", \"{}\"", cfg.display()),
        true,
    );
    let sup = Supervisor::start(&tp, &rec.0);
    let r = sup.wait("recorder", "running", |r| {
        r.state == "running" && r.pid.is_some()
    });
    std::thread::sleep(Duration::from_millis(1200));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(r.pid.unwrap() as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    // The supervisor restarts it into a new file; the killed one stays as it was.
    sup.wait("recorder", "restarted", |x| {
        x.state == "running" && x.pid != r.pid
    });
    let files = wait_for(
        Duration::from_secs(10),
        "the restarted recorder's new file",
        || {
            let f = mcap_files(&rec.0);
            (f.len() >= 2).then_some(f)
        },
    );
    let killed = &files[0];
    let data = std::fs::read(killed).unwrap();
    let mut n = 0;
    let end = recorder::scan::scan(&data, |_, rec| {
        if let mcap::records::Record::Message { .. } = rec {
            n += 1;
        }
        ControlFlow::Continue(())
    });
    assert!(!end.finished, "a killed recording is unfinished");
    assert!(n > 100, "messages of the closed chunks are readable: {n}");
    let err = recorder::info::info(killed).unwrap_err().to_string();
    assert!(err.contains("recorder repair"), "{err}");
    let fixed = rec.0.join("fixed.mcap");
    let out = Command::new(RECORDER)
        .args(["repair", "--json", "--out"])
        .arg(&fixed)
        .arg(killed)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["messages"].as_u64().unwrap(), n as u64);
    let info = recorder::info::info(&fixed).unwrap();
    assert!(info.summary_present && info.message_count == n as u64);
    python_check(&[fixed.to_str().unwrap()]);
    sup.stop();
}

#[test]
fn a_full_disk_stops_recording_with_a_clear_health_error_and_the_pipeline_runs_on() {
    let rec = Scratch::new("disk");
    let mnt = rec.0.join("tmpfs");
    std::fs::create_dir_all(&mnt).unwrap();
    let ok = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=192k", "tmpfs"])
        .arg(&mnt)
        .status()
        .unwrap();
    assert!(
        ok.success(),
        "this test mounts a small tmpfs and needs root (CAP_SYS_ADMIN)"
    );
    struct Unmount(PathBuf);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(&self.0).status();
        }
    }
    let _guard = Unmount(mnt.clone());
    let cfg = rec.0.join("recorder.toml");
    std::fs::write(&cfg, "chunk_max_age_ms = 50\ncompression = \"none\"\n").unwrap();
    let tp = pipeline(
        "recfull",
        1000,
        &format!("\"--config\", \"{}\"", cfg.display()),
        true,
    );
    let sup = Supervisor::start(&tp, &mnt);
    let probe = sup.wait("probe", "running", |r| r.state == "running");
    let r = sup.wait("recorder", "faulted by the full disk", |r| {
        r.detail.contains("disk full")
    });
    assert_eq!(r.health.as_deref(), Some("faulted"), "{r:?}");
    assert_eq!(
        r.state, "running",
        "the recorder process keeps running: {r:?}"
    );
    std::thread::sleep(Duration::from_millis(300));
    let p = sup.status_of("probe").unwrap();
    assert_eq!(
        (p.state.as_str(), p.pid),
        ("running", probe.pid),
        "the pipeline is unaffected"
    );
    sup.stop();
}
