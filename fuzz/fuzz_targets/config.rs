//! Every typed TOML config file of the project through `transport::config::parse_toml`:
//! the pipeline file (with its semantic checks) and the per-process configs that live in
//! library crates (camera ingest, segmentation, fusion, recorder, CANopen network, robot).
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use transport::config::{PipelineConfig, parse_toml};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new("fuzz/config.toml");
    if let Ok(p) = PipelineConfig::parse(text, path) {
        for key in p.topics.keys() {
            let _ = p.service_name(key);
        }
        let _ = p.pipeline.control_socket_path();
        let _ = p.pipeline.heartbeat_period();
    }
    if let Ok(c) = parse_toml::<camera_ingest::IngestConfig>(text, path)
        && c.validate().is_ok()
    {
        let _ = c.camera.model();
        let _ = c.camera.sensor();
        if let Some(files) = &c.files {
            let _ = files.folder_spec(Path::new("."));
        }
    }
    if let Ok(c) = parse_toml::<segmentation::SegmentationConfig>(text, path) {
        let _ = c.validate();
    }
    if let Ok(c) = parse_toml::<fusion::config::FusionConfig>(text, path) {
        let _ = c.validate();
    }
    let _ = parse_toml::<recorder::config::RecorderConfig>(text, path);
    if let Ok(c) = parse_toml::<canopen::config::NetworkConfig>(text, path) {
        let _ = c.validate(8);
    }
    let _ = robot_model::RobotConfig::parse(text, path);
    let _ = camera_ingest::toml_key_line(text, "objects[3].size_m");
});
