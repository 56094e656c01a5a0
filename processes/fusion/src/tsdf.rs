//! The TSDF map: hashed 8x8x8 voxel blocks in a [`Pool`], projective integration of depth
//! frames, and the label update of the segmented scene model.
//!
//! # Integration of one frame ([`TsdfMap::integrate`])
//!
//! 1. **Allocation along the truncation band.** Every `allocation_stride`-th pixel with a
//!    depth `d` in range spans the ray segment of depths `[d - τ, d + τ]`; the blocks this
//!    segment passes through are found by a 3D DDA over the block grid (exact, at most four
//!    per pixel at τ = 2 cm and 4 cm blocks). Neighbouring pixels mostly span the same blocks:
//!    a pixel whose segment starts and ends in the same blocks as the previous pixel's is
//!    skipped. Blocks are looked up in (or inserted into) the hash table; with an area of
//!    interest, only blocks intersecting the sphere grown by the margin are used. Each block
//!    is listed once per frame (a per-slot frame stamp).
//! 2. **Journal.** The pre-images of the listed blocks that belong to the committed map go to
//!    the undo area (file-backed pools only; see [`crate::pool`]).
//! 3. **Voxel update.** Each listed block is updated by projecting its voxel centres into the
//!    depth image (nearest pixel): `sdf = d - z` along the optical axis; voxels with
//!    `sdf < -τ` (occluded) are skipped, the others take `tsdf = min(sdf, τ)` into a running
//!    average with weight 1 per frame, or with the drop-off (`weight_dropoff`) 1 down to one
//!    voxel behind the surface and then linearly less, 0 at `-τ`; capped at `max_weight`.
//!    Camera coordinates are carried incrementally along each row of 8 voxels, so the inner
//!    loop is two divisions, a few multiplications and a depth lookup, over a contiguous
//!    8 KiB block.
//! 4. **Labels** (when the frame has a label image): voxels of the pass within the label band
//!    that project onto a labelled pixel are recorded with the frame segment they see, and the
//!    overlaps with their previous labels are counted; [`crate::labels`] matches, propagates
//!    and merges, then the confidence rule is applied once per recorded voxel.
//! 5. **Summaries and commit.** Per-block segment summaries of the changed blocks are
//!    recomputed and the transaction is committed.
//!
//! Nothing is allocated per frame once the scratch buffers have grown to the largest frame.

use shared_types::{
    BLOCK_EDGE_VOXELS, MAX_SEGMENTS, SegmentInfo, VOXELS_PER_BLOCK, Voxel, VoxelBlock,
};

use crate::hash::{BlockCoord, U64Map, pack};
use crate::labels::{LabelParams, Labeller, Matching, Overlap, vote};
use crate::math::{Aabb, Pinhole, Rigid, Sphere, Vec3, add, scale};
use crate::pool::{MAX_MERGES_PER_COMMIT, Pool, RecoveryReport};

const EDGE: usize = BLOCK_EDGE_VOXELS;

/// `floor(v)` as an integer, without the libm call `f32::floor` becomes on x86-64 without
/// SSE4.1 (block coordinates are far inside the `i32` range).
#[inline(always)]
fn floor_i32(v: f32) -> i32 {
    let i = v as i32;
    if (i as f32) > v { i - 1 } else { i }
}

/// Parameters of the TSDF (`[tsdf]` of `config/fusion.toml`, validated).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapParams {
    /// Voxel edge, metres.
    pub voxel_size_m: f32,
    /// Truncation distance τ, metres.
    pub truncation_m: f32,
    /// Cap of the integration weight (a whole number of frames).
    pub max_weight: f32,
    /// Weight drop-off behind the surface (as voxblox's): a measurement more than one voxel
    /// behind the observed surface (`sdf < -voxel`) counts with a weight falling linearly
    /// from 1 to 0 at `-truncation_m`; off, every measurement weighs 1.
    pub weight_dropoff: bool,
    /// Depths below this are ignored, metres.
    pub min_depth_m: f32,
    /// Depths above this are ignored, metres.
    pub max_depth_m: f32,
    /// Every n-th pixel (both axes) allocates blocks (1 = every pixel).
    pub allocation_stride: usize,
    /// Margin added to the area of interest's radius, metres.
    pub aoi_margin_m: f32,
    /// Smallest weight of a voxel used for surfaces, meshes and segment statistics.
    pub surface_min_weight: f32,
    /// Largest TSDF difference across a voxel edge that counts as a surface crossing, metres
    /// (larger jumps are the fronts of truncated, occluded regions).
    pub max_crossing_jump_m: f32,
    /// Slots whose memory is mapped in when the map is created, so that frames growing the
    /// map into them pay no page faults (a real-time pool, as in InfiniTAM); beyond them pages
    /// are mapped in 2 MiB steps as the map grows.
    pub preallocate_blocks: usize,
    /// Label update parameters.
    pub labels: LabelParams,
}

impl Default for MapParams {
    fn default() -> Self {
        Self {
            voxel_size_m: 0.005,
            truncation_m: 0.02,
            max_weight: 64.0,
            weight_dropoff: true,
            min_depth_m: 0.1,
            max_depth_m: 3.0,
            allocation_stride: 4,
            aoi_margin_m: 0.05,
            surface_min_weight: 1.0,
            max_crossing_jump_m: 0.02,
            preallocate_blocks: 8192,
            labels: LabelParams::default(),
        }
    }
}

/// A depth image with its camera, as plain data (borrowed from a message or a file).
#[derive(Debug, Clone, Copy)]
pub struct DepthView<'a> {
    /// Depth in units of `depth_scale_m`, row-major, `width * height`; 0 = no measurement.
    pub depth: &'a [u16],
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Metres per depth unit.
    pub depth_scale_m: f32,
    /// Intrinsics of this image.
    pub intrinsics: Pinhole,
    /// Pose of the optical frame in the world.
    pub world_from_camera: Rigid,
    /// `header.sequence` of the depth frame.
    pub sequence: u64,
    /// `header.stamp_ns` of the depth frame.
    pub stamp_ns: u64,
}

/// A label image of a depth frame (possibly at a lower resolution, with its own intrinsics).
#[derive(Debug, Clone, Copy)]
pub struct LabelView<'a> {
    /// Labels, row-major, `width * height`; 0 = no segment.
    pub labels: &'a [u16],
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Intrinsics of the label image.
    pub intrinsics: Pinhole,
}

/// A frame that cannot be integrated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    /// The depth buffer does not hold `width * height` values, or the size is zero.
    #[error("depth image {width}x{height} needs {expected} values, the buffer holds {len}")]
    DepthSize {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// `width * height`.
        expected: usize,
        /// Values given.
        len: usize,
    },
    /// The label buffer does not hold `width * height` values, or the size is zero.
    #[error("label image {width}x{height} needs {expected} values, the buffer holds {len}")]
    LabelSize {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// `width * height`.
        expected: usize,
        /// Values given.
        len: usize,
    },
    /// Intrinsics or depth scale unusable.
    #[error("unusable camera: {0}")]
    Camera(String),
}

/// What one transaction did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameStats {
    /// Blocks the frame's truncation band touched.
    pub touched_blocks: usize,
    /// Band segments walked through the block grid (pixels whose band changed blocks).
    pub segments_walked: usize,
    /// Block visits of those walks.
    pub block_visits: usize,
    /// Blocks allocated by the frame.
    pub new_blocks: usize,
    /// Blocks not allocated because the pool is full.
    pub dropped_blocks: usize,
    /// Blocks whose voxels changed (published).
    pub changed_blocks: usize,
    /// Voxels updated.
    pub updated_voxels: usize,
    /// Voxels that took part in the label update.
    pub label_voxels: usize,
    /// New map labels.
    pub new_labels: u32,
    /// Label merges.
    pub merges: usize,
    /// Time of step 1 (allocation), microseconds.
    pub allocate_us: u32,
    /// Time of steps 2 and 3 (journal and voxel update), microseconds.
    pub update_us: u32,
    /// Time of step 4 (labels), microseconds.
    pub labels_us: u32,
    /// Time of step 5 (summaries and commit), microseconds.
    pub commit_us: u32,
}

/// Per-block statistics of the surface voxels of up to this many labels.
pub const SUMMARY_LABELS: usize = 4;

/// Surface-voxel statistics of one label within one block, in global voxel coordinates
/// (voxel `g` has its centre at `(g + 0.5) * voxel_size`), so that sums are exact and do not
/// depend on the order in which voxels were added.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LabelStat {
    /// The label (0: unused entry).
    pub label: u32,
    /// Surface voxels.
    pub count: u32,
    /// Sum of the global voxel coordinates.
    pub sum: [i64; 3],
    /// Sum of the confidences (whole numbers).
    pub confidence_sum: u64,
    /// Bounding box, global voxel coordinates (inclusive).
    pub min: [i32; 3],
    /// Bounding box, global voxel coordinates (inclusive).
    pub max: [i32; 3],
}

impl LabelStat {
    fn add(&mut self, g: [i32; 3], confidence: f32) {
        if self.count == 0 {
            self.min = g;
            self.max = g;
        }
        self.count += 1;
        self.confidence_sum += confidence.max(0.0) as u64;
        for k in 0..3 {
            self.sum[k] += i64::from(g[k]);
            self.min[k] = self.min[k].min(g[k]);
            self.max[k] = self.max[k].max(g[k]);
        }
    }
}

/// Surface-voxel statistics of one block (the labels with the most voxels).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BlockSummary {
    /// Entries, the first `len` valid, by decreasing count.
    pub stats: [LabelStat; SUMMARY_LABELS],
    /// Valid entries.
    pub len: u8,
    /// Whether the block has an observed voxel behind a surface (`tsdf < 0`): blocks
    /// without, whose positive neighbours have none either, hold no surface crossing.
    pub has_negative: bool,
}

