//! Restart latency: SIGKILL a supervised publisher 20 times and time, for each kill, from the
//! kill to the first sample of its new instance received by a subscriber in another process.
//!
//! `cargo bench -p supervisor --bench restart`
//!
//! The measured path is the whole recovery: the supervisor notices the exit (waitid reaper),
//! reaps it, removes the dead node's iceoryx2 resources, waits the first back-off
//! (`initial_backoff_ms`, the default 10 ms), spawns the probe, which creates its node and
//! ports and sends its first sample at once. Between kills the probe runs longer than
//! `stable_after_ms` so that every kill sees the first back-off step, as a fault that strikes
//! a healthy process would.

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::{Duration, Instant};

use common::{Sup, probe};
use nix::sys::signal::{Signal, kill};
use shared_types::ProbeSample;
use transport::Runtime;

const KILLS: usize = 20;

fn main() {
    let body = format!(
        "[topics.probe]\ntype = \"rescue_grasp/ProbeSample/v1\"\nsubscriber_buffer = 64\n{}",
        probe(
            "victim",
            "args = [\"--topic\", \"probe\", \"--rate-hz\", \"100\"]\npublishes = [\"probe\"]\n\
             restart = { initial_backoff_ms = 10, max_restarts = 1000, window_s = 60, stable_after_ms = 150 }"
        )
    );
    let sup = Sup::start("restartbench", &body);
    let rt = Runtime::new(sup.tp.load(), "bench-observer").expect("observer joins the pipeline");
    let sub = rt.subscriber::<ProbeSample>("probe").expect("subscriber");
    let mut latencies_ms = Vec::with_capacity(KILLS);
    println!("{:>4} {:>10} {:>10}", "kill", "old pid", "ms");
    for i in 0..KILLS {
        let pid = sup.pid_of("victim");
        // Let the instance become stable (back-off reset) and drain what it sent.
        std::thread::sleep(Duration::from_millis(200));
        while sub.receive().expect("receive").is_some() {}
        let t0 = Instant::now();
        kill(pid, Signal::SIGKILL).expect("kill");
        let latency = loop {
            if let Some(s) = sub.receive().expect("receive")
                && s.pid != pid.as_raw() as u32
            {
                break t0.elapsed();
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "no sample from a new instance within 10 s"
            );
            std::thread::sleep(Duration::from_micros(100));
        };
        let ms = latency.as_secs_f64() * 1e3;
        println!("{:>4} {:>10} {:>10.2}", i + 1, pid, ms);
        latencies_ms.push(ms);
    }
    latencies_ms.sort_by(f64::total_cmp);
    let pct = |q: f64| latencies_ms[((latencies_ms.len() - 1) as f64 * q).round() as usize];
    let (p50, p99) = (pct(0.5), pct(0.99));
    println!(
        "restart latency over {KILLS} SIGKILLs: median {p50:.2} ms, p99 {p99:.2} ms (target median <= 50 ms)"
    );
    drop(sub);
    drop(rt);
    drop(sup);
    println!("{{\"restart_p50_ms\":{p50:.3},\"restart_p99_ms\":{p99:.3}}}");
}
