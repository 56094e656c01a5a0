//! Parameter sweep on a labelled dataset (how the defaults of `config/segmentation.toml`
//! were chosen; the README's tables come from it).
//!
//! ```text
//! cargo run --release -p segmentation --example sweep -- \
//!     [--dataset DIR] [--config FILE] [--set KEY=VALUE]... [--axes] KEY=V1,V2,... ...
//! ```
//!
//! Each `KEY=V1,V2,...` is one axis (TOML values; dotted keys such as `merge.enabled`).
//! Without `--axes` every combination is run; with `--axes` each axis is varied alone
//! around the base config (the file, then the `--set`s). One line per setting: the values,
//! then mean object IoU, over-/under-segmentation counts, the table's IoU, the number of
//! segments and the median total time per frame. The dataset defaults to
//! `$SHARED_DATA/osd`.

use std::path::PathBuf;

use segmentation::dataset::{self, Dataset};
use segmentation::evaluation::{self, Summary};
use segmentation::{SegmentationConfig, Segmenter};

fn main() -> Result<(), String> {
    let mut dataset_dir = dataset::shared_data_dir().join("osd");
    let mut base = SegmentationConfig::default();
    let mut axes: Vec<(String, Vec<String>)> = Vec::new();
    let mut one_at_a_time = false;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--dataset" => dataset_dir = PathBuf::from(args.next().ok_or("--dataset DIR")?),
            "--config" => {
                let path = PathBuf::from(args.next().ok_or("--config FILE")?);
                let text = std::fs::read_to_string(&path)
                    .map_err(|e| format!("{}: {e}", path.display()))?;
                base = toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
            }
            "--set" => {
                base = base
                    .with_override(&args.next().ok_or("--set KEY=VALUE")?)
                    .map_err(|e| e.to_string())?;
            }
            "--axes" => one_at_a_time = true,
            "--help" | "-h" => {
                println!(
                    "sweep [--dataset DIR] [--config FILE] [--set KEY=VALUE]... [--axes] \
                     KEY=V1,V2,..."
                );
                return Ok(());
            }
            axis => {
                let (k, vs) = axis
                    .split_once('=')
                    .ok_or_else(|| format!("expected KEY=V1,V2,..., found {axis:?}"))?;
                axes.push((k.to_string(), vs.split(',').map(str::to_string).collect()));
            }
        }
    }
    base.validate().map_err(|e| e.to_string())?;
    let ds = Dataset::open(&dataset_dir).map_err(|e| e.to_string())?;
    let scenes = ds
        .scenes
        .iter()
        .map(|i| ds.load(i))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| e.to_string())?;

    // The settings: lists of (key, value) overrides.
    let mut settings: Vec<Vec<(String, String)>> = vec![Vec::new()];
    if one_at_a_time {
        for (k, vs) in &axes {
            for v in vs {
                settings.push(vec![(k.clone(), v.clone())]);
            }
        }
    } else {
        for (k, vs) in &axes {
            settings = settings
                .into_iter()
                .flat_map(|s| {
                    vs.iter().map(move |v| {
                        let mut s = s.clone();
                        s.push((k.clone(), v.clone()));
                        s
                    })
                })
                .collect();
        }
    }
    println!(
        "{:<48} {:>6} {:>5} {:>5} {:>7} {:>6} {:>5} {:>7}",
        "setting", "iou", "over", "under", "under_t", "table", "segs", "ms"
    );
    for s in settings {
        let mut cfg = base.clone();
        for (k, v) in &s {
            cfg = cfg
                .with_override(&format!("{k}={v}"))
                .map_err(|e| e.to_string())?;
        }
        let mut seg = match Segmenter::new(cfg) {
            Ok(seg) => seg,
            Err(e) => {
                println!("{:<48} invalid: {e}", label(&s));
                continue;
            }
        };
        let rows = scenes
            .iter()
            .map(|sc| evaluation::run_scene(&mut seg, sc))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| e.to_string())?;
        let sum = Summary::of(&rows);
        println!(
            "{:<48} {:>6.4} {:>5} {:>5} {:>7} {:>6.3} {:>5} {:>7.2}",
            label(&s),
            sum.mean_object_iou,
            sum.oversegmented,
            sum.undersegmented,
            sum.undersegmented_with_table,
            sum.table_iou,
            sum.segments,
            sum.preprocess_ms_median + sum.segment_ms_median
        );
    }
    Ok(())
}

fn label(s: &[(String, String)]) -> String {
    if s.is_empty() {
        "(base)".into()
    } else {
        s.iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(" ")
    }
}