/// Records voxel `idx` of `slot` (camera point `q`, `inv = 1 / q.z`) for the label update
/// when it projects onto a labelled pixel (step 4). Kept out of the voxel loop, which then
/// needs fewer registers.
#[inline(never)]
fn record_label(
    records: &mut Vec<LabelRecord>,
    l: &LabelView<'_>,
    q: Vec3,
    inv: f32,
    slot: u32,
    idx: usize,
) {
    let lk = l.intrinsics;
    let lu = lk.fx * q[0] * inv + lk.cx;
    let lv = lk.fy * q[1] * inv + lk.cy;
    if !(lu >= -0.5 && lv >= -0.5) {
        return;
    }
    let (lui, lvi) = ((lu + 0.5) as usize, (lv + 0.5) as usize);
    if lui >= l.width || lvi >= l.height {
        return;
    }
    let s = l.labels[lvi * l.width + lui];
    if s != 0 {
        records.push(LabelRecord {
            slot,
            voxel: idx as u16,
            frame_label: s,
        });
    }
}

/// Whether label image `l` is depth image `d` subsampled by `s` in {1, 2, 4} with the
/// segmentation's block convention (label pixel `u'` covers depth pixels `s u' ..= s u' + s - 1`:
/// `f' = f / s`, `c' = (c - (s - 1) / 2) / s`): then the label of a voxel is read at the depth
/// pixel's block instead of projecting it again. Returns `(log2 s, label width)`.
fn label_shift(d: &DepthView<'_>, l: &LabelView<'_>) -> Option<(u32, usize)> {
    [1usize, 2, 4].into_iter().find_map(|s| {
        let sf = s as f32;
        let o = (sf - 1.0) / 2.0;
        let (k, lk) = (d.intrinsics, l.intrinsics);
        let close = |a: f32, b: f32| (a - b).abs() <= 1e-4 * a.abs().max(1.0);
        (l.width == d.width / s
            && l.height == d.height / s
            && close(lk.fx, k.fx / sf)
            && close(lk.fy, k.fy / sf)
            && close(lk.cx, (k.cx - o) / sf)
            && close(lk.cy, (k.cy - o) / sf))
        .then(|| (s.trailing_zeros(), l.width))
    })
}

/// One voxel recorded for the label update.
#[derive(Debug, Clone, Copy)]
struct LabelRecord {
    slot: u32,
    voxel: u16,
    frame_label: u16,
}

/// The map.
#[derive(Debug)]
pub struct TsdfMap {
    params: MapParams,
    pool: Pool,
    index: U64Map,
    mark: Vec<u32>,
    stamp: u32,
    touched: Vec<u32>,
    changed: Vec<u32>,
    changed_mark: Vec<u32>,
    summaries: Vec<BlockSummary>,
    /// Stamp of the frame in which each slot's summary was made (and kept up to date).
    summary_mark: Vec<u32>,
    labeller: Labeller,
    records: Vec<LabelRecord>,
    overlap: U64Map,
    overlaps: Vec<Overlap>,
    /// Boundary pixel pairs of touching frame segments, and the touching pairs.
    adjacency: U64Map,
    adjacent: Vec<(u16, u16)>,
    segment_voxels: Vec<u32>,
    used_segments: Vec<u16>,
    segment_list: Vec<(u16, u32)>,
    matching: Matching,
    frame_map: Vec<u32>,
    recovery: RecoveryReport,
    crash_in_frame: Option<u64>,
    /// Blocks handled in the frame of the stamp: `(key, stamp)` per cache line.
    recent: Vec<(u64, u32)>,
    /// `(log2 s, label width)` when the frame's label image is its depth image subsampled by
    /// `s` in {1, 2, 4} (label pixel `(u >> log2 s, v >> log2 s)`), see [`label_shift`].
    label_shift: Option<(u32, usize)>,
    /// Whether the CPU runs the AVX2 builds of the hot loops.
    #[cfg(target_arch = "x86_64")]
    avx2: bool,
}

const RECENT_BITS: u32 = 10;
/// Slots whose pages are mapped in at once when the first of them is allocated (2 MiB).
const PREFAULT_BLOCKS: usize = 256;

/// Reusable buffer of [`TsdfMap::segments`].
#[derive(Debug, Default)]
pub struct SegmentScratch {
    acc: Vec<LabelStat>,
}

impl TsdfMap {
    /// A map in `pool`. A recovered pool's blocks are indexed, merges of the last commit are
    /// re-applied and the segment summaries are rebuilt.
    pub fn new(params: MapParams, pool: Pool, recovery: RecoveryReport) -> Self {
        let capacity = pool.capacity();
        let mut map = Self {
            params,
            pool,
            index: U64Map::with_capacity(capacity),
            mark: Vec::new(),
            stamp: 0,
            touched: Vec::new(),
            changed: Vec::new(),
            changed_mark: Vec::new(),
            summaries: Vec::new(),
            summary_mark: Vec::new(),
            labeller: Labeller::new(),
            records: Vec::new(),
            overlap: U64Map::with_capacity(1 << 14),
            overlaps: Vec::new(),
            adjacency: U64Map::with_capacity(1 << 12),
            adjacent: Vec::new(),
            segment_voxels: vec![0; 1 << 16],
            used_segments: Vec::new(),
            segment_list: Vec::new(),
            matching: Matching::default(),
            frame_map: vec![0; 1 << 16],
            recovery,
            crash_in_frame: None,
            recent: vec![(crate::hash::EMPTY_KEY, 0); 1 << RECENT_BITS],
            label_shift: None,
            #[cfg(target_arch = "x86_64")]
            avx2: std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma"),
        };
        map.rebuild_index();
        map.grow_slots(map.slot_count());
        let pre = params.preallocate_blocks.min(capacity);
        map.pool.prefault(0..pre);
        map.grow_slots(pre);
        let state = *map.pool.committed();
        let merges: Vec<[u32; 2]> =
            state.merges[..(state.merge_count as usize).min(MAX_MERGES_PER_COMMIT)].to_vec();
        if !merges.is_empty() {
            // Idempotent redo of the last commit's merges (a crash may have cut them short).
            for [from, into] in merges {
                map.relabel_all(from, into, false);
            }
            map.pool.commit();
        }
        for slot in 0..map.slot_count() {
            map.summaries[slot] = map.summarise(slot);
        }
        map
    }

    /// An in-memory map (anonymous pool, no journal).
    pub fn in_memory(params: MapParams, capacity: usize) -> Result<Self, crate::pool::PoolError> {
        let pool = Pool::anonymous(capacity, params.voxel_size_m, params.truncation_m)?;
        Ok(Self::new(params, pool, RecoveryReport::default()))
    }

    /// Sizes the per-slot RAM arrays for `n` slots (they grow with the map, not the pool).
    fn grow_slots(&mut self, n: usize) {
        if self.summaries.len() < n {
            let n = n
                .max(self.summaries.len() * 2)
                .min(self.pool.capacity())
                .max(n);
            self.summaries.resize(n, BlockSummary::default());
            self.mark.resize(n, 0);
            self.changed_mark.resize(n, 0);
            self.summary_mark.resize(n, 0);
        }
    }

    fn rebuild_index(&mut self) {
        self.index.clear();
        for slot in 0..self.slot_count() {
            let c = self.pool.block(slot).block_index;
            if let Some(key) = pack(c) {
                self.index.insert(key, slot as u32);
            }
        }
    }

    /// The parameters.
    pub fn params(&self) -> &MapParams {
        &self.params
    }

    /// What opening the pool found.
    pub fn recovery(&self) -> &RecoveryReport {
        &self.recovery
    }

    /// The pool (blocks and committed state).
    pub fn pool(&self) -> &Pool {
        &self.pool
    }

    /// Blocks in the map.
    pub fn slot_count(&self) -> usize {
        self.pool.state().slot_count as usize
    }

    /// Depth frames integrated since the map was created or reset.
    pub fn frames_integrated(&self) -> u64 {
        self.pool.state().frames_integrated
    }

    /// Label frames applied since the map was created or reset.
    pub fn label_frames(&self) -> u64 {
        self.pool.state().label_frames
    }

    /// The block in slot `slot`.
    pub fn block(&self, slot: usize) -> &VoxelBlock {
        self.pool.block(slot)
    }

    /// The slot of block `c`, if allocated.
    #[inline]
    pub fn slot_of(&self, c: BlockCoord) -> Option<u32> {
        pack(c).and_then(|k| self.index.get(k))
    }

    /// The per-block summary of slot `slot`.
    pub fn summary(&self, slot: usize) -> &BlockSummary {
        &self.summaries[slot]
    }

    /// The matching of the last label frame (assignment, merges, protected labels).
    pub fn last_matching(&self) -> &Matching {
        &self.matching
    }

    /// The slots changed by the last transaction, ascending.
    pub fn changed_slots(&self) -> &[u32] {
        &self.changed
    }

    /// Block edge length, metres.
    pub fn block_size_m(&self) -> f32 {
        self.params.voxel_size_m * EDGE as f32
    }

    /// The area of interest grown by the margin, if set.
    pub fn area_of_interest(&self) -> Option<Sphere> {
        let s = self.pool.state();
        (s.aoi_set != 0).then_some(Sphere {
            center: s.aoi_center_m,
            radius: s.aoi_radius_m,
        })
    }

    fn aoi_with_margin(&self) -> Option<Sphere> {
        self.area_of_interest().map(|s| Sphere {
            center: s.center,
            radius: s.radius + self.params.aoi_margin_m,
        })
    }

    /// The world box of block `c`.
    pub fn block_aabb(&self, c: BlockCoord) -> Aabb {
        let b = self.block_size_m();
        let min = [c[0] as f32 * b, c[1] as f32 * b, c[2] as f32 * b];
        Aabb {
            min,
            max: min.map(|v| v + b),
        }
    }

    /// Centre of voxel `(x, y, z)` of block `c`, world frame.
    #[inline]
    pub fn voxel_center(&self, c: BlockCoord, x: usize, y: usize, z: usize) -> Vec3 {
        let vs = self.params.voxel_size_m;
        [
            (c[0] as f32 * EDGE as f32 + x as f32 + 0.5) * vs,
            (c[1] as f32 * EDGE as f32 + y as f32 + 0.5) * vs,
            (c[2] as f32 * EDGE as f32 + z as f32 + 0.5) * vs,
        ]
    }

