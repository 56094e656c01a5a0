//! The shipped `config/pipeline.toml` loads, and everything it names exists: every topic's
//! type is a message type of `shared_types`, every process's binary is a workspace target
//! and its `--config` file is there.

use std::path::Path;

use transport::LoadedConfig;

fn repo() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

#[test]
fn shipped_pipeline_names_only_existing_types_binaries_and_configs() {
    let loaded = LoadedConfig::load(&repo().join("config/pipeline.toml")).unwrap();
    let cfg = &loaded.config;
    for (key, topic) in &cfg.topics {
        assert!(
            shared_types::MESSAGE_TYPE_NAMES.contains(&topic.type_name.as_str()),
            "topic {key}: type {} is not a shared_types message",
            topic.type_name
        );
    }
    let manifests: String = ["processes", "supervisor"]
        .iter()
        .flat_map(|d| std::fs::read_dir(repo().join(d)).into_iter().flatten())
        .flatten()
        .map(|e| e.path())
        .chain([repo().join("supervisor")])
        .filter_map(|d| std::fs::read_to_string(d.join("Cargo.toml")).ok())
        .collect();
    for p in cfg.processes.iter().filter(|p| p.enabled) {
        let package = p.package.as_deref().unwrap_or(&p.binary);
        assert!(
            manifests.contains(&format!("name = \"{package}\"")),
            "process {}: no workspace package {package}",
            p.name
        );
        if let Some(i) = p.args.iter().position(|a| a == "--config") {
            let file = repo().join(&p.args[i + 1]);
            assert!(
                file.is_file(),
                "process {}: {} is missing",
                p.name,
                file.display()
            );
        }
    }
    // The processes the paper's method needs are all in the default pipeline.
    for name in [
        "camera_ingest",
        "segmentation",
        "fusion",
        "grasp_detection",
        "motion_planner",
        "arm_driver",
        "joint_sim",
        "operator",
        "recorder",
    ] {
        assert!(
            cfg.processes.iter().any(|p| p.name == name && p.enabled),
            "{name} is not in the default pipeline"
        );
    }
}
