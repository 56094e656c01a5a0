//! Inter-process one-way latency: iceoryx2 zero-copy publish-subscribe with event wake-up
//! versus a Unix-domain stream socket that copies the same payload.
//!
//! `cargo bench -p shared_types --bench ipc`
//!
//! The bench binary is the sender; it re-executes itself (`RGBENCH_IPC_ROLE=receiver`) as
//! the receiver, a second OS process. For every payload size it runs the iceoryx2 phase,
//! then the socket phase, each as a ping-pong: one message, then a one-byte/one-event
//! acknowledgement from the receiver before the next message, so that nothing queues and each
//! measurement is an isolated one-way latency.
//!
//! - iceoryx2: the sender loans a `[u8]` slice sample in shared memory (`loan_slice_uninit`),
//!   writes it in place, sends it and calls `notify()` on the event service of the same name
//!   (the pattern of `transport::Publisher`). The receiver blocks on the event `Listener`,
//!   then takes the sample from its subscriber. The acknowledgement is a second event service.
//! - socket: a `UnixStream` pair (`SOCK_STREAM`) shared with the child; the sender writes
//!   the whole payload from its own buffer, the receiver `read_exact`s it into its own buffer
//!   and answers with one byte on the same socket. Socket buffer sizes are the system defaults.
//!
//! Payload touching, identical on both transports:
//! - sender: one byte written per 4 KiB page (at offset `page * 4096 + 8`, so that it does
//!   not collide with the timestamp), then the `CLOCK_MONOTONIC` timestamp (ns) into bytes
//!   0..8 just before `send()` / `write_all()`. A full memset is deliberately not done: it
//!   would measure memory bandwidth, not the transport.
//! - receiver: once the sample is in hand (`receive()` returned it / `read_exact` is done) it
//!   reads the timestamp and sums the one byte per 4 KiB page (the checksum is verified, so
//!   corrupted or stale data fails the run), then reads its own `CLOCK_MONOTONIC`. The
//!   reported latency therefore includes the receiver's page touching; the latency up to the
//!   moment the sample is in hand (before touching) is printed as an extra line.
//!
//! Isolation: iceoryx2 config with the unique prefix `rgbench<pid>_` and service names with
//! pid and timestamp; at the end all ports and nodes are dropped and the global management
//! segment of that prefix is removed, so nothing remains in /dev/shm or /tmp/iceoryx2.
//!
//! Output: a table, then as the last stdout line one JSON object with the p50/p99 in µs.

use std::fmt::Debug;
use std::io::{Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, RawFd};
use std::os::unix::net::UnixStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

type Svc = ipc::Service;
type Res<T> = Result<T, String>;

const ENV_ROLE: &str = "RGBENCH_IPC_ROLE";
const ENV_PREFIX: &str = "RGBENCH_IPC_PREFIX";
const ENV_SERVICE: &str = "RGBENCH_IPC_SERVICE";
const ENV_UDS_FD: &str = "RGBENCH_IPC_UDS_FD";

/// Payload sizes: a small message, one 640x480 u16 depth frame, 4 MiB.
const SIZES: [usize; 3] = [64, 614_400, 4_194_304];
/// Measured iterations per size (after the warm-up).
const MEASURED: [usize; 3] = [2_000, 2_000, 500];
const WARMUP: usize = 200;
const MAX_LEN: usize = 4_194_304;
const PAGE: usize = 4096;
/// Bytes 0..8 carry the timestamp; the per-page byte sits just after it.
const TOUCH_OFFSET: usize = 8;
/// Longest wait for any single message or acknowledgement before the run is declared hung.
const WAIT_TIMEOUT: Duration = Duration::from_secs(10);

fn err<E: Debug>(what: &'static str) -> impl FnOnce(E) -> String {
    move |e| format!("{what}: {e:?}")
}

/// CLOCK_MONOTONIC in nanoseconds (comparable across processes, unlike `Instant`).
fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) failed");
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn touch_offsets(len: usize) -> impl Iterator<Item = usize> {
    (0..len)
        .step_by(PAGE)
        .map(|o| o + TOUCH_OFFSET)
        .filter(move |&o| o < len)
}