    /// Sets (or with `None` clears) the area of interest, as one transaction.
    pub fn set_area_of_interest(&mut self, aoi: Option<Sphere>) {
        self.changed.clear();
        let s = self.pool.state_mut();
        match aoi {
            Some(a) => {
                s.aoi_set = 1;
                s.aoi_center_m = a.center;
                s.aoi_radius_m = a.radius;
            }
            None => {
                s.aoi_set = 0;
                s.aoi_center_m = [0.0; 3];
                s.aoi_radius_m = 0.0;
            }
        }
        self.pool.commit();
    }

    /// Forgets every block, label and the area of interest, as one transaction.
    pub fn reset(&mut self) {
        let g = self.pool.committed().generation;
        *self.pool.state_mut() = crate::pool::CommitRecord::empty(g);
        self.pool.commit();
        self.index.clear();
        self.labeller.clear();
        self.changed.clear();
    }

    fn check_frame(
        depth: &DepthView<'_>,
        labels: Option<&LabelView<'_>>,
    ) -> Result<(), FrameError> {
        let expected = depth.width * depth.height;
        if expected == 0 || depth.depth.len() != expected {
            return Err(FrameError::DepthSize {
                width: depth.width,
                height: depth.height,
                expected,
                len: depth.depth.len(),
            });
        }
        if !depth.intrinsics.is_usable() {
            return Err(FrameError::Camera(format!(
                "depth intrinsics {:?}",
                depth.intrinsics
            )));
        }
        if !(depth.depth_scale_m.is_finite() && depth.depth_scale_m > 0.0) {
            return Err(FrameError::Camera(format!(
                "depth scale {}",
                depth.depth_scale_m
            )));
        }
        if let Some(l) = labels {
            let expected = l.width * l.height;
            if expected == 0 || l.labels.len() != expected {
                return Err(FrameError::LabelSize {
                    width: l.width,
                    height: l.height,
                    expected,
                    len: l.labels.len(),
                });
            }
            if !l.intrinsics.is_usable() {
                return Err(FrameError::Camera(format!(
                    "label intrinsics {:?}",
                    l.intrinsics
                )));
            }
        }
        Ok(())
    }

    /// Crash injection for the recovery tests: abort the process half-way through the voxel
    /// update of the `n`-th integrated frame (counted from the map's creation or reset).
    #[doc(hidden)]
    pub fn crash_in_frame(&mut self, n: Option<u64>) {
        self.crash_in_frame = n;
    }

    /// Integrates a depth frame, with its label image when given, as one transaction.
    pub fn integrate(
        &mut self,
        depth: &DepthView<'_>,
        labels: Option<&LabelView<'_>>,
    ) -> Result<FrameStats, FrameError> {
        self.run_frame(depth, labels, true)
    }

    /// Applies a label image whose depth frame was integrated before (labels that arrived
    /// late): the same pass without changing the TSDF, as one transaction.
    pub fn apply_labels(
        &mut self,
        depth: &DepthView<'_>,
        labels: &LabelView<'_>,
    ) -> Result<FrameStats, FrameError> {
        self.run_frame(depth, Some(labels), false)
    }

    fn next_stamp(&mut self) -> u32 {
        if self.stamp == u32::MAX - 1 {
            self.mark.fill(0);
            self.changed_mark.fill(0);
            self.summary_mark.fill(0);
            self.recent.fill((crate::hash::EMPTY_KEY, 0));
            self.stamp = 0;
        }
        self.stamp += 1;
        self.stamp
    }

    fn run_frame(
        &mut self,
        depth: &DepthView<'_>,
        labels: Option<&LabelView<'_>>,
        update_tsdf: bool,
    ) -> Result<FrameStats, FrameError> {
        Self::check_frame(depth, labels)?;
        let stamp = self.next_stamp();
        let mut stats = FrameStats::default();
        let t0 = std::time::Instant::now();
        let us = |t: std::time::Instant| t.elapsed().as_micros().min(u128::from(u32::MAX)) as u32;
        self.touched.clear();
        self.changed.clear();
        self.allocate(depth, update_tsdf, stamp, &mut stats);
        self.touched.sort_unstable();
        stats.allocate_us = us(t0);
        let t1 = std::time::Instant::now();
        stats.touched_blocks = self.touched.len();
        self.pool.preserve(self.touched.iter().copied());
        self.records.clear();
        let camera_from_world = depth.world_from_camera.inverse();
        self.label_shift = labels.and_then(|l| label_shift(depth, l));
        let touched = std::mem::take(&mut self.touched);
        let crash_at = match self.crash_in_frame {
            Some(n) if update_tsdf && self.pool.state().frames_integrated + 1 == n => {
                touched.len() / 2
            }
            _ => usize::MAX,
        };
        for (i, &slot) in touched.iter().enumerate() {
            if i == crash_at {
                tracing::error!(
                    frame = self.pool.state().frames_integrated + 1,
                    "crashing on purpose half-way through the frame (crash injection)"
                );
                std::process::abort();
            }
            let (changed, updated, surface_changed) =
                self.integrate_block(slot, &camera_from_world, depth, labels, update_tsdf);
            stats.updated_voxels += updated;
            if changed {
                self.mark_changed(slot, stamp);
                // Summarised now, while the block is in the cache (unless only free space
                // away from any surface changed: then the summary still holds); the label
                // votes below patch it (or have it summarised again).
                if surface_changed {
                    self.summaries[slot as usize] = self.summarise(slot as usize);
                }
                self.summary_mark[slot as usize] = stamp;
            }
        }
        self.touched = touched;
        stats.update_us = us(t1);
        let t2 = std::time::Instant::now();
        if let Some(l) = labels {
            self.update_labels(stamp, l, &mut stats);
        }
        stats.labels_us = us(t2);
        let t3 = std::time::Instant::now();
        self.changed.sort_unstable();
        for i in 0..self.changed.len() {
            let slot = self.changed[i] as usize;
            if self.summary_mark[slot] != stamp {
                self.summaries[slot] = self.summarise(slot);
                self.summary_mark[slot] = stamp;
            }
        }
        stats.changed_blocks = self.changed.len();
        let st = self.pool.state_mut();
        if update_tsdf {
            st.frames_integrated += 1;
            st.last_depth_sequence = depth.sequence;
            st.last_depth_stamp_ns = depth.stamp_ns;
        }
        if labels.is_some() {
            st.label_frames += 1;
        }
        self.pool.commit();
        stats.commit_us = us(t3);
        Ok(stats)
    }

    #[inline]
    fn mark_changed(&mut self, slot: u32, stamp: u32) {
        if self.changed_mark[slot as usize] != stamp {
            self.changed_mark[slot as usize] = stamp;
            self.changed.push(slot);
        }
    }

