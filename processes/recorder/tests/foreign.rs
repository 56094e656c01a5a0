//! `recorder info` on MCAP files written by other tools gives the counts of their
//! independent reference summaries; damaged files give a clear error, never a panic.

mod common;

use std::path::Path;

fn mcap_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            mcap_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "mcap") {
            out.push(p);
        }
    }
}

#[test]
fn info_matches_the_reference_summaries_of_every_foreign_file() {
    let root = common::shared_data().join("mcap");
    let mut checked = 0;
    for set in ["mcap_crate", "rosbag2"] {
        let dir = root.join(set);
        let expected: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("EXPECTED_SUMMARY.json")).unwrap(),
        )
        .unwrap();
        let mut files = Vec::new();
        mcap_files(&dir, &mut files);
        assert!(!files.is_empty());
        for f in files {
            let rel = f.strip_prefix(&dir).unwrap().to_string_lossy().into_owned();
            let exp = &expected[&rel];
            assert!(exp.is_object(), "{rel} has no reference summary");
            let result = std::panic::catch_unwind(|| recorder::info::info(&f));
            let result = result.unwrap_or_else(|_| panic!("info panicked on {rel}"));
            match exp.get("message_count") {
                Some(count) => {
                    let info = result.unwrap_or_else(|e| panic!("{rel}: {e}"));
                    assert_eq!(info.message_count, count.as_u64().unwrap(), "{rel}");
                    let per: std::collections::BTreeMap<String, u64> =
                        serde_json::from_value(exp["per_topic_counts"].clone()).unwrap();
                    assert_eq!(info.per_topic_counts, per, "{rel}");
                    assert_eq!(
                        info.summary_present,
                        exp["summary_present"].as_bool().unwrap(),
                        "{rel}"
                    );
                    let [a, b] = info.log_time_ns.unwrap();
                    assert_eq!(
                        [a, b],
                        [
                            exp["log_time_ns"][0].as_u64().unwrap(),
                            exp["log_time_ns"][1].as_u64().unwrap()
                        ],
                        "{rel}"
                    );
                    assert_eq!(
                        info.chunk_count,
                        exp["chunk_count"].as_u64().unwrap(),
                        "{rel}"
                    );
                    if rel.ends_with("wrong_rmw_test_0.mcap") {
                        assert!(
                            info.warnings.iter().any(|w| w.contains("wrong_format")),
                            "{:?}",
                            info.warnings
                        );
                    }
                }
                None => {
                    let err = result.expect_err("a damaged file is an error").to_string();
                    assert!(
                        err.contains(&rel)
                            || err.contains(f.file_name().unwrap().to_str().unwrap()),
                        "{err}"
                    );
                }
            }
            checked += 1;
        }
    }
    assert!(checked >= 24, "checked {checked} files");
}