fn page_byte(iteration: usize, page: usize) -> u8 {
    (iteration as u8).wrapping_add(page as u8)
}

/// Sender side: one byte per 4 KiB page, then the timestamp (call right before sending).
fn touch_write(buf: &mut [u8], iteration: usize) {
    for (page, off) in touch_offsets(buf.len()).enumerate() {
        buf[off] = page_byte(iteration, page);
    }
}

fn stamp(buf: &mut [u8]) {
    buf[..8].copy_from_slice(&now_ns().to_ne_bytes());
}

/// Receiver side: the timestamp and the sum of one byte per 4 KiB page.
fn touch_read(buf: &[u8]) -> (u64, u64) {
    let ts = u64::from_ne_bytes(buf[..8].try_into().expect("8 bytes"));
    let sum = touch_offsets(buf.len()).map(|o| buf[o] as u64).sum();
    (ts, sum)
}

fn expected_sum(len: usize, iteration: usize) -> u64 {
    touch_offsets(len)
        .enumerate()
        .map(|(page, _)| page_byte(iteration, page) as u64)
        .sum()
}

fn iox_config(prefix: &str) -> Res<Config> {
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(prefix.as_bytes()).map_err(err("iceoryx2 prefix"))?;
    Ok(cfg)
}

fn create_node(cfg: &Config, name: &str) -> Res<Node<Svc>> {
    let name: NodeName = name.try_into().map_err(err("node name"))?;
    NodeBuilder::new()
        .name(&name)
        .config(cfg)
        .create::<Svc>()
        .map_err(err("create node"))
}

/// The data service (publish-subscribe of `[u8]` plus event of the same name) and the
/// acknowledgement event service; the same settings in both processes.
struct Services {
    data: publish_subscribe::PortFactory<Svc, [u8], ()>,
    data_event: event::PortFactory<Svc>,
    ack_event: event::PortFactory<Svc>,
}

impl Services {
    fn open(node: &Node<Svc>, base: &str) -> Res<Self> {
        let data_name: ServiceName = format!("{base}/data")
            .as_str()
            .try_into()
            .map_err(err("service name"))?;
        let ack_name: ServiceName = format!("{base}/ack")
            .as_str()
            .try_into()
            .map_err(err("service name"))?;
        let data = node
            .service_builder(&data_name)
            .publish_subscribe::<[u8]>()
            .history_size(0)
            .subscriber_max_buffer_size(2)
            .subscriber_max_borrowed_samples(1)
            .max_publishers(1)
            .max_subscribers(1)
            .max_nodes(2)
            .open_or_create()
            .map_err(err("data service"))?;
        let event = |name: &ServiceName| {
            node.service_builder(name)
                .event()
                .max_notifiers(1)
                .max_listeners(1)
                .max_nodes(2)
                .open_or_create()
                .map_err(err("event service"))
        };
        Ok(Self {
            data,
            data_event: event(&data_name)?,
            ack_event: event(&ack_name)?,
        })
    }
}

/// Waits on `listener` until at least one notification arrived (or the timeout passed).
fn wait_event(listener: &Listener<Svc>, what: &'static str) -> Res<()> {
    let deadline = Instant::now() + WAIT_TIMEOUT;
    loop {
        let n = listener
            .timed_wait(|_| {}, WAIT_TIMEOUT)
            .map_err(err("listener wait"))?;
        if n > 0 {
            return Ok(());
        }
        if Instant::now() > deadline {
            return Err(format!("timed out waiting for {what}"));
        }
    }
}

fn main() {
    // `cargo bench` passes `--bench` (and possibly filters); no argument is used.
    let result = if std::env::var_os(ENV_ROLE).is_some() {
        receiver()
    } else {
        sender()
    };
    if let Err(e) = result {
        eprintln!("ipc bench failed: {e}");
        std::process::exit(1);
    }
}

// ------------------------------------------------------------------------------------------
// Receiver (child process)
// ------------------------------------------------------------------------------------------