    /// Step 1: the blocks of the truncation band (allocating unless `!allocate`).
    fn allocate(
        &mut self,
        depth: &DepthView<'_>,
        allocate: bool,
        stamp: u32,
        stats: &mut FrameStats,
    ) {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: the CPU has AVX2 and FMA (checked at construction).
            return unsafe { self.allocate_avx2(depth, allocate, stamp, stats) };
        }
        self.allocate_any(depth, allocate, stamp, stats)
    }

    /// [`Self::allocate_any`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn allocate_avx2(
        &mut self,
        depth: &DepthView<'_>,
        allocate: bool,
        stamp: u32,
        stats: &mut FrameStats,
    ) {
        self.allocate_any(depth, allocate, stamp, stats)
    }

    #[inline(always)]
    fn allocate_any(
        &mut self,
        depth: &DepthView<'_>,
        allocate: bool,
        stamp: u32,
        stats: &mut FrameStats,
    ) {
        const LANES: usize = 8;
        let p = self.params;
        let k = depth.intrinsics;
        let cam = depth.world_from_camera;
        let inv_block = 1.0 / (p.voxel_size_m * EDGE as f32);
        let t = scale(cam.translation, inv_block);
        let du = scale(cam.column(0), 1.0 / k.fx * inv_block);
        let stride = p.allocation_stride.max(1);
        let aoi = self.aoi_with_margin();
        let (w, h) = (depth.width, depth.height);
        let samples = w.div_ceil(stride);
        let (trunc, scale_m, min_d, max_d) = (
            p.truncation_m,
            depth.depth_scale_m,
            p.min_depth_m,
            p.max_depth_m,
        );
        let mut prev = (u64::MAX, u64::MAX);
        for v in (0..h).step_by(stride) {
            let row = &depth.depth[v * w..(v + 1) * w];
            let ry = (v as f32 - k.cy) / k.fy;
            // Ray direction (z = 1) of pixel (0, v), in block units per metre of depth.
            let base = scale(cam.rotate([-k.cx / k.fx, ry, 1.0]), inv_block);
            // Eight sampled pixels at a time: the arithmetic runs side by side (vectorised),
            // the block walk only for pixels whose band changes blocks.
            for i0 in (0..samples).step_by(LANES) {
                let mut d = [0.0f32; LANES];
                let mut uf = [0.0f32; LANES];
                for j in 0..LANES {
                    let u = ((i0 + j).min(samples - 1)) * stride;
                    d[j] = row[u] as f32 * scale_m;
                    uf[j] = u as f32;
                }
                let mut a = [[0.0f32; LANES]; 3];
                let mut b = [[0.0f32; LANES]; 3];
                let mut ka = [0u64; LANES];
                let mut kb = [0u64; LANES];
                for c in 0..3 {
                    for j in 0..LANES {
                        let dir = base[c] + du[c] * uf[j];
                        a[c][j] = t[c] + dir * (d[j] - trunc).max(0.0);
                        b[c][j] = t[c] + dir * (d[j] + trunc);
                        // Packed block coordinates of both ends (compared with the previous
                        // pixel's as one word each).
                        ka[j] = (ka[j] << 21) | (floor_i32(a[c][j]) as u32 & 0x1F_FFFF) as u64;
                        kb[j] = (kb[j] << 21) | (floor_i32(b[c][j]) as u32 & 0x1F_FFFF) as u64;
                    }
                }
                for j in 0..LANES.min(samples - i0) {
                    if !(d[j] >= min_d && d[j] <= max_d) {
                        continue;
                    }
                    if (ka[j], kb[j]) == prev {
                        continue;
                    }
                    prev = (ka[j], kb[j]);
                    stats.segments_walked += 1;
                    let pa = [a[0][j], a[1][j], a[2][j]];
                    let pb = [b[0][j], b[1][j], b[2][j]];
                    self.traverse(
                        pa,
                        pb,
                        pa.map(floor_i32),
                        pb.map(floor_i32),
                        aoi.as_ref(),
                        allocate,
                        stamp,
                        stats,
                    );
                }
            }
        }
    }

    /// 3D DDA over the block grid from `a` to `b` (block units).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn traverse(
        &mut self,
        a: Vec3,
        b: Vec3,
        start: BlockCoord,
        end: BlockCoord,
        aoi: Option<&Sphere>,
        allocate: bool,
        stamp: u32,
        stats: &mut FrameStats,
    ) {
        let mut cur = start;
        self.touch(cur, aoi, allocate, stamp, stats);
        if cur == end {
            return;
        }
        let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let mut step = [0i32; 3];
        let mut t_max = [f32::INFINITY; 3];
        let mut t_delta = [f32::INFINITY; 3];
        for k in 0..3 {
            if d[k] > 0.0 {
                step[k] = 1;
                t_max[k] = ((cur[k] + 1) as f32 - a[k]) / d[k];
                t_delta[k] = 1.0 / d[k];
            } else if d[k] < 0.0 {
                step[k] = -1;
                t_max[k] = (cur[k] as f32 - a[k]) / d[k];
                t_delta[k] = -1.0 / d[k];
            }
        }
        for _ in 0..12 {
            let k = if t_max[0] < t_max[1] {
                if t_max[0] < t_max[2] { 0 } else { 2 }
            } else if t_max[1] < t_max[2] {
                1
            } else {
                2
            };
            if t_max[k] > 1.0 {
                break;
            }
            cur[k] += step[k];
            t_max[k] += t_delta[k];
            self.touch(cur, aoi, allocate, stamp, stats);
            if cur == end {
                return;
            }
        }
        // Rounding may stop the walk one block short.
        self.touch(end, aoi, allocate, stamp, stats);
    }

    #[inline]
    fn touch(
        &mut self,
        c: BlockCoord,
        aoi: Option<&Sphere>,
        allocate: bool,
        stamp: u32,
        stats: &mut FrameStats,
    ) {
        stats.block_visits += 1;
        let Some(key) = pack(c) else { return };
        // Neighbouring pixels span the same few blocks: a small direct-mapped cache of the
        // blocks handled in this frame saves most hash lookups.
        let line = (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> (64 - RECENT_BITS)) as usize;
        if self.recent[line] == (key, stamp) {
            return;
        }
        self.recent[line] = (key, stamp);
        match self.index.get(key) {
            Some(slot) => {
                let s = slot as usize;
                if self.mark[s] != stamp {
                    self.mark[s] = stamp;
                    if aoi.is_none_or(|a| a.intersects(&self.block_aabb(c))) {
                        self.touched.push(slot);
                    }
                }
            }
            None => {
                if !allocate || !aoi.is_none_or(|a| a.intersects(&self.block_aabb(c))) {
                    return;
                }
                let slot = self.pool.state().slot_count as usize;
                if slot >= self.pool.capacity() || !self.index.insert(key, slot as u32) {
                    stats.dropped_blocks += 1;
                    return;
                }
                self.pool.state_mut().slot_count += 1;
                self.grow_slots(slot + 1);
                if slot >= self.params.preallocate_blocks && slot.is_multiple_of(PREFAULT_BLOCKS) {
                    // The pages of the next run of slots in one go.
                    self.pool.prefault(slot..slot + PREFAULT_BLOCKS);
                }
                let block = self.pool.block_mut(slot);
                block.block_index = c;
                block.reserved = 0;
                block.voxels.fill(Voxel::default());
                self.summaries[slot] = BlockSummary::default();
                self.mark[slot] = stamp;
                self.touched.push(slot as u32);
                stats.new_blocks += 1;
            }
        }
    }

    /// Step 3 (and the recording of step 4) for one block; returns (changed, voxels updated).
    fn integrate_block(
        &mut self,
        slot: u32,
        camera_from_world: &Rigid,
        depth: &DepthView<'_>,
        labels: Option<&LabelView<'_>>,
        update_tsdf: bool,
    ) -> (bool, usize, bool) {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: the CPU has AVX2 and FMA (checked at construction).
            return unsafe {
                match (labels, update_tsdf) {
                    (Some(_), true) => {
                        self.integrate_block_simd::<true>(slot, camera_from_world, depth, labels)
                    }
                    (None, true) => {
                        self.integrate_block_simd::<false>(slot, camera_from_world, depth, None)
                    }
                    _ => self.integrate_block_avx2(
                        slot,
                        camera_from_world,
                        depth,
                        labels,
                        update_tsdf,
                    ),
                }
            };
        }
        self.integrate_block_any(slot, camera_from_world, depth, labels, update_tsdf)
    }

    /// [`Self::integrate_block_any`] compiled for AVX2 (8 voxels of a row per instruction).
    /// Rust never contracts `a * b + c` into an FMA on its own, so the results are those of
    /// the baseline build bit for bit.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn integrate_block_avx2(
        &mut self,
        slot: u32,
        camera_from_world: &Rigid,
        depth: &DepthView<'_>,
        labels: Option<&LabelView<'_>>,
        update_tsdf: bool,
    ) -> (bool, usize, bool) {
        self.integrate_block_any(slot, camera_from_world, depth, labels, update_tsdf)
    }

    #[inline(always)]
    fn integrate_block_any(
        &mut self,
        slot: u32,
        camera_from_world: &Rigid,
        depth: &DepthView<'_>,
        labels: Option<&LabelView<'_>>,
        update_tsdf: bool,
    ) -> (bool, usize, bool) {
        match (labels, update_tsdf) {
            (Some(l), true) => {
                self.integrate_block_with::<true, true>(slot, camera_from_world, depth, Some(l))
            }
            (Some(l), false) => {
                self.integrate_block_with::<true, false>(slot, camera_from_world, depth, Some(l))
            }
            (None, true) => {
                self.integrate_block_with::<false, true>(slot, camera_from_world, depth, None)
            }
            (None, false) => (false, 0, false),
        }
    }

    /// The voxel loop, specialised on whether labels are recorded and the TSDF is updated.
    #[inline(always)]
    fn integrate_block_with<const LABELS: bool, const TSDF: bool>(
        &mut self,
        slot: u32,
        camera_from_world: &Rigid,
        depth: &DepthView<'_>,
        labels: Option<&LabelView<'_>>,
    ) -> (bool, usize, bool) {
        let p = self.params;
        let vs = p.voxel_size_m;
        let c = self.pool.block(slot as usize).block_index;
        let origin = self.voxel_center(c, 0, 0, 0);
        let p000 = camera_from_world.apply(origin);
        let dx = scale(camera_from_world.column(0), vs);
        let dy = scale(camera_from_world.column(1), vs);
        let dz = scale(camera_from_world.column(2), vs);
        let k = depth.intrinsics;
        let (w, h) = (depth.width, depth.height);
        let (wf, hf) = (w as f32 - 0.5, h as f32 - 0.5);
        let trunc = p.truncation_m;
        let band = p.labels.band_voxels * vs;
        let min_z = p.min_depth_m.clamp(1e-3, 0.05);
        let scale_m = depth.depth_scale_m;
        let (min_d, max_d, max_w) = (p.min_depth_m, p.max_depth_m, p.max_weight);
        let img = depth.depth;
        // Drop-off: weight `min(1, (τ + sdf) / (τ - voxel))`, i.e. 1 down to one voxel behind
        // the surface, 0 at -τ (such voxels are left alone).
        let dropoff = p.weight_dropoff;
        let inv_span = 1.0 / (trunc - vs).max(1e-6);
        let voxels = &mut self.pool.block_mut(slot as usize).voxels;
        let mut updated = 0usize;
        let mut surface_changed = false;
        let min_w = p.surface_min_weight;
        let label_shift = self.label_shift;
        const XS: [f32; EDGE] = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        for z in 0..EDGE {
            for y in 0..EDGE {
                let rs = add(add(p000, scale(dy, y as f32)), scale(dz, z as f32));
                let row = (z * EDGE + y) * EDGE;
                // The row's 8 voxels side by side (vectorised): camera point, projection.
                let mut qz = [0.0f32; EDGE];
                let mut uf = [0.0f32; EDGE];
                let mut vf = [0.0f32; EDGE];
                let mut inv = [0.0f32; EDGE];
                for x in 0..EDGE {
                    let qx = rs[0] + dx[0] * XS[x];
                    let qy = rs[1] + dx[1] * XS[x];
                    qz[x] = rs[2] + dx[2] * XS[x];
                    inv[x] = 1.0 / qz[x];
                    uf[x] = k.fx * qx * inv[x] + k.cx;
                    vf[x] = k.fy * qy * inv[x] + k.cy;
                }
                // Pixel of each voxel (0 where it projects outside), branch-free so that it
                // vectorises; then the 8 depth loads side by side (their misses overlap).
                let mut px = [0u32; EDGE];
                let mut uis = [0u32; EDGE];
                let mut vis = [0u32; EDGE];
                let mut inside = [0u32; EDGE];
                for x in 0..EDGE {
                    let ok = (qz[x] > min_z)
                        & (uf[x] >= -0.5)
                        & (uf[x] < wf)
                        & (vf[x] >= -0.5)
                        & (vf[x] < hf);
                    // In range when `ok` (|values| < image size); 0 otherwise.
                    let ui = if ok { (uf[x] + 0.5) as i32 } else { 0 };
                    let vi = if ok { (vf[x] + 0.5) as i32 } else { 0 };
                    px[x] = (vi * w as i32 + ui) as u32;
                    uis[x] = ui as u32;
                    vis[x] = vi as u32;
                    inside[x] = ok as u32;
                }
                let mut raws = [0u16; EDGE];
                for x in 0..EDGE {
                    raws[x] = img[px[x] as usize];
                }
                // The measurement of each voxel, side by side: signed distance and validity.
                let mut sdf = [0.0f32; EDGE];
                let mut omega = [1.0f32; EDGE];
                let mut valid = 0u32;
                for x in 0..EDGE {
                    let d = raws[x] as f32 * scale_m;
                    sdf[x] = d - qz[x];
                    if dropoff {
                        omega[x] = ((trunc + sdf[x]) * inv_span).min(1.0);
                    }
                    let ok = inside[x]
                        & ((raws[x] != 0)
                            & (sdf[x] >= -trunc)
                            & (omega[x] > 0.0)
                            & (d >= min_d)
                            & (d <= max_d)) as u32;
                    valid |= ok << x;
                }
                // Only the voxels with a measurement, by their bits (no branch per voxel).
                while valid != 0 {
                    let x = valid.trailing_zeros() as usize;
                    valid &= valid - 1;
                    let sdf = sdf[x];
                    let idx = row + x;
                    let vox = &mut voxels[idx];
                    if TSDF {
                        // Running average with this measurement's weight `omega` (1 without
                        // the drop-off), the weight capped at max_weight.
                        let (wt, old_t, om) = (vox.weight, vox.tsdf_m, omega[x]);
                        let r = 1.0 / (wt + om);
                        let new_t = (old_t * wt + om * sdf.min(trunc)) * r;
                        let new_w = (wt + om).min(max_w);
                        vox.tsdf_m = new_t;
                        vox.weight = new_w;
                        updated += 1;
                        // Whether the block's summary can change: a voxel near the surface,
                        // crossing it, or becoming observed.
                        surface_changed |= (old_t.abs() < vs)
                            | (new_t.abs() < vs)
                            | ((old_t < 0.0) != (new_t < 0.0))
                            | ((wt < min_w) & (new_w >= min_w));
                    }
                    // Label band: measured near the surface, or near the fused surface
                    // after this update (every surface voxel seen in the frame takes part).
                    if LABELS
                        && (sdf.abs() <= band || vox.tsdf_m.abs() < band)
                        && let Some(l) = labels
                    {
                        match label_shift {
                            Some((sh, lw)) => {
                                let s = l.labels
                                    [(vis[x] >> sh) as usize * lw + (uis[x] >> sh) as usize];
                                if s != 0 {
                                    self.records.push(LabelRecord {
                                        slot,
                                        voxel: idx as u16,
                                        frame_label: s,
                                    });
                                }
                            }
                            None => {
                                let q = [rs[0] + dx[0] * XS[x], rs[1] + dx[1] * XS[x], qz[x]];
                                record_label(&mut self.records, l, q, inv[x], slot, idx);
                            }
                        }
                    }
                }
            }
        }
        (updated > 0, updated, surface_changed)
    }

    /// The voxel loop of [`Self::integrate_block_with`] with the TSDF update, in AVX2
    /// intrinsics, a row of 8 voxels at a time from projection to store: the row's
    /// interleaved `Voxel`s are loaded as four registers, de-interleaved into distances and
    /// weights (lane order 0 2 4 6 1 3 5 7), updated where the voxel has a measurement
    /// (blend) and interleaved back; rows without a measurement are neither loaded nor
    /// stored. The operations are those of the baseline loop in the same order (no FMA, the
    /// same reciprocal table), so both give the same bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn integrate_block_simd<const LABELS: bool>(
        &mut self,
        slot: u32,
        camera_from_world: &Rigid,
        depth: &DepthView<'_>,
        labels: Option<&LabelView<'_>>,
    ) -> (bool, usize, bool) {
        use core::arch::x86_64::*;
        let p = self.params;
        let vs = p.voxel_size_m;
        let c = self.pool.block(slot as usize).block_index;
        let origin = self.voxel_center(c, 0, 0, 0);
        let p000 = camera_from_world.apply(origin);
        let dx = scale(camera_from_world.column(0), vs);
        let dy = scale(camera_from_world.column(1), vs);
        let dz = scale(camera_from_world.column(2), vs);
        let k = depth.intrinsics;
        let (w, h) = (depth.width, depth.height);
        let img = depth.depth;
        debug_assert_eq!(img.len(), w * h);
        let label_shift = self.label_shift;
        let band_m = p.labels.band_voxels * vs;
        let xs = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let ox = _mm256_mul_ps(_mm256_set1_ps(dx[0]), xs);
        let oy = _mm256_mul_ps(_mm256_set1_ps(dx[1]), xs);
        let oz = _mm256_mul_ps(_mm256_set1_ps(dx[2]), xs);
        let (fx, fy) = (_mm256_set1_ps(k.fx), _mm256_set1_ps(k.fy));
        let (cx, cy) = (_mm256_set1_ps(k.cx), _mm256_set1_ps(k.cy));
        let one = _mm256_set1_ps(1.0);
        let half = _mm256_set1_ps(0.5);
        let neg_half = _mm256_set1_ps(-0.5);
        let wf = _mm256_set1_ps(w as f32 - 0.5);
        let hf = _mm256_set1_ps(h as f32 - 0.5);
        let min_z = _mm256_set1_ps(p.min_depth_m.clamp(1e-3, 0.05));
        let wi = _mm256_set1_epi32(w as i32);
        let scale_m = _mm256_set1_ps(depth.depth_scale_m);
        let trunc = _mm256_set1_ps(p.truncation_m);
        let neg_trunc = _mm256_set1_ps(-p.truncation_m);
        let (min_d, max_d) = (_mm256_set1_ps(p.min_depth_m), _mm256_set1_ps(p.max_depth_m));
        let max_w = _mm256_set1_ps(p.max_weight);
        let min_w = _mm256_set1_ps(p.surface_min_weight);
        let vsv = _mm256_set1_ps(vs);
        let band = _mm256_set1_ps(band_m);
        let abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7FFF_FFFF));
        let zero = _mm256_setzero_ps();
        let zero_i = _mm256_setzero_si256();
        // Natural order -> de-interleaved lane order, and back.
        let perm = _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7);
        let unperm = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
        let dropoff = p.weight_dropoff;
        let inv_span = _mm256_set1_ps(1.0 / (p.truncation_m - vs).max(1e-6));
        let voxels = self
            .pool
            .block_mut(slot as usize)
            .voxels
            .as_mut_ptr()
            .cast::<f32>();
        let mut updated = 0u32;
        let mut surface = zero;
        for z in 0..EDGE {
            for y in 0..EDGE {
                let rs = add(add(p000, scale(dy, y as f32)), scale(dz, z as f32));
                let row = (z * EDGE + y) * EDGE;
                let qx = _mm256_add_ps(_mm256_set1_ps(rs[0]), ox);
                let qy = _mm256_add_ps(_mm256_set1_ps(rs[1]), oy);
                let qz = _mm256_add_ps(_mm256_set1_ps(rs[2]), oz);
                let inv = _mm256_div_ps(one, qz);
                let uf = _mm256_add_ps(_mm256_mul_ps(_mm256_mul_ps(fx, qx), inv), cx);
                let vf = _mm256_add_ps(_mm256_mul_ps(_mm256_mul_ps(fy, qy), inv), cy);
                let ok = _mm256_and_ps(
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_GT_OQ>(qz, min_z),
                        _mm256_and_ps(
                            _mm256_cmp_ps::<_CMP_GE_OQ>(uf, neg_half),
                            _mm256_cmp_ps::<_CMP_LT_OQ>(uf, wf),
                        ),
                    ),
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_GE_OQ>(vf, neg_half),
                        _mm256_cmp_ps::<_CMP_LT_OQ>(vf, hf),
                    ),
                );
                if _mm256_movemask_ps(ok) == 0 {
                    continue;
                }
                let oki = _mm256_castps_si256(ok);
                // Nearest pixel (0 where the voxel projects outside).
                let ui = _mm256_and_si256(_mm256_cvttps_epi32(_mm256_add_ps(uf, half)), oki);
                let vi = _mm256_and_si256(_mm256_cvttps_epi32(_mm256_add_ps(vf, half)), oki);
                let px = _mm256_add_epi32(_mm256_mullo_epi32(vi, wi), ui);
                let mut pa = [0u32; EDGE];
                // SAFETY: `pa` holds 8 u32.
                unsafe { _mm256_storeu_si256(pa.as_mut_ptr().cast(), px) };
                // SAFETY: inside the image `0 <= ui < w` and `0 <= vi < h` (`uf < w - 0.5`,
                // `uf >= -0.5`, the sum with 0.5 is exact there), else 0; `img` holds `w h`.
                let raw = unsafe {
                    let at = |j: usize| i32::from(*img.get_unchecked(pa[j] as usize));
                    _mm256_setr_epi32(at(0), at(1), at(2), at(3), at(4), at(5), at(6), at(7))
                };
                let d = _mm256_mul_ps(_mm256_cvtepi32_ps(raw), scale_m);
                let sdf = _mm256_sub_ps(d, qz);
                let measured = _mm256_andnot_ps(
                    _mm256_castsi256_ps(_mm256_cmpeq_epi32(raw, zero_i)),
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_GE_OQ>(sdf, neg_trunc),
                        _mm256_and_ps(
                            _mm256_cmp_ps::<_CMP_GE_OQ>(d, min_d),
                            _mm256_cmp_ps::<_CMP_LE_OQ>(d, max_d),
                        ),
                    ),
                );
                // Weight of the measurement (as in the baseline loop); 0 is no measurement.
                let omega = if dropoff {
                    _mm256_min_ps(_mm256_mul_ps(_mm256_add_ps(trunc, sdf), inv_span), one)
                } else {
                    one
                };
                let valid = _mm256_and_ps(
                    _mm256_and_ps(ok, measured),
                    _mm256_cmp_ps::<_CMP_GT_OQ>(omega, zero),
                );
                let bits = _mm256_movemask_ps(valid) as u32;
                if bits == 0 {
                    continue;
                }
                updated += bits.count_ones();
                // SAFETY: the row's 8 voxels are 32 f32 inside the block.
                let ptr = unsafe { voxels.add(row * 4) };
                let (v0, v1, v2, v3) = unsafe {
                    (
                        _mm256_loadu_ps(ptr),
                        _mm256_loadu_ps(ptr.add(8)),
                        _mm256_loadu_ps(ptr.add(16)),
                        _mm256_loadu_ps(ptr.add(24)),
                    )
                };
                let a = _mm256_castps_pd(_mm256_unpacklo_ps(v0, v1)); // t0 t2 w0 w2 | t1 t3 w1 w3
                let b = _mm256_castps_pd(_mm256_unpacklo_ps(v2, v3)); // t4 t6 w4 w6 | t5 t7 w5 w7
                let old_t = _mm256_castpd_ps(_mm256_unpacklo_pd(a, b)); // t0 t2 t4 t6 | t1 t3 t5 t7
                let old_w = _mm256_castpd_ps(_mm256_unpackhi_pd(a, b));
                let sdf_p = _mm256_permutevar8x32_ps(sdf, perm);
                let valid_p = _mm256_permutevar8x32_ps(valid, perm);
                let omega_p = _mm256_permutevar8x32_ps(omega, perm);
                let sum_w = _mm256_add_ps(old_w, omega_p);
                let r = _mm256_div_ps(one, sum_w);
                let new_t = _mm256_mul_ps(
                    _mm256_add_ps(
                        _mm256_mul_ps(old_t, old_w),
                        _mm256_mul_ps(omega_p, _mm256_min_ps(sdf_p, trunc)),
                    ),
                    r,
                );
                let new_w = _mm256_min_ps(sum_w, max_w);
                // Whether the block's summary can change (as in the baseline loop).
                let changes = _mm256_or_ps(
                    _mm256_or_ps(
                        _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(old_t, abs_mask), vsv),
                        _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(new_t, abs_mask), vsv),
                    ),
                    _mm256_or_ps(
                        _mm256_xor_ps(
                            _mm256_cmp_ps::<_CMP_LT_OQ>(old_t, zero),
                            _mm256_cmp_ps::<_CMP_LT_OQ>(new_t, zero),
                        ),
                        _mm256_and_ps(
                            _mm256_cmp_ps::<_CMP_LT_OQ>(old_w, min_w),
                            _mm256_cmp_ps::<_CMP_GE_OQ>(new_w, min_w),
                        ),
                    ),
                );
                surface = _mm256_or_ps(surface, _mm256_and_ps(changes, valid_p));
                let t = _mm256_blendv_ps(old_t, new_t, valid_p);
                let wt = _mm256_blendv_ps(old_w, new_w, valid_p);
                let lo = _mm256_castps_pd(_mm256_unpacklo_ps(t, wt)); // t0 w0 t2 w2 | t1 w1 t3 w3
                let hi = _mm256_castps_pd(_mm256_unpackhi_ps(t, wt)); // t4 w4 t6 w6 | t5 w5 t7 w7
                let n0 = _mm256_blend_pd::<0b0101>(_mm256_castps_pd(v0), lo);
                let n1 = _mm256_blend_pd::<0b0101>(
                    _mm256_castps_pd(v1),
                    _mm256_permute_pd::<0b0101>(lo),
                );
                let n2 = _mm256_blend_pd::<0b0101>(_mm256_castps_pd(v2), hi);
                let n3 = _mm256_blend_pd::<0b0101>(
                    _mm256_castps_pd(v3),
                    _mm256_permute_pd::<0b0101>(hi),
                );
                // SAFETY: as the loads.
                unsafe {
                    _mm256_storeu_ps(ptr, _mm256_castpd_ps(n0));
                    _mm256_storeu_ps(ptr.add(8), _mm256_castpd_ps(n1));
                    _mm256_storeu_ps(ptr.add(16), _mm256_castpd_ps(n2));
                    _mm256_storeu_ps(ptr.add(24), _mm256_castpd_ps(n3));
                }
                if !LABELS {
                    continue;
                }
                let Some(l) = labels else { continue };
                // Label band: measured near the surface, or near the fused surface after
                // this update.
                let in_band = _mm256_and_ps(
                    valid_p,
                    _mm256_or_ps(
                        _mm256_cmp_ps::<_CMP_LE_OQ>(_mm256_and_ps(sdf_p, abs_mask), band),
                        _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(t, abs_mask), band),
                    ),
                );
                let mut lb = _mm256_movemask_ps(_mm256_permutevar8x32_ps(in_band, unperm)) as u32;
                if lb == 0 {
                    continue;
                }
                match label_shift {
                    Some((sh, lw)) => {
                        let (mut ua, mut va) = ([0u32; EDGE], [0u32; EDGE]);
                        // SAFETY: 8 u32 each.
                        unsafe {
                            _mm256_storeu_si256(ua.as_mut_ptr().cast(), ui);
                            _mm256_storeu_si256(va.as_mut_ptr().cast(), vi);
                        }
                        while lb != 0 {
                            let x = lb.trailing_zeros() as usize;
                            lb &= lb - 1;
                            let s = l.labels[(va[x] >> sh) as usize * lw + (ua[x] >> sh) as usize];
                            if s != 0 {
                                self.records.push(LabelRecord {
                                    slot,
                                    voxel: (row + x) as u16,
                                    frame_label: s,
                                });
                            }
                        }
                    }
                    None => {
                        let mut q = [[0.0f32; EDGE]; 4];
                        // SAFETY: 8 f32 each.
                        unsafe {
                            _mm256_storeu_ps(q[0].as_mut_ptr(), qx);
                            _mm256_storeu_ps(q[1].as_mut_ptr(), qy);
                            _mm256_storeu_ps(q[2].as_mut_ptr(), qz);
                            _mm256_storeu_ps(q[3].as_mut_ptr(), inv);
                        }
                        while lb != 0 {
                            let x = lb.trailing_zeros() as usize;
                            lb &= lb - 1;
                            let qp = [q[0][x], q[1][x], q[2][x]];
                            record_label(&mut self.records, l, qp, q[3][x], slot, row + x);
                        }
                    }
                }
            }
        }
        (
            updated > 0,
            updated as usize,
            _mm256_movemask_ps(surface) != 0,
        )
    }

    /// Step 4: matching, propagation, merges and the confidence rule.
    fn update_labels(&mut self, stamp: u32, labels: &LabelView<'_>, stats: &mut FrameStats) {
        let lp = self.params.labels;
        stats.label_voxels = self.records.len();
        self.adjacent.clear();
        if lp.split_adjacent {
            self.find_adjacent(labels);
        }
        // Overlaps c(s, m): a voxel with a label was observed before this frame (labels are
        // only given to observed voxels, and the TSDF update leaves them alone).
        self.overlap.clear();
        for r in &self.records {
            let m = self.pool.block(r.slot as usize).voxels[r.voxel as usize].label;
            if m != 0 {
                self.overlap
                    .add((u64::from(r.frame_label) << 32) | u64::from(m), 1);
            }
        }
        // n_s per frame segment.
        for &s in &self.used_segments {
            self.segment_voxels[s as usize] = 0;
        }
        self.used_segments.clear();
        for r in &self.records {
            let n = &mut self.segment_voxels[r.frame_label as usize];
            if *n == 0 {
                self.used_segments.push(r.frame_label);
            }
            *n += 1;
        }
        self.used_segments.sort_unstable();
        self.segment_list.clear();
        self.segment_list.extend(
            self.used_segments
                .iter()
                .map(|&s| (s, self.segment_voxels[s as usize])),
        );
        self.overlaps.clear();
        self.overlaps
            .extend(self.overlap.iter().map(|(key, count)| Overlap {
                frame: (key >> 32) as u16,
                map: key as u32,
                count,
            }));
        let mut next_label = self.pool.state().next_label.max(1);
        self.labeller.match_frame(
            &lp,
            &mut self.overlaps,
            &self.segment_list,
            &self.adjacent,
            &mut next_label,
            MAX_MERGES_PER_COMMIT,
            &mut self.matching,
        );
        self.pool.state_mut().next_label = next_label;
        stats.new_labels = self.matching.new_labels;
        // Merges: relabel the whole map (rare), journalled like the frame's blocks.
        let merges = std::mem::take(&mut self.matching.merges);
        for (i, &(from, into)) in merges.iter().enumerate() {
            self.relabel_all(from, into, true);
            let st = self.pool.state_mut();
            st.merges[i] = [from, into];
            st.merge_count = i as u32 + 1;
            tracing::debug!(from, into, "merged labels");
        }
        stats.merges = merges.len();
        self.matching.merges = merges;
        for &(s, l) in &self.matching.assignment {
            self.frame_map[s as usize] = l;
        }
        let records = std::mem::take(&mut self.records);
        for r in &records {
            let l = self.frame_map[r.frame_label as usize];
            if l == 0 {
                continue;
            }
            let vox = &mut self.pool.block_mut(r.slot as usize).voxels[r.voxel as usize];
            let (old_label, old_conf) = (vox.label, vox.confidence);
            if old_label != 0
                && old_label != l
                && self.matching.is_protected(old_label, r.frame_label)
            {
                continue;
            }
            if vote(vox, l, lp.max_confidence) {
                let v = *vox;
                self.mark_changed(r.slot, stamp);
                self.patch_summary(r.slot, r.voxel as usize, (old_label, old_conf), &v, stamp);
            }
        }
        self.records = records;
        for &(s, _) in &self.matching.assignment {
            self.frame_map[s as usize] = 0;
        }
    }

    /// The pairs of segments of label image `l` with at least `adjacent_min_px` 4-neighbour
    /// pixel pairs between them, sorted, into `self.adjacent`.
    fn find_adjacent(&mut self, l: &LabelView<'_>) {
        self.adjacency.clear();
        let (w, h) = (l.width, l.height);
        let img = &l.labels[..w * h];
        let key = |a: u16, b: u16| (u64::from(a.min(b)) << 16) | u64::from(a.max(b));
        for v in 0..h {
            let row = &img[v * w..(v + 1) * w];
            for u in 0..w - 1 {
                let (a, b) = (row[u], row[u + 1]);
                if a != b && a != 0 && b != 0 {
                    self.adjacency.add(key(a, b), 1);
                }
            }
            if v + 1 < h {
                let below = &img[(v + 1) * w..(v + 2) * w];
                for (&a, &b) in row.iter().zip(below) {
                    if a != b && a != 0 && b != 0 {
                        self.adjacency.add(key(a, b), 1);
                    }
                }
            }
        }
        let min = self.params.labels.adjacent_min_px;
        self.adjacent.extend(
            self.adjacency
                .iter()
                .filter(|&(_, n)| n >= min)
                .map(|(k, _)| ((k >> 16) as u16, k as u16)),
        );
        self.adjacent.sort_unstable();
    }

    /// Keeps the summary of `slot`, made in this frame (`stamp`), up to date after a vote
    /// changed voxel `idx` from `(label, confidence)` `old` to `v`: confidence changes and new
    /// labels are patched in exactly; anything else (a label replaced, a fifth label, a
    /// summary not made in this frame) invalidates it, so that it is made again.
    fn patch_summary(&mut self, slot: u32, idx: usize, old: (u32, f32), v: &Voxel, stamp: u32) {
        let s = slot as usize;
        if self.summary_mark[s] != stamp || !self.is_surface_voxel(v) {
            // Votes do not change the TSDF: a voxel that is not a surface voxel was not one
            // before either and is not in the summary.
            return;
        }
        let sum = &mut self.summaries[s];
        let n = sum.len as usize;
        let pos = sum.stats[..n].iter().position(|st| st.label == v.label);
        let ok = if old.0 == v.label {
            match pos {
                Some(j) => {
                    let st = &mut sum.stats[j];
                    st.confidence_sum = st
                        .confidence_sum
                        .wrapping_add_signed(v.confidence as i64 - old.1.max(0.0) as i64);
                    true
                }
                None => false,
            }
        } else if old.0 == 0 {
            let c = self.pool.block(s).block_index;
            let g = [
                c[0] * EDGE as i32 + (idx % EDGE) as i32,
                c[1] * EDGE as i32 + ((idx / EDGE) % EDGE) as i32,
                c[2] * EDGE as i32 + (idx / (EDGE * EDGE)) as i32,
            ];
            let sum = &mut self.summaries[s];
            match pos {
                Some(j) => {
                    sum.stats[j].add(g, v.confidence);
                    true
                }
                None if n < SUMMARY_LABELS => {
                    sum.stats[n] = LabelStat {
                        label: v.label,
                        ..LabelStat::default()
                    };
                    sum.stats[n].add(g, v.confidence);
                    sum.len += 1;
                    true
                }
                None => false,
            }
        } else {
            false
        };
        if !ok {
            // Made again after the votes (run_frame summarises changed blocks whose mark is old).
            self.summary_mark[s] = stamp.wrapping_sub(1);
        }
    }

    /// Relabels every voxel `from` as `into` (journalled when `journal`), marking the blocks.
    fn relabel_all(&mut self, from: u32, into: u32, journal: bool) {
        let stamp = self.stamp;
        let mut slots = Vec::new();
        for slot in 0..self.slot_count() {
            if self.pool.voxels(slot).iter().any(|v| v.label == from) {
                slots.push(slot as u32);
            }
        }
        if journal {
            self.pool.preserve(slots.iter().copied());
        }
        for &slot in &slots {
            for v in self.pool.block_mut(slot as usize).voxels.iter_mut() {
                if v.label == from {
                    v.label = into;
                }
            }
            if journal {
                self.mark_changed(slot, stamp);
                self.summary_mark[slot as usize] = stamp.wrapping_sub(1);
            } else {
                self.summaries[slot as usize] = BlockSummary::default();
            }
        }
    }

    /// Whether voxel `v` counts as a surface voxel (segment statistics, purity).
    #[inline]
    pub fn is_surface_voxel(&self, v: &Voxel) -> bool {
        v.weight >= self.params.surface_min_weight && v.tsdf_m.abs() < self.params.voxel_size_m
    }

    fn summarise(&self, slot: usize) -> BlockSummary {
        let mut out = BlockSummary::default();
        let c = self.pool.block(slot).block_index;
        let base = [c[0] * EDGE as i32, c[1] * EDGE as i32, c[2] * EDGE as i32];
        let voxels = self.pool.voxels(slot);
        let min_w = self.params.surface_min_weight;
        let vs = self.params.voxel_size_m;
        // Branch-free pass: which voxels are labelled surface voxels (a bit each), and
        // whether any observed voxel is behind a surface; then the few set bits.
        let mut has_neg = false;
        let mut bits = [0u64; VOXELS_PER_BLOCK / 64];
        for (word, chunk) in bits.iter_mut().zip(voxels.chunks_exact(64)) {
            let mut m = 0u64;
            for (j, v) in chunk.iter().enumerate() {
                let observed = v.weight >= min_w;
                has_neg |= observed & (v.tsdf_m < 0.0);
                let surface = observed & (v.label != 0) & (v.tsdf_m.abs() < vs);
                m |= u64::from(surface) << j;
            }
            *word = m;
        }
        let mut all: [LabelStat; 16] = [LabelStat::default(); 16];
        let mut n = 0usize;
        for (wi, &word) in bits.iter().enumerate() {
            let mut m = word;
            while m != 0 {
                let i = wi * 64 + m.trailing_zeros() as usize;
                m &= m - 1;
                let v = &voxels[i];
                let g = [
                    base[0] + (i % EDGE) as i32,
                    base[1] + ((i / EDGE) % EDGE) as i32,
                    base[2] + (i / (EDGE * EDGE)) as i32,
                ];
                let e = match all[..n].iter().position(|s| s.label == v.label) {
                    Some(j) => j,
                    None if n < all.len() => {
                        all[n] = LabelStat {
                            label: v.label,
                            ..LabelStat::default()
                        };
                        n += 1;
                        n - 1
                    }
                    None => continue,
                };
                all[e].add(g, v.confidence);
            }
        }
        let all = &mut all[..n];
        all.sort_unstable_by(|a, b| b.count.cmp(&a.count).then(a.label.cmp(&b.label)));
        let keep = n.min(SUMMARY_LABELS);
        out.stats[..keep].copy_from_slice(&all[..keep]);
        out.len = keep as u8;
        out.has_negative = has_neg;
        out
    }

    /// The segment table: one entry per label with surface voxels, ordered by id, cut to the
    /// `MAX_SEGMENTS` largest. Returns the entries and the number of labels in the map.
    pub fn segments(&self, scratch: &mut SegmentScratch, out: &mut Vec<SegmentInfo>) -> usize {
        out.clear();
        let acc = &mut scratch.acc;
        acc.clear();
        let labels = self.pool.state().next_label as usize;
        acc.resize(labels.max(1), LabelStat::default());
        for slot in 0..self.slot_count() {
            let s = &self.summaries[slot];
            for st in &s.stats[..s.len as usize] {
                let l = st.label as usize;
                if l >= acc.len() {
                    acc.resize(l + 1, LabelStat::default());
                }
                let a = &mut acc[l];
                if a.count == 0 {
                    a.label = st.label;
                    a.min = st.min;
                    a.max = st.max;
                }
                a.count += st.count;
                a.confidence_sum += st.confidence_sum;
                for k in 0..3 {
                    a.sum[k] += st.sum[k];
                    a.min[k] = a.min[k].min(st.min[k]);
                    a.max[k] = a.max[k].max(st.max[k]);
                }
            }
        }
        let vs = f64::from(self.params.voxel_size_m);
        for a in acc.iter().filter(|a| a.count > 0) {
            let n = f64::from(a.count);
            out.push(SegmentInfo {
                id: a.label,
                voxel_count: a.count,
                bbox_min_m: a.min.map(|v| (f64::from(v) * vs) as f32),
                bbox_max_m: a.max.map(|v| ((f64::from(v) + 1.0) * vs) as f32),
                centroid_m: a.sum.map(|v| ((v as f64 / n + 0.5) * vs) as f32),
                mean_confidence: (a.confidence_sum as f64 / n) as f32,
            });
        }
        let total = out.len();
        if total > MAX_SEGMENTS {
            out.sort_unstable_by(|a, b| b.voxel_count.cmp(&a.voxel_count).then(a.id.cmp(&b.id)));
            out.truncate(MAX_SEGMENTS);
            out.sort_unstable_by_key(|s| s.id);
        }
        total
    }

    /// An order-independent checksum of the committed blocks (block index and every voxel
    /// bit), for comparing maps.
    pub fn checksum(&self) -> u64 {
        blocks_checksum((0..self.slot_count()).map(|slot| self.pool.block(slot)))
    }

    /// Voxels with a weight of at least `surface_min_weight`.
    pub fn observed_voxels(&self) -> usize {
        (0..self.slot_count())
            .map(|s| {
                self.pool
                    .voxels(s)
                    .iter()
                    .filter(|v| v.weight >= self.params.surface_min_weight)
                    .count()
            })
            .sum()
    }

    /// Bytes of RAM the map uses per block besides the pool (index, marks, summary).
    pub fn ram_bytes_per_block(&self) -> usize {
        self.index.memory_bytes() / self.pool.capacity().max(1)
            + 8
            + core::mem::size_of::<BlockSummary>()
    }

    /// Bytes of one block in the pool.
    pub const POOL_BYTES_PER_BLOCK: usize = core::mem::size_of::<VoxelBlock>();

    /// Number of voxels per block.
    pub const VOXELS: usize = VOXELS_PER_BLOCK;
}

