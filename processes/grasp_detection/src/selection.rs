//! From the operator's selected segment to ranked, valid grasps: the work the pipeline process
//! does on a `SelectSegment` command, on plain data (the map's surface points as fusion's
//! points service returns them), so that it is tested and timed without iceoryx2.
//!
//! 1. The segment's and the surrounding scene's surface points (world frame) are brought into
//!    the robot base frame.
//! 2. The object's lower flank that the map gave its support (floor, table) goes back to the
//!    segment ([`crate::support`]).
//! 3. Antipodal candidates on the segment ([`crate::candidates::detect_oriented`]), the PCA
//!    normals oriented like the map's outward TSDF normals (an object fused from several
//!    views has no single viewpoint), every hand checked against the scene's points too;
//!    then the hands whose fingers reach into space none of the map's views saw free are
//!    dropped ([`crate::free_space`]; not when the views are unknown).
//! 4. Validation and ranking on the robot ([`crate::validate::GraspValidator`]) against the
//!    whole map (segment and scene), IK seeded from the arm's current joint positions; each
//!    grasp that passes is planned by the motion planner's library ([`crate::plan_check`])
//!    and dropped when it refuses.
//! 5. [`fill_message`] writes the ranked valid grasps into a `GraspCandidates` message.

use std::time::Instant;

use nalgebra::{Isometry3, Point3, Vector3};
use shared_types::map_service::SurfacePoint;
use shared_types::{GraspCandidate, GraspCandidates, MAX_GRASP_CANDIDATES, MAX_JOINTS, Pose};

use crate::candidates::{Candidate, DetectError, DetectStats, detect_oriented};
use crate::classifier::Scoring;
use crate::cloud::NormalOrientation;
use crate::free_space::{FreeSpaceParams, SeenSpace, ViewCamera};
use crate::grasp_image::HandPose;
use crate::hand::{DetectParams, HandGeometry};
use crate::plan_check::{PlanCheck, PlanCheckStats};
use crate::quality::GraspScorer;
use crate::support::{FlankStats, SupportParams, reclaim_flank};
use crate::validate::{GraspValidator, Rejections, ValidGrasp};

/// The outcome of one selection.
#[derive(Debug, Clone)]
pub struct SelectionResult {
    /// Antipodal candidates before validation (robot base frame), best `Q_GPD` first.
    pub candidates: Vec<Candidate>,
    /// Valid grasps ranked by `Q_grasp`, best first.
    pub valid: Vec<ValidGrasp>,
    /// Why the others were dropped.
    pub rejections: Rejections,
    /// Candidate generation statistics.
    pub detect_stats: DetectStats,
    /// What [`crate::support::reclaim_flank`] gave back to the segment.
    pub flank: FlankStats,
    /// What the motion planner said of the best valid grasps.
    pub plan_check: PlanCheckStats,
    /// What the free-space check did.
    pub free_space: FreeSpaceStats,
    /// Candidate generation and scoring time, ms.
    pub detect_ms: f64,
    /// Validation and ranking time, ms.
    pub validate_ms: f64,
}

/// The free-space check of one selection.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct FreeSpaceStats {
    /// Views the map was built from.
    pub views: usize,
    /// Candidates checked (0: the check did not run: disabled, or no views known).
    pub checked: usize,
    /// Candidates dropped: a finger reaches into space no view saw free.
    pub unseen: usize,
}