fn receiver() -> Res<()> {
    let var = |k: &str| std::env::var(k).map_err(|e| format!("{k}: {e}"));
    let prefix = var(ENV_PREFIX)?;
    let base = var(ENV_SERVICE)?;
    let fd: RawFd = var(ENV_UDS_FD)?.parse().map_err(err("fd"))?;
    // SAFETY: the parent handed this descriptor to this process alone; nothing else owns it.
    let mut sock = unsafe { UnixStream::from_raw_fd(fd) };
    sock.set_read_timeout(Some(WAIT_TIMEOUT))
        .map_err(err("set_read_timeout"))?;

    let cfg = iox_config(&prefix)?;
    let node = create_node(&cfg, "rgbench_ipc_receiver")?;
    let services = Services::open(&node, &base)?;
    let subscriber: Subscriber<Svc, [u8], ()> = services
        .data
        .subscriber_builder()
        .buffer_size(2)
        .create()
        .map_err(err("create subscriber"))?;
    let listener = services
        .data_event
        .listener_builder()
        .create()
        .map_err(err("create listener"))?;
    let ack = services
        .ack_event
        .notifier_builder()
        .create()
        .map_err(err("create ack notifier"))?;
    sock.write_all(b"R").map_err(err("ready"))?;

    // One line per measurement: transport, size, latency incl. touching, latency in hand (ns).
    let mut out = String::new();
    for (&len, &measured) in SIZES.iter().zip(MEASURED.iter()) {
        for k in 0..WARMUP + measured {
            let sample = loop {
                if let Some(s) = subscriber.receive().map_err(err("receive"))? {
                    break s;
                }
                wait_event(&listener, "iceoryx2 sample")?;
            };
            let t_in_hand = now_ns();
            let (ts, sum) = touch_read(sample.payload());
            let t_done = now_ns();
            let got = sample.payload().len();
            drop(sample);
            check(len, k, got, sum)?;
            ack.notify().map_err(err("ack notify"))?;
            if k >= WARMUP {
                out.push_str(&format!(
                    "RGB iox {len} {} {}\n",
                    t_done - ts,
                    t_in_hand - ts
                ));
            }
        }

        let mut buf = vec![0u8; len];
        for k in 0..WARMUP + measured {
            sock.read_exact(&mut buf).map_err(err("socket read"))?;
            let t_in_hand = now_ns();
            let (ts, sum) = touch_read(&buf);
            let t_done = now_ns();
            check(len, k, buf.len(), sum)?;
            sock.write_all(b"A").map_err(err("socket ack"))?;
            if k >= WARMUP {
                out.push_str(&format!(
                    "RGB uds {len} {} {}\n",
                    t_done - ts,
                    t_in_hand - ts
                ));
            }
        }
    }

    drop(ack);
    drop(listener);
    drop(subscriber);
    drop(services);
    drop(node);
    std::io::stdout()
        .write_all(out.as_bytes())
        .map_err(err("write results"))?;
    Ok(())
}

fn check(len: usize, iteration: usize, got_len: usize, sum: u64) -> Res<()> {
    if got_len != len {
        return Err(format!("expected {len} bytes, got {got_len}"));
    }
    let want = expected_sum(len, iteration);
    if sum != want {
        return Err(format!(
            "checksum mismatch at size {len} iteration {iteration}: {sum} != {want}"
        ));
    }
    Ok(())
}

// ------------------------------------------------------------------------------------------
// Sender (the bench process)
// ------------------------------------------------------------------------------------------

struct SenderPorts {
    publisher: Publisher<Svc, [u8], ()>,
    notifier: Notifier<Svc>,
    ack: Listener<Svc>,
}