/// The order-independent checksum of a set of blocks ([`TsdfMap::checksum`] of a map holding
/// exactly them): blocks received from the map services can be compared with the map.
pub fn blocks_checksum<'a>(blocks: impl IntoIterator<Item = &'a VoxelBlock>) -> u64 {
    let mut sum = 0u64;
    for b in blocks {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for chunk in bytemuck::bytes_of(b).chunks_exact(8) {
            let v = u64::from_le_bytes(chunk.try_into().expect("8 bytes"));
            h = (h ^ v).wrapping_mul(0x0000_0100_0000_01b3);
            h ^= h >> 29;
        }
        sum = sum.wrapping_add(h);
    }
    sum
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A fronto-parallel wall at `z_m` seen by a 160x120 camera at the origin looking along +z.
    pub(crate) fn wall(z_m: f32) -> (Vec<u16>, Pinhole) {
        let depth = vec![(z_m * 1000.0).round() as u16; 160 * 120];
        let k = Pinhole {
            fx: 150.0,
            fy: 150.0,
            cx: 79.5,
            cy: 59.5,
        };
        (depth, k)
    }

    pub(crate) fn view<'a>(depth: &'a [u16], k: Pinhole, pose: Rigid, seq: u64) -> DepthView<'a> {
        DepthView {
            depth,
            width: 160,
            height: 120,
            depth_scale_m: 0.001,
            intrinsics: k,
            world_from_camera: pose,
            sequence: seq,
            stamp_ns: seq * 1000,
        }
    }

    #[test]
    fn wall_is_integrated_at_its_depth() {
        let mut map = TsdfMap::in_memory(MapParams::default(), 4096).unwrap();
        let (depth, k) = wall(0.5);
        let stats = map
            .integrate(&view(&depth, k, Rigid::IDENTITY, 0), None)
            .unwrap();
        assert!(stats.new_blocks > 20, "{stats:?}");
        // Blocks whose voxels all lie just beyond the band are touched but not changed.
        assert!(
            stats.changed_blocks <= stats.touched_blocks
                && stats.changed_blocks * 2 >= stats.touched_blocks
        );
        // The voxel layer whose centres straddle z = 0.5 carries the zero crossing.
        let vs = 0.005;
        let z_index = (0.5f32 / vs) as i32; // voxel 100 covers [0.5, 0.505)
        let c = [0, 0, z_index.div_euclid(8)];
        let slot = map.slot_of(c).expect("block at the wall") as usize;
        let v_before = map.block(slot).voxels[(z_index.rem_euclid(8) as usize - 1) * 64];
        let v_after = map.block(slot).voxels[(z_index.rem_euclid(8) as usize) * 64];
        // Voxel centres at 0.4975 and 0.5025: sdf +2.5 mm and -2.5 mm.
        assert!((v_before.tsdf_m - 0.0025).abs() < 1e-4, "{v_before:?}");
        assert!((v_after.tsdf_m + 0.0025).abs() < 1e-4, "{v_after:?}");
        assert_eq!(v_after.weight, 1.0);
        // Drop-off: 17.5 mm behind the wall the measurement weighs (20 - 17.5) / (20 - 5).
        let z_deep = z_index + 3;
        let deep = |m: &TsdfMap| {
            let slot = m.slot_of([0, 0, z_deep.div_euclid(8)]).unwrap() as usize;
            m.block(slot).voxels[z_deep.rem_euclid(8) as usize * 64]
        };
        let v_deep = deep(&map);
        assert!((v_deep.tsdf_m + 0.0175).abs() < 1e-4, "{v_deep:?}");
        assert!((v_deep.weight - 2.5 / 15.0).abs() < 1e-5, "{v_deep:?}");
        let mut flat = TsdfMap::in_memory(
            MapParams {
                weight_dropoff: false,
                ..MapParams::default()
            },
            4096,
        )
        .unwrap();
        flat.integrate(&view(&depth, k, Rigid::IDENTITY, 0), None)
            .unwrap();
        assert_eq!(deep(&flat).weight, 1.0);
        // Far behind the wall nothing is allocated.
        assert!(map.slot_of([0, 0, (0.6f32 / 0.04) as i32]).is_none());
        // A second identical frame doubles the weights and changes no distance.
        let before = map.checksum();
        map.integrate(&view(&depth, k, Rigid::IDENTITY, 1), None)
            .unwrap();
        assert_ne!(before, map.checksum());
        assert_eq!(
            map.block(slot).voxels[(z_index.rem_euclid(8) as usize) * 64].weight,
            2.0
        );
        assert_eq!(map.frames_integrated(), 2);
    }

    /// The AVX2 voxel loop and the baseline loop give the same map bit for bit (noisy,
    /// holed depth, tilted views, labels read by subsampling and by projection).
    #[test]
    fn simd_and_baseline_voxel_loops_agree() {
        for weight_dropoff in [true, false] {
            simd_and_baseline_agree(MapParams {
                weight_dropoff,
                ..MapParams::default()
            });
        }
    }

    fn simd_and_baseline_agree(params: MapParams) {
        let k = Pinhole {
            fx: 150.0,
            fy: 150.0,
            cx: 79.5,
            cy: 59.5,
        };
        let mut a = TsdfMap::in_memory(params, 8192).unwrap();
        let mut b = TsdfMap::in_memory(params, 8192).unwrap();
        #[cfg(target_arch = "x86_64")]
        {
            b.avx2 = false;
        }
        let (lw, lh) = (80, 60);
        for f in 0..6u64 {
            let depth: Vec<u16> = (0..160 * 120)
                .map(|i| {
                    let (u, v) = ((i % 160) as f32, (i / 160) as f32);
                    if (i * 7 + f as usize * 13).is_multiple_of(31) {
                        return 0;
                    }
                    let d = 0.5 + 0.08 * (u / 13.0 + f as f32).sin() + 0.04 * (v / 7.0).cos();
                    (d * 1000.0).round() as u16
                })
                .collect();
            let labels: Vec<u16> = (0..lw * lh)
                .map(|i| {
                    let (u, v) = (i % lw, i / lw);
                    if (u + v) % 17 == 0 {
                        0
                    } else {
                        1 + (u / 20 + 4 * (v / 20)) as u16
                    }
                })
                .collect();
            let ang = 0.1 * f as f32;
            let pose = Rigid {
                rotation: [
                    [ang.cos(), 0.0, ang.sin()],
                    [0.0, 1.0, 0.0],
                    [-ang.sin(), 0.0, ang.cos()],
                ],
                translation: [0.01 * f as f32, -0.003 * f as f32, 0.002],
            };
            // Even frames: segmentation's half-resolution convention; odd: other intrinsics.
            let lk = if f % 2 == 0 {
                Pinhole {
                    fx: 75.0,
                    fy: 75.0,
                    cx: 39.5,
                    cy: 29.5,
                }
            } else {
                Pinhole {
                    fx: 74.0,
                    fy: 76.0,
                    cx: 40.0,
                    cy: 29.0,
                }
            };
            let lv = LabelView {
                labels: &labels,
                width: lw,
                height: lh,
                intrinsics: lk,
            };
            let dv = view(&depth, k, pose, f);
            let lab = (f != 3).then_some(&lv);
            let sa = a.integrate(&dv, lab).unwrap();
            let sb = b.integrate(&dv, lab).unwrap();
            assert_eq!(
                (
                    sa.updated_voxels,
                    sa.label_voxels,
                    sa.changed_blocks,
                    sa.new_labels
                ),
                (
                    sb.updated_voxels,
                    sb.label_voxels,
                    sb.changed_blocks,
                    sb.new_labels
                ),
                "frame {f}"
            );
            assert!(sa.updated_voxels > 1000 && (f == 3 || sa.label_voxels > 100));
            assert_eq!(a.checksum(), b.checksum(), "frame {f}");
            for slot in 0..a.slot_count() {
                assert_eq!(a.summary(slot), b.summary(slot), "frame {f} slot {slot}");
            }
        }
    }

    #[test]
    fn area_of_interest_restricts_allocation_and_reset_clears() {
        let mut map = TsdfMap::in_memory(MapParams::default(), 4096).unwrap();
        map.set_area_of_interest(Some(Sphere {
            center: [0.0, 0.0, 0.5],
            radius: 0.05,
        }));
        let (depth, k) = wall(0.5);
        map.integrate(&view(&depth, k, Rigid::IDENTITY, 0), None)
            .unwrap();
        let r = 0.05 + map.params().aoi_margin_m;
        for slot in 0..map.slot_count() {
            let b = map.block_aabb(map.block(slot).block_index);
            assert!(b.distance_sq([0.0, 0.0, 0.5]) <= r * r);
        }
        let restricted = map.slot_count();
        assert!(restricted > 0);
        map.reset();
        assert_eq!(map.slot_count(), 0);
        assert!(map.area_of_interest().is_none());
        map.integrate(&view(&depth, k, Rigid::IDENTITY, 1), None)
            .unwrap();
        assert!(map.slot_count() > restricted);
        assert_eq!(map.frames_integrated(), 1);
    }

    #[test]
    fn labels_propagate_and_segments_are_reported() {
        let mut map = TsdfMap::in_memory(MapParams::default(), 4096).unwrap();
        let (depth, k) = wall(0.5);
        // Left half segment 1, right half segment 2 (label image at half resolution).
        let (lw, lh) = (80, 60);
        let labels: Vec<u16> = (0..lw * lh)
            .map(|i| if i % lw < lw / 2 { 1 } else { 2 })
            .collect();
        let lk = Pinhole {
            fx: 75.0,
            fy: 75.0,
            cx: 39.5,
            cy: 29.5,
        };
        let lv = LabelView {
            labels: &labels,
            width: lw,
            height: lh,
            intrinsics: lk,
        };
        let s1 = map
            .integrate(&view(&depth, k, Rigid::IDENTITY, 0), Some(&lv))
            .unwrap();
        assert_eq!(s1.new_labels, 2);
        let mut segs = Vec::new();
        let mut scratch = SegmentScratch::default();
        assert_eq!(map.segments(&mut scratch, &mut segs), 2);
        let (a, b) = (segs[0], segs[1]);
        assert!(
            a.centroid_m[0] < 0.0 && b.centroid_m[0] > 0.0,
            "{a:?} {b:?}"
        );
        assert!((a.centroid_m[2] - 0.5).abs() < 0.005);
        assert_eq!(a.mean_confidence, 1.0);
        // The same labels again: matched, confidence grows, no new label.
        let s2 = map
            .integrate(&view(&depth, k, Rigid::IDENTITY, 1), Some(&lv))
            .unwrap();
        assert_eq!(s2.new_labels, 0);
        map.segments(&mut scratch, &mut segs);
        assert_eq!(segs.len(), 2);
        assert!(segs[0].mean_confidence > 1.9);
        // Late labels: a label-only pass changes labels, not the TSDF weights.
        let frames = map.frames_integrated();
        map.apply_labels(&view(&depth, k, Rigid::IDENTITY, 1), &lv)
            .unwrap();
        assert_eq!(map.frames_integrated(), frames);
        assert_eq!(map.label_frames(), 3);
    }
}
