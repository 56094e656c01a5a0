//! The supervisor on real processes and real shared memory: restarts after SIGKILL and
//! hangs, crash-loop back-off, fault isolation, shutdown without residue, bad input.

mod common;

use std::time::{Duration, Instant};

use common::{PROBE, SUPERVISOR, Stream, Sup, probe};
use nix::sys::signal::{Signal, kill};
use shared_types::ProbeSample;
use transport::Runtime;

const TOPICS: &str = r#"
[topics.pa]
type = "rescue_grasp/ProbeSample/v1"
subscriber_buffer = 256
[topics.pb]
type = "rescue_grasp/ProbeSample/v1"
subscriber_buffer = 256
[topics.pc]
type = "rescue_grasp/ProbeSample/v1"
subscriber_buffer = 256
"#;

fn three_probes(b_extra: &str) -> String {
    format!(
        "{TOPICS}{}{}{}",
        probe(
            "a",
            "args = [\"--topic\", \"pa\", \"--rate-hz\", \"100\"]\npublishes = [\"pa\"]"
        ),
        probe(
            "b",
            &format!(
                "args = [\"--topic\", \"pb\", \"--rate-hz\", \"100\"]\npublishes = [\"pb\"]\n{b_extra}"
            )
        ),
        probe(
            "c",
            "args = [\"--topic\", \"pc\", \"--rate-hz\", \"100\"]\npublishes = [\"pc\"]"
        ),
    )
}

