//! The shared-memory contract used from another language: the Python `iceoryx2` package
//! subscribes to `DepthFrame`s published here and checks them through a ctypes mirror of the
//! layout (`tests/python/depth_frame_mirror.py`).
//!
//! Needs `python3` (or `RG_PYTHON`) with `pip install iceoryx2==0.10.0`; without it the test
//! fails, it is never skipped.

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use shared_types::DepthFrame;
use transport::Runtime;
use transport::testing::TestPipeline;

mod common;
use common::fill_frame;

const BODY: &str = r#"
[topics.depth]
type = "rescue_grasp/DepthFrame/v1"
subscriber_buffer = 8
"#;

/// Frames the Python side must receive.
const COUNT: u32 = 10;
/// Overall limit of the test.
const LIMIT: Duration = Duration::from_secs(60);

fn python() -> String {
    std::env::var("RG_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// Fails (never skips) when the interpreter or its `iceoryx2` module is missing.
fn require_python_iceoryx2(python: &str) {
    let out = Command::new(python)
        .args(["-c", "import iceoryx2"])
        .output()
        .unwrap_or_else(|e| {
            panic!("cannot run `{python}` ({e}); set RG_PYTHON or install python3, then `pip install iceoryx2==0.10.0`")
        });
    assert!(
        out.status.success(),
        "the python `iceoryx2` module is not importable with `{python}`: run \
         `pip install iceoryx2==0.10.0` (or set RG_PYTHON to an interpreter that has it)\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn python_subscriber_reads_rust_depth_frames() {
    let python = python();
    require_python_iceoryx2(&python);

    let tp = TestPipeline::new("py", BODY);
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("python")
        .join("depth_frame_mirror.py");
    let service = tp.load().config.service_name("depth").unwrap();
    let started = Instant::now();
    let (status, stdout, stderr, sent) = {
        let rt = Runtime::new(tp.load(), "rust-publisher").unwrap();
        // Created before the child starts, so the service exists when Python opens it.
        let publisher = rt.publisher::<DepthFrame>("depth").unwrap();
        let mut child = Command::new(&python)
            .arg(&script)
            .args(["--service", &service, "--iox-prefix", &tp.iox_prefix()])
            .args(["--count", &COUNT.to_string(), "--timeout-s", "50"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start `{python} {}`: {e}", script.display()));
        // Drain the pipes on threads so a chatty child can never block on a full pipe.
        let mut out_pipe = child.stdout.take().unwrap();
        let mut err_pipe = child.stderr.take().unwrap();
        let out_reader = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = out_pipe.read_to_string(&mut s);
            s
        });
        let err_reader = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = err_pipe.read_to_string(&mut s);
            s
        });
        let status = loop {
            if let Some(status) = child.try_wait().unwrap() {
                break Some(status);
            }
            if started.elapsed() > LIMIT {
                let _ = child.kill();
                let _ = child.wait();
                break None;
            }
            let seq = publisher.next_sequence();
            let mut loan = publisher.loan().unwrap();
            fill_frame(&mut loan, seq);
            assert_eq!(loan.send().unwrap(), seq);
            std::thread::sleep(Duration::from_millis(20));
        };
        let stdout = out_reader.join().unwrap();
        let stderr = err_reader.join().unwrap();
        (status, stdout, stderr, publisher.next_sequence())
    };
    let report = format!(
        "after {:?}, {sent} frames sent\n--- python stdout ---\n{stdout}\n--- python stderr ---\n{stderr}",
        started.elapsed()
    );
    let status =
        status.unwrap_or_else(|| panic!("python subscriber killed after {LIMIT:?}\n{report}"));
    assert!(
        status.success(),
        "python subscriber failed: {status}\n{report}"
    );
    assert!(
        stdout.contains("ok: "),
        "no success line from python\n{report}"
    );

    // Runtime and Python node are gone: the domain can be removed and nothing is left.
    let pipeline = tp.load().config.pipeline;
    assert!(
        transport::cleanup::remove_domain_if_unused(&pipeline).unwrap(),
        "a node of the pipeline is still alive\n{report}"
    );
    assert_eq!(tp.residue(), Vec::<std::path::PathBuf>::new(), "{report}");
}