fn sender() -> Res<()> {
    let started = Instant::now();
    let pid = std::process::id();
    let stamp_ns = now_ns();
    let prefix = format!("rgbench{pid}_");
    let base = format!("rgbench/ipc/{pid}_{stamp_ns}");
    let cfg = iox_config(&prefix)?;

    let node = create_node(&cfg, "rgbench_ipc_sender")?;
    let services = Services::open(&node, &base)?;
    let ports = SenderPorts {
        publisher: services
            .data
            .publisher_builder()
            .initial_max_slice_len(MAX_LEN)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(err("create publisher"))?,
        notifier: services
            .data_event
            .notifier_builder()
            .create()
            .map_err(err("create notifier"))?,
        ack: services
            .ack_event
            .listener_builder()
            .create()
            .map_err(err("create ack listener"))?,
    };

    let result = spawn_and_run(&ports, &prefix, &base);

    drop(ports);
    drop(services);
    drop(node);
    // SAFETY: the receiver has exited (spawn_and_run waits for or kills it) and all ports
    // and the node of this process are dropped: no process uses this prefix any more.
    if let Err(e) = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Svc>(&cfg) } {
        eprintln!("warning: cannot remove the iceoryx2 management segment: {e:?}");
    }

    let lines = result?;
    report(&lines, started.elapsed());
    Ok(())
}

