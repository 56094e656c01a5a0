//! The joint_sim binary's handling of bad input: a config error names the file, the key and
//! what was expected, and the process exits non-zero before touching any bus.
//!
//! (Being an integration test, this also makes `cargo test --workspace` build the binary that
//! the arm driver's process-level tests run.)

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_joint_sim");

#[test]
fn a_bad_config_is_reported_with_file_and_key() {
    let dir = std::env::temp_dir().join(format!("rg-joint-sim-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("joint_sim.toml");
    std::fs::write(
        &cfg,
        "network = \"canopen.toml\"\n[can]\nbus = \"carrier-pigeon\"\n",
    )
    .unwrap();
    let out = Command::new(BIN)
        .arg("--config")
        .arg(&cfg)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains(&cfg.display().to_string()), "{err}");
    assert!(
        err.contains("key `can.bus`") && err.contains("carrier-pigeon"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_fault_command_line_is_refused() {
    let out = Command::new(BIN)
        .args(["--fault", "soon:explode"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("soon:explode") && err.contains("--fault"),
        "{err}"
    );
}