/// What a selection needs besides the map points.
#[allow(missing_debug_implementations)] // holds a `dyn GraspScorer`
pub struct SelectionContext<'a, 'r> {
    /// Where the robot base is in the map's world frame.
    pub world_from_base: Isometry3<f64>,
    /// Hand geometry.
    pub hand: &'a HandGeometry,
    /// Candidate generation settings.
    pub detect: &'a DetectParams,
    /// The support's flank given back to the segment.
    pub support: &'a SupportParams,
    /// The geometric `Q_GPD` that picks the finger placement within each orientation.
    pub scorer: &'a dyn GraspScorer,
    /// The final grasp quality: the geometric score, or the learned classifier re-scoring
    /// the candidates.
    pub scoring: &'a Scoring,
    /// The learned classifier scores at most this many candidates (0: all): first each
    /// sample's best, then the rest in geometric order, so that the set stays diverse.
    pub max_rescored: usize,
    /// Validation and ranking on the robot.
    pub validator: &'a mut GraspValidator<'r>,
    /// The motion planner's check of the best valid grasps (none: not checked).
    pub plan_check: Option<&'a mut PlanCheck>,
    /// Current joint positions (robot joint order): the IK seed.
    pub seed: &'a [f64],
    /// Camera position in the world frame, for points without a map normal nearby.
    pub fallback_viewpoint_world: Point3<f64>,
    /// The free-space check.
    pub free_space: &'a FreeSpaceParams,
    /// The camera poses the map was built from (world frame); empty: unknown, no
    /// free-space check.
    pub views: &'a [ViewCamera],
}

fn to_base(base_from_world: &Isometry3<f64>, p: &SurfacePoint) -> (Point3<f64>, Vector3<f64>) {
    let [x, y, z] = p.position_m.map(f64::from);
    let [nx, ny, nz] = p.normal.map(f64::from);
    (
        base_from_world * Point3::new(x, y, z),
        base_from_world.rotation * Vector3::new(nx, ny, nz),
    )
}

/// Detects, validates and ranks grasps on `segment` (surface points of the selected segment,
/// world frame) among `scene` (the surface points around it, world frame).
pub fn grasps_for_segment(
    segment: &[SurfacePoint],
    scene: &[SurfacePoint],
    ctx: SelectionContext<'_, '_>,
) -> Result<SelectionResult, DetectError> {
    ctx.support.validate().map_err(DetectError::Params)?;
    let (mut segment, mut scene) = (segment.to_vec(), scene.to_vec());
    let flank = reclaim_flank(&mut segment, &mut scene, ctx.support);
    let base_from_world = ctx.world_from_base.inverse();
    let (seg_points, seg_normals): (Vec<Point3<f64>>, Vec<Vector3<f64>>) =
        segment.iter().map(|p| to_base(&base_from_world, p)).unzip();
    let scene_points: Vec<Point3<f64>> = scene
        .iter()
        .map(|p| to_base(&base_from_world, p).0)
        .collect();
    let orientation = NormalOrientation::Reference {
        points: &seg_points,
        normals: &seg_normals,
        fallback_viewpoint: base_from_world * ctx.fallback_viewpoint_world,
    };
    let t0 = Instant::now();
    let (mut candidates, detect_stats) = detect_oriented(
        &seg_points,
        &scene_points,
        &orientation,
        ctx.hand,
        ctx.detect,
        ctx.scorer,
    )?;
    // Everything observed around the object: the free-space check's occluders and the
    // validation's collision map.
    let mut map = scene_points;
    map.extend_from_slice(&seg_points);
    let free_space = drop_unseen(&mut candidates, &map, &base_from_world, &ctx);
    if matches!(ctx.scoring, Scoring::Learned(_)) {
        limit_diverse(&mut candidates, ctx.max_rescored);
    }
    ctx.scoring.rescore(
        &seg_points,
        &(base_from_world * ctx.fallback_viewpoint_world),
        ctx.detect,
        &mut candidates,
    );
    let t1 = Instant::now();
    let (valid, rejections, plan_check) = match ctx.plan_check {
        Some(pc) => {
            pc.prepare(&map, ctx.seed);
            let (v, r) = ctx
                .validator
                .validate_with(&candidates, &map, ctx.seed, &mut |g| pc.verdict(g));
            (v, r, pc.stats())
        }
        None => {
            let (v, r) = ctx.validator.validate(&candidates, &map, ctx.seed);
            (v, r, PlanCheckStats::default())
        }
    };
    let t2 = Instant::now();
    Ok(SelectionResult {
        candidates,
        valid,
        rejections,
        detect_stats,
        flank,
        plan_check,
        free_space,
        detect_ms: (t1 - t0).as_secs_f64() * 1e3,
        validate_ms: (t2 - t1).as_secs_f64() * 1e3,
    })
}