/// Reads the three streams for `d`, or until `until` holds.
fn observe(
    subs: &[&transport::Subscriber<ProbeSample>; 3],
    streams: &mut [Stream; 3],
    d: Duration,
    mut until: impl FnMut(&[Stream; 3]) -> bool,
) {
    let deadline = Instant::now() + d;
    while Instant::now() < deadline {
        for (s, st) in subs.iter().zip(streams.iter_mut()) {
            st.drain(s);
        }
        if until(streams) {
            return;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn assert_undisturbed(name: &str, st: &Stream, pid_before: i32) {
    assert!(
        st.samples.len() > 20,
        "{name}: too few samples: {}",
        st.samples.len()
    );
    assert_eq!(st.pids(), vec![pid_before as u32], "{name} kept its pid");
    assert_eq!(st.gaps(), 0, "{name}: sequence gap in {:?}", st.samples);
}

#[test]
fn sigkill_restarts_only_that_process_and_other_streams_have_no_gap() {
    let sup = Sup::start("kill", &three_probes(""));
    let rt = Runtime::new(sup.tp.load(), "observer").unwrap();
    let (sa, sb, sc) = (
        rt.subscriber::<ProbeSample>("pa").unwrap(),
        rt.subscriber::<ProbeSample>("pb").unwrap(),
        rt.subscriber::<ProbeSample>("pc").unwrap(),
    );
    let subs = [&sa, &sb, &sc];
    let (pa, pb, pc) = (sup.pid_of("a"), sup.pid_of("b"), sup.pid_of("c"));
    let mut streams: [Stream; 3] = Default::default();
    observe(&subs, &mut streams, Duration::from_millis(300), |_| false);

    kill(pb, Signal::SIGKILL).unwrap();
    // Until b's new instance publishes, then a little longer.
    observe(&subs, &mut streams, Duration::from_secs(20), |st| {
        st[1]
            .samples
            .last()
            .is_some_and(|s| s.0 != pb.as_raw() as u32)
    });
    observe(&subs, &mut streams, Duration::from_millis(300), |_| false);

    let b = sup.wait_running("b");
    assert_ne!(b.pid, Some(pb.as_raw()), "b has a new pid");
    assert_eq!(b.restarts, 1);
    assert_eq!(b.last_exit.as_deref(), Some("signal SIGKILL"));
    assert_eq!(sup.process("a").pid, Some(pa.as_raw()));
    assert_eq!(sup.process("c").pid, Some(pc.as_raw()));
    assert_eq!(
        (sup.process("a").restarts, sup.process("c").restarts),
        (0, 0)
    );
    assert_undisturbed("a", &streams[0], pa.as_raw());
    assert_undisturbed("c", &streams[2], pc.as_raw());
    // b's new instance: second start, sequence from 0 again.
    let new_b: Vec<_> = streams[1]
        .samples
        .iter()
        .filter(|s| s.0 != pb.as_raw() as u32)
        .collect();
    assert_eq!(
        new_b.first().map(|s| (s.1, s.2)),
        Some((2, 0)),
        "b restarted: start 2, seq 0"
    );
    assert_eq!(streams[1].gaps(), 0);
}

#[test]
fn sigstop_is_caught_by_the_heartbeat_deadline_and_restarted() {
    let sup = Sup::start("stop", &three_probes("heartbeat_deadline_ms = 300"));
    let rt = Runtime::new(sup.tp.load(), "observer").unwrap();
    let (sa, sb, sc) = (
        rt.subscriber::<ProbeSample>("pa").unwrap(),
        rt.subscriber::<ProbeSample>("pb").unwrap(),
        rt.subscriber::<ProbeSample>("pc").unwrap(),
    );
    let subs = [&sa, &sb, &sc];
    let (pa, pb, pc) = (sup.pid_of("a"), sup.pid_of("b"), sup.pid_of("c"));
    let mut streams: [Stream; 3] = Default::default();
    observe(&subs, &mut streams, Duration::from_millis(200), |_| false);

    let stopped_at = Instant::now();
    kill(pb, Signal::SIGSTOP).unwrap();
    observe(&subs, &mut streams, Duration::from_secs(20), |st| {
        st[1]
            .samples
            .last()
            .is_some_and(|s| s.0 != pb.as_raw() as u32)
    });
    let recovered = stopped_at.elapsed();
    let b = sup.wait_running("b");
    assert_ne!(b.pid, Some(pb.as_raw()));
    assert_eq!(b.restarts, 1);
    assert!(
        recovered >= Duration::from_millis(300),
        "not before the deadline: {recovered:?}"
    );
    assert!(
        sup.log_text().contains("heartbeat missed"),
        "{}",
        sup.log_text()
    );
    observe(&subs, &mut streams, Duration::from_millis(200), |_| false);
    assert_undisturbed("a", &streams[0], pa.as_raw());
    assert_undisturbed("c", &streams[2], pc.as_raw());
}

#[test]
fn crash_loop_backs_off_then_ends_failed_while_the_supervisor_and_others_stay_up() {
    let starts = std::env::temp_dir().join(format!("rg-crashloop-{}.log", std::process::id()));
    let _ = std::fs::remove_file(&starts);
    let body = format!(
        "{TOPICS}{}{}",
        probe("a", "args = [\"--topic\", \"pa\"]\npublishes = [\"pa\"]"),
        probe(
            "crashy",
            &format!(
                "args = [\"--exit-after-ms\", \"40\", \"--exit-code\", \"3\", \"--starts-log\", \"{}\"]\n\
                 restart = {{ policy = \"on-failure\", initial_backoff_ms = 25, max_backoff_ms = 2000, max_restarts = 4, window_s = 60 }}",
                starts.display()
            )
        ),
    );
    let sup = Sup::start("loop", &body);
    let pa = sup.pid_of("a");
    let crashy = sup.wait_process("crashy", Duration::from_secs(30), "failed", |p| {
        p.state == "failed"
    });
    assert_eq!(crashy.restarts, 4);
    assert_eq!(crashy.last_exit.as_deref(), Some("exit code 3"));
    assert!(crashy.detail.contains("restart budget"), "{crashy:?}");
    assert_eq!(crashy.pid, None);
    // Back-off grows: the delay from each exit to the next start is at least the back-off
    // step (25, 50, 100, 200 ms); lower bounds only, the machine may be loaded.
    let text = std::fs::read_to_string(&starts).unwrap();
    let _ = std::fs::remove_file(&starts);
    let events: Vec<(String, u64)> = text
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(' ').collect();
            (f[0].to_string(), f[3].parse().unwrap())
        })
        .collect();
    let starts_at: Vec<u64> = events
        .iter()
        .filter(|e| e.0 == "start")
        .map(|e| e.1)
        .collect();
    let exits_at: Vec<u64> = events
        .iter()
        .filter(|e| e.0 == "exit")
        .map(|e| e.1)
        .collect();
    assert_eq!(starts_at.len(), 5, "1 start + 4 restarts: {text}");
    assert_eq!(
        exits_at.len(),
        5,
        "every instance exited on purpose: {text}"
    );
    let delays_ms: Vec<f64> = (0..4)
        .map(|i| (starts_at[i + 1] - exits_at[i]) as f64 / 1e6)
        .collect();
    for (i, d) in delays_ms.iter().enumerate() {
        let backoff = 25.0 * f64::from(1u32 << i);
        assert!(
            *d >= backoff,
            "restart {} came after {d:.1} ms, before its back-off of {backoff} ms: {delays_ms:?}",
            i + 1
        );
    }
    // The supervisor's own decisions, from its log: the back-off doubles.
    let decided: Vec<u64> = sup
        .log_text()
        .lines()
        .filter(|l| l.contains("process=crashy") && l.contains("restart_in_ms="))
        .filter_map(|l| {
            l.split("restart_in_ms=")
                .nth(1)?
                .split_whitespace()
                .next()?
                .parse()
                .ok()
        })
        .collect();
    assert_eq!(
        decided,
        vec![25, 50, 100, 200],
        "back-off steps; log:\n{}",
        sup.log_text()
    );
    // The rest is untouched and the supervisor still answers.
    let a = sup.process("a");
    assert_eq!(
        (a.state.as_str(), a.pid, a.restarts),
        ("running", Some(pa.as_raw()), 0)
    );
}

#[test]
fn stop_shuts_down_in_order_and_leaves_no_shared_memory() {
    let mut sup = Sup::start("shutdown", &three_probes(""));
    for n in ["a", "b", "c"] {
        sup.wait_running(n);
    }
    assert!(
        !sup.tp.residue().is_empty(),
        "a running pipeline uses shared memory"
    );
    let (out, status) = sup.stop_cli();
    assert!(out.status.success(), "supervisor stop failed: {out:?}");
    assert!(
        status.success(),
        "supervisor exit: {status}; log:\n{}",
        sup.log_text()
    );
    assert_eq!(
        sup.tp.residue(),
        Vec::<std::path::PathBuf>::new(),
        "residue after stop"
    );
    assert!(!sup.socket().exists(), "control socket removed");
    let log = sup.log_text();
    assert_eq!(
        log.matches("terminated in order").count(),
        3,
        "each child exited on SIGTERM:\n{log}"
    );
}

#[test]
fn sigterm_to_the_supervisor_is_an_orderly_stop() {
    let mut sup = Sup::start("sigterm", &three_probes(""));
    sup.wait_running("c");
    sup.signal(Signal::SIGTERM);
    let status = sup.wait_exit(Duration::from_secs(20));
    assert!(status.success(), "{status}; log:\n{}", sup.log_text());
    assert_eq!(sup.tp.residue(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_missing_binary_is_reported_for_that_process_only() {
    let body = format!(
        "{TOPICS}{}[[process]]\nname = \"ghost\"\nbinary = \"rg-no-such-binary\"\n",
        probe("a", "args = [\"--topic\", \"pa\"]\npublishes = [\"pa\"]"),
    );
    let sup = Sup::start("ghost", &body);
    sup.wait_running("a");
    let ghost = sup.wait_process("ghost", Duration::from_secs(10), "failed", |p| {
        p.state == "failed"
    });
    assert!(
        ghost.detail.contains("rg-no-such-binary") && ghost.detail.contains("not found"),
        "{ghost:?}"
    );
}

#[test]
fn a_critical_process_that_fails_for_good_stops_the_pipeline() {
    let body = format!(
        "{TOPICS}{}{}",
        probe("a", "args = [\"--topic\", \"pa\"]\npublishes = [\"pa\"]"),
        probe(
            "driver",
            "critical = true\nargs = [\"--exit-after-ms\", \"30\"]\n\
             restart = { initial_backoff_ms = 5, max_restarts = 1 }"
        ),
    );
    let mut sup = Sup::start("critical", &body);
    let status = sup.wait_exit(Duration::from_secs(20));
    assert_eq!(status.code(), Some(3), "log:\n{}", sup.log_text());
    let log = sup.log_text();
    assert!(log.contains("critical process `driver` failed"), "{log}");
    assert!(
        log.contains("terminated in order"),
        "a was stopped in order:\n{log}"
    );
    assert_eq!(sup.tp.residue(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_bad_config_names_the_file_the_key_and_the_expectation() {
    let tp = transport::testing::TestPipeline::new(
        "badcfg",
        &probe("a", "restart = { policy = \"sometimes\" }"),
    );
    let out = std::process::Command::new(SUPERVISOR)
        .args(["run", "--config"])
        .arg(&tp.config_path)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains(&tp.config_path.display().to_string()), "{err}");
    assert!(err.contains("key `process[0].restart.policy`"), "{err}");
    assert!(
        err.contains("expected one of `never`, `on-failure`, `always`"),
        "{err}"
    );
    let _ = PROBE;
}