fn spawn_and_run(ports: &SenderPorts, prefix: &str, base: &str) -> Res<String> {
    let (mut sock, child_sock) = UnixStream::pair().map_err(err("socketpair"))?;
    let child_fd = child_sock.as_raw_fd();
    // SAFETY: plain fcntl on a descriptor owned by `child_sock`; clears close-on-exec so the
    // child inherits it (the parent's end keeps close-on-exec).
    unsafe {
        let flags = libc::fcntl(child_fd, libc::F_GETFD);
        if flags < 0 || libc::fcntl(child_fd, libc::F_SETFD, flags & !libc::FD_CLOEXEC) < 0 {
            return Err("fcntl(F_SETFD) failed".into());
        }
    }
    let exe = std::env::current_exe().map_err(err("current_exe"))?;
    let mut child = Command::new(exe)
        .env(ENV_ROLE, "receiver")
        .env(ENV_PREFIX, prefix)
        .env(ENV_SERVICE, base)
        .env(ENV_UDS_FD, child_fd.to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .map_err(err("spawn receiver"))?;
    drop(child_sock);

    match run_sender(ports, &mut sock) {
        Ok(()) => {
            let output = child.wait_with_output().map_err(err("wait for receiver"))?;
            if !output.status.success() {
                return Err(format!("receiver failed: {}", output.status));
            }
            String::from_utf8(output.stdout).map_err(err("receiver output"))
        }
        Err(e) => {
            kill(&mut child);
            Err(e)
        }
    }
}

fn kill(child: &mut Child) {
    let _ = child.kill();
    let _ = child.wait();
}

fn run_sender(ports: &SenderPorts, sock: &mut UnixStream) -> Res<()> {
    sock.set_read_timeout(Some(WAIT_TIMEOUT))
        .map_err(err("set_read_timeout"))?;
    let mut byte = [0u8; 1];
    sock.read_exact(&mut byte).map_err(err("receiver ready"))?;

    for (&len, &measured) in SIZES.iter().zip(MEASURED.iter()) {
        // iceoryx2: loan in shared memory, write in place, send, wake the receiver.
        for k in 0..WARMUP + measured {
            let sample = ports
                .publisher
                .loan_slice_uninit(len)
                .map_err(err("loan"))?;
            // SAFETY: `u8` is valid for every bit pattern and the loaned shared memory is
            // mapped and initialised (zero-filled by the OS, then earlier samples' bytes),
            // the same argument as `transport::Publisher::loan`. Only writes follow.
            let mut sample = unsafe { sample.assume_init() };
            let buf = sample.payload_mut();
            touch_write(buf, k);
            stamp(buf);
            sample.send().map_err(err("send"))?;
            ports.notifier.notify().map_err(err("notify"))?;
            wait_event(&ports.ack, "iceoryx2 acknowledgement")?;
        }

        // Socket: the same touching in a private buffer, then copy it through the kernel.
        let mut buf = vec![0u8; len];
        for k in 0..WARMUP + measured {
            touch_write(&mut buf, k);
            stamp(&mut buf);
            sock.write_all(&buf).map_err(err("socket write"))?;
            sock.read_exact(&mut byte).map_err(err("socket ack"))?;
        }
    }
    Ok(())
}

// ------------------------------------------------------------------------------------------
// Statistics
// ------------------------------------------------------------------------------------------

/// Nearest-rank percentile in µs of nanosecond samples (sorted in place).
fn percentile_us(v: &mut [u64], p: f64) -> f64 {
    v.sort_unstable();
    let rank = ((p / 100.0) * v.len() as f64).ceil() as usize;
    let ns = v[rank.clamp(1, v.len()) - 1];
    ns as f64 / 1000.0
}

fn report(lines: &str, elapsed: Duration) {
    let n = SIZES.len();
    // [transport][size] -> (incl. touching, in hand)
    let mut lat: [Vec<(Vec<u64>, Vec<u64>)>; 2] = [
        (0..n).map(|_| (Vec::new(), Vec::new())).collect(),
        (0..n).map(|_| (Vec::new(), Vec::new())).collect(),
    ];
    for line in lines.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() != 5 || f[0] != "RGB" {
            continue;
        }
        let t = usize::from(f[1] == "uds");
        let (Ok(len), Ok(done), Ok(in_hand)) = (
            f[2].parse::<usize>(),
            f[3].parse::<u64>(),
            f[4].parse::<u64>(),
        ) else {
            continue;
        };
        if let Some(i) = SIZES.iter().position(|&s| s == len) {
            lat[t][i].0.push(done);
            lat[t][i].1.push(in_hand);
        }
    }

    let mut stats = [[[0.0f64; 3]; 4]; 2]; // [transport][p50, p99, p50 in hand, p99 in hand][size]
    for t in 0..2 {
        for i in 0..n {
            let (done, in_hand) = &mut lat[t][i];
            if done.is_empty() {
                continue;
            }
            stats[t][0][i] = percentile_us(done, 50.0);
            stats[t][1][i] = percentile_us(done, 99.0);
            stats[t][2][i] = percentile_us(in_hand, 50.0);
            stats[t][3][i] = percentile_us(in_hand, 99.0);
        }
    }
    let [iox, uds] = stats;

    println!(
        "ipc one-way latency, sender -> receiver process, event wake-up, ping-pong \
         ({WARMUP} warm-up, {:?} measured)",
        MEASURED
    );
    println!(
        "{:>10} {:>12} {:>12} {:>12} {:>12} {:>14}",
        "size B", "iox p50 µs", "iox p99 µs", "uds p50 µs", "uds p99 µs", "uds/iox p50"
    );
    for i in 0..n {
        println!(
            "{:>10} {:>12.1} {:>12.1} {:>12.1} {:>12.1} {:>13.1}x",
            SIZES[i],
            iox[0][i],
            iox[1][i],
            uds[0][i],
            uds[1][i],
            uds[0][i] / iox[0][i]
        );
    }
    println!("sample in hand, before the receiver's page touching (p50 / p99 µs):");
    for i in 0..n {
        println!(
            "{:>10}   iox {:.1} / {:.1}   uds {:.1} / {:.1}",
            SIZES[i], iox[2][i], iox[3][i], uds[2][i], uds[3][i]
        );
    }
    let flat = iox[0][n - 1] / iox[0][0];
    let speedup = uds[0][n - 1] / iox[0][n - 1];
    println!(
        "target iox 4 MiB p50 within 2x of 64 B: {} ({flat:.2}x)",
        if flat <= 2.0 { "met" } else { "NOT met" }
    );
    println!(
        "target iox 4 MiB p50 >= 50x below socket: {} ({speedup:.1}x)",
        if speedup >= 50.0 { "met" } else { "NOT met" }
    );
    println!("run time {:.1} s", elapsed.as_secs_f64());

    // Keys in the documented order (serde_json's `json!` would sort them).
    let arr = |v: &[f64]| serde_json::to_string(v).expect("floats serialise");
    println!(
        "{{\"sizes\":{},\"iox_p50_us\":{},\"iox_p99_us\":{},\"uds_p50_us\":{},\"uds_p99_us\":{}}}",
        serde_json::to_string(&SIZES).expect("sizes serialise"),
        arr(&iox[0]),
        arr(&iox[1]),
        arr(&uds[0]),
        arr(&uds[1]),
    );
}
