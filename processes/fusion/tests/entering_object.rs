//! An object that enters the camera's view at the image border, as the arm sweeps the wrist
//! camera over the scene at 30 Hz, must become a map segment of its own (fusion README,
//! matching): in its first frame it is often inside its neighbour's segment, and without
//! `match_min_share` its own segment matched the neighbour's label in the frames after.

use std::path::Path;

use camera_ingest::look_at;
use fusion::eval::{EvalOptions, LabelSource, RunReport, run_views};
use fusion::labels::LabelParams;
use fusion::math::Rigid;
use nalgebra::{Point3, Vector3};

const SCENE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/rope_on_ground.toml"
);

/// A sweep from the ground beside the rope towards it: 0.45 m above the ground, looking
/// down and forward, 1 cm per frame (0.3 m/s at 30 Hz).
fn sweep() -> Vec<Rigid> {
    (0..40)
        .map(|i| {
            let y = -0.05 + 0.01 * i as f64;
            let eye = Point3::new(0.35, y, 0.45);
            let target = Point3::new(0.55, y + 0.02, 0.0);
            let iso = look_at(&eye, &target, &Vector3::z()).expect("a camera pose");
            Rigid::from_isometry(&iso)
        })
        .collect()
}

fn fuse(match_min_share: f32) -> RunReport {
    let mut opts = EvalOptions::default();
    opts.params.labels = LabelParams {
        match_min_share,
        ..opts.params.labels
    };
    run_views(
        Path::new(SCENE),
        &opts,
        true,
        LabelSource::Segmentation,
        &sweep(),
    )
    .expect("the sweep fuses")
}

#[test]
fn an_object_entering_at_the_image_border_gets_a_label_of_its_own() {
    let on = fuse(LabelParams::default().match_min_share);
    let off = fuse(0.0);
    let rope = |r: &RunReport| {
        r.objects
            .iter()
            .find(|o| o.name == "rope")
            .cloned()
            .expect("the rope is in the map")
    };
    let (on, off) = (rope(&on), rope(&off));
    eprintln!("with the share: {on:?}\nwithout: {off:?}");
    // A click on the rope selects a label that is mostly rope and holds most of it.
    assert!(on.own_share >= 0.8, "{on:?}");
    assert!(on.precision >= 0.5, "{on:?}");
    // The same sweep without the share: the rope went into the ground's label.
    assert!(
        off.precision < 0.5,
        "the sweep no longer shows the failure: {off:?}"
    );
}