/// Drops the candidates whose open fingers leave the space `ctx.views` saw free (`map`, the
/// segment's and the scene's points, as the views' occluders).
fn drop_unseen(
    candidates: &mut Vec<Candidate>,
    map: &[Point3<f64>],
    base_from_world: &Isometry3<f64>,
    ctx: &SelectionContext<'_, '_>,
) -> FreeSpaceStats {
    let mut stats = FreeSpaceStats {
        views: ctx.views.len(),
        ..FreeSpaceStats::default()
    };
    if !ctx.free_space.enabled || ctx.views.is_empty() {
        return stats;
    }
    let views: Vec<ViewCamera> = ctx
        .views
        .iter()
        .map(|v| ViewCamera {
            world_from_camera: base_from_world * v.world_from_camera,
            ..*v
        })
        .collect();
    let seen = SeenSpace::new(&views, map, *ctx.free_space);
    stats.checked = candidates.len();
    candidates.retain(|c| {
        let opening = ctx
            .hand
            .approach_opening(c.width, ctx.detect.preshape_margin);
        seen.hand_seen_free(ctx.hand, &HandPose::from(c), opening)
    });
    stats.unseen = stats.checked - candidates.len();
    stats
}

/// Keeps at most `max` of `candidates` (sorted best first; 0: keep all): each sample's best
/// first, then the others in order.
fn limit_diverse(candidates: &mut Vec<Candidate>, max: usize) {
    if max == 0 || candidates.len() <= max {
        return;
    }
    let mut seen = std::collections::HashSet::new();
    let (mut first, mut rest): (Vec<Candidate>, Vec<Candidate>) =
        candidates.drain(..).partition(|c| seen.insert(c.sample));
    first.truncate(max);
    rest.truncate(max - first.len());
    first.append(&mut rest);
    *candidates = first;
}

fn pose(iso: &Isometry3<f64>) -> Pose {
    let q = iso.rotation.quaternion();
    Pose {
        translation_m: iso.translation.vector.into(),
        rotation_xyzw: [q.i, q.j, q.k, q.w],
    }
}

fn joints(q: &[f64]) -> [f64; MAX_JOINTS] {
    let mut out = [0.0; MAX_JOINTS];
    for (o, v) in out.iter_mut().zip(q) {
        *o = *v;
    }
    out
}

/// Writes `result` for `segment_id` into `out` (header left to the caller): the first
/// [`MAX_GRASP_CANDIDATES`] ranked valid grasps, the counts of candidates and rejections.
pub fn fill_message(segment_id: u32, result: &SelectionResult, out: &mut GraspCandidates) {
    let n = result.valid.len().min(MAX_GRASP_CANDIDATES);
    out.segment_id = segment_id;
    out.candidate_count = n as u32;
    out.sampled = result.candidates.len() as u32;
    out.rejected_ik = result.rejections.ik;
    out.rejected_collision = result.rejections.collision;
    out.rejected_limits = result.rejections.limits;
    for (rank, (slot, g)) in out.candidates.iter_mut().zip(&result.valid).enumerate() {
        let c = &g.candidate;
        *slot = GraspCandidate {
            base_from_grasp: pose(&g.base_from_grasp),
            base_from_pregrasp: pose(&g.base_from_pregrasp),
            approach: c.approach.into(),
            closing: c.closing.into(),
            width_m: c.width,
            q_gpd: g.terms.q_gpd,
            q_com: g.terms.q_com,
            q_lim: g.terms.q_lim,
            q_sing: g.terms.q_sing,
            q_grasp: g.terms.q_grasp,
            ik_grasp: joints(&g.q_grasp),
            ik_pregrasp: joints(&g.q_pregrasp),
            rank: rank as u32,
            joint_count: g.q_grasp.len().min(MAX_JOINTS) as u32,
        };
    }
    for slot in &mut out.candidates[n..] {
        *slot = GraspCandidate::default();
    }
}
