//! `fusion`: the TSDF fusion process of rescue-grasp, and its offline tools.
//!
//! Without a subcommand (or with `run`) it is the pipeline process: depth and label frames in,
//! changed blocks and the segment table out, point and mesh requests answered. `mesh`
//! integrates a 7-Scenes-style folder into a PLY mesh, `eval` scores the map on simulated
//! views, `request` asks a running fusion process for points or a mesh.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use fusion::config::{FusionConfig, PoolMode, RecoverPolicy};
use fusion::engine::{DepthInput, Engine, LabelInput, Outcome};
use fusion::math::{Aabb, Sphere};
use fusion::mesh::{Mesh, MeshRegion, MeshScratch, extract};
use fusion::pool::{Pool, PoolError};
use fusion::surface::{Point, PointQuery, query_points};
use fusion::tsdf::{DepthView, MapParams, SegmentScratch, TsdfMap};
use shared_types::map_service::{
    self as protocol, BlocksRequest, MapResponseHeader, MeshRequest, MeshTriangle, PointsRequest,
    SurfacePoint,
};
use shared_types::{
    DepthFrame, FrameId, HealthState, LabelFrame, MAX_BLOCKS_PER_BATCH, OperatorCommand,
    OperatorCommandKind, SegmentInfo, SegmentTable, VoxelBlockBatch,
};
use transport::{Flow, Input, Publisher, Runtime};

/// TSDF fusion with an incrementally segmented scene model (rescue-grasp).
///
/// Without a subcommand it runs as the pipeline's fusion process, as the supervisor starts
/// it: it integrates every DepthFrame (topic `depth`) with its LabelFrame (`labels`) into a
/// TSDF of hashed 8x8x8 voxel blocks kept in a crash-safe pool under /dev/shm, follows the
/// operator's area of interest and resets (`operator_commands`), publishes the changed blocks
/// (`map_blocks`) and the segment table (`segments`) after every frame, and answers the
/// `fusion/points` and `fusion/mesh` request-response services.
#[derive(Parser, Debug)]
#[command(version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Fusion config [default: config/fusion.toml if it exists, else built-in defaults].
    #[arg(long, global = true)]
    config: Option<PathBuf>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run as the pipeline process (the default).
    Run(RunArgs),
    /// Integrate a folder of depth frames (7-Scenes / tsdf-fusion layout) into a PLY mesh.
    ///
    /// The folder holds frame-XXXXXX.depth.png (16-bit, millimetres, 0 or 65535 = invalid),
    /// frame-XXXXXX.pose.txt (4x4 camera-to-world, metres) and camera-intrinsics.txt (3x3; in
    /// the folder or its parent). Writes binary little-endian PLY with vertex normals.
    Mesh {
        /// The folder.
        #[arg(long)]
        frames: PathBuf,
        /// Output PLY file.
        #[arg(long)]
        out: PathBuf,
        /// Voxel edge, metres.
        #[arg(long, default_value_t = 0.005)]
        voxel: f32,
        /// Truncation distance, metres [default: 4 voxels].
        #[arg(long)]
        trunc: Option<f32>,
        /// Integrate at most this many frames (the first ones).
        #[arg(long)]
        max_frames: Option<usize>,
        /// Use every n-th frame.
        #[arg(long, default_value_t = 1)]
        every: usize,
        /// Depths beyond this are ignored, metres.
        #[arg(long, default_value_t = 4.0)]
        max_depth: f32,
        /// Block capacity of the map (8 KiB each).
        #[arg(long, default_value_t = 1 << 18)]
        capacity: usize,
    },
    /// Score the map on simulated views of a scene: surface distance and segment purity.
    Eval {
        /// Scene file (config/scenes/*.toml).
        #[arg(long)]
        scene: PathBuf,
        /// Number of views on a ring around the objects.
        #[arg(long, default_value_t = 12)]
        views: usize,
        /// Camera distance from the objects' centre, metres.
        #[arg(long, default_value_t = 0.6)]
        distance: f64,
        /// Seed of the noise model.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Print the full report as one JSON line, then the summary JSON line.
        #[arg(long)]
        json: bool,
    },
    /// Ask a running fusion process (same pipeline file) for points or a mesh.
    Request {
        #[command(subcommand)]
        what: RequestKind,
        /// How long to wait for the answer, seconds.
        #[arg(long, global = true, default_value_t = 10.0)]
        timeout: f64,
    },
}

#[derive(clap::Args, Debug, Default)]
struct RunArgs {
    /// Topic key of the depth frames.
    #[arg(long, default_value = "depth")]
    depth_topic: String,
    /// Topic key of the label frames.
    #[arg(long, default_value = "labels")]
    labels_topic: String,
    /// Topic key of the operator commands.
    #[arg(long, default_value = "operator_commands")]
    commands_topic: String,
    /// Topic key of the published blocks.
    #[arg(long, default_value = "map_blocks")]
    blocks_topic: String,
    /// Topic key of the published segment table.
    #[arg(long, default_value = "segments")]
    segments_topic: String,
    /// Crash injection for the recovery tests: abort half-way through the n-th frame.
    #[arg(long, hide = true)]
    crash_in_frame: Option<u64>,
}

#[derive(Subcommand, Debug)]
enum RequestKind {
    /// Surface points with normals of one segment (0: the whole map).
    Points {
        /// Map segment id (as in the segment table).
        #[arg(long)]
        segment: u32,
        /// Also the scene points within this distance of the segment's box, metres.
        #[arg(long)]
        scene_radius: Option<f32>,
        /// Ask for the map checksum too.
        #[arg(long)]
        checksum: bool,
        /// Write the points as ASCII PLY (x y z nx ny nz label).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print the response header as JSON.
        #[arg(long)]
        json: bool,
    },
    /// A triangle mesh of the area of interest (whole map if none) or of one segment.
    Mesh {
        /// Map segment id; without: the area of interest.
        #[arg(long)]
        segment: Option<u32>,
        /// Output PLY file.
        #[arg(long)]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    transport::init_logging();
    match try_main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fusion: error: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn try_main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let (config, config_path) = load_config(cli.config.as_deref())?;
    match cli.command.unwrap_or(Command::Run(RunArgs {
        depth_topic: "depth".into(),
        labels_topic: "labels".into(),
        commands_topic: "operator_commands".into(),
        blocks_topic: "map_blocks".into(),
        segments_topic: "segments".into(),
        crash_in_frame: None,
    })) {
        Command::Run(args) => run_process(&config, &config_path, &args),
        Command::Mesh {
            frames,
            out,
            voxel,
            trunc,
            max_frames,
            every,
            max_depth,
            capacity,
        } => {
            let params = MapParams {
                voxel_size_m: voxel,
                truncation_m: trunc.unwrap_or(4.0 * voxel),
                max_depth_m: max_depth,
                ..config
                    .validate()
                    .map_err(|e| anyhow::anyhow!("{}: {e}", config_path.display()))?
            };
            mesh_folder(&frames, &out, params, max_frames, every.max(1), capacity)
        }
        Command::Eval {
            scene,
            views,
            distance,
            seed,
            json,
        } => {
            let params = config
                .validate()
                .map_err(|e| anyhow::anyhow!("{}: {e}", config_path.display()))?;
            eval(&scene, views, distance, seed, params, json)
        }
        Command::Request { what, timeout } => {
            request(what, Duration::from_secs_f64(timeout.max(0.001)))
        }
    }
}

fn load_config(path: Option<&Path>) -> anyhow::Result<(FusionConfig, PathBuf)> {
    let (path, explicit) = match path {
        Some(p) => (p.to_path_buf(), true),
        None => (PathBuf::from("config/fusion.toml"), false),
    };
    let config: FusionConfig = match std::fs::read_to_string(&path) {
        Ok(text) => transport::config::parse_toml(&text, &path)?,
        Err(e) if !explicit && e.kind() == std::io::ErrorKind::NotFound => FusionConfig::default(),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok((config, path))
}

// ---- the pipeline process ---------------------------------------------------------------

fn open_pool(
    config: &FusionConfig,
    params: &MapParams,
    pipeline_name: &str,
) -> anyhow::Result<(Pool, fusion::pool::RecoveryReport)> {
    let capacity = config.tsdf.block_capacity;
    let (vs, tr) = (params.voxel_size_m, params.truncation_m);
    match config.persistence.mode {
        PoolMode::Memory => Ok((Pool::anonymous(capacity, vs, tr)?, Default::default())),
        PoolMode::Shm => {
            let path = config.pool_path(pipeline_name);
            let start_count: u32 = std::env::var(transport::ENV_START_COUNT)
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(1);
            let recover = match config.persistence.recover {
                RecoverPolicy::Always => true,
                RecoverPolicy::Never => false,
                RecoverPolicy::Restart => start_count > 1,
            };
            match Pool::open_file(&path, capacity, vs, tr, recover) {
                Ok(r) => Ok(r),
                Err(e @ PoolError::Incompatible { .. }) => {
                    tracing::warn!("{e}; starting with an empty map");
                    Ok(Pool::open_file(&path, capacity, vs, tr, false)?)
                }
                Err(e) => Err(e.into()),
            }
        }
    }
}

/// The publishers of one frame's results.
struct Outputs {
    blocks: Option<Publisher<VoxelBlockBatch>>,
    segments: Option<Publisher<SegmentTable>>,
    scratch: SegmentScratch,
    infos: Vec<SegmentInfo>,
}

impl Outputs {
    fn publish_frame(
        &mut self,
        map: &TsdfMap,
        outcome: &Outcome,
    ) -> Result<(), transport::TransportError> {
        if let Some(p) = &self.blocks {
            publish_blocks(
                p,
                map,
                map.changed_slots(),
                outcome.depth_sequence,
                outcome.stamp_ns,
            )?;
        }
        self.publish_segments(map, outcome.stamp_ns)
    }

    fn publish_segments(
        &mut self,
        map: &TsdfMap,
        stamp_ns: u64,
    ) -> Result<(), transport::TransportError> {
        let Some(p) = &self.segments else {
            return Ok(());
        };
        let total = map.segments(&mut self.scratch, &mut self.infos);
        let mut loan = p.loan()?;
        let t: &mut SegmentTable = &mut loan;
        t.header.stamp_ns = stamp_ns;
        t.header.frame_id = FrameId::truncating("world");
        t.segment_count = self.infos.len() as u32;
        t.total_segments = total as u32;
        t.segments[..self.infos.len()].copy_from_slice(&self.infos);
        loan.send()?;
        Ok(())
    }
}

/// Writes the changed blocks into loaned batches (several when more than fit one).
fn publish_blocks(
    p: &Publisher<VoxelBlockBatch>,
    map: &TsdfMap,
    slots: &[u32],
    depth_sequence: u64,
    stamp_ns: u64,
) -> Result<(), transport::TransportError> {
    if slots.is_empty() {
        return Ok(());
    }
    let batches = slots.len().div_ceil(MAX_BLOCKS_PER_BATCH);
    for (i, chunk) in slots.chunks(MAX_BLOCKS_PER_BATCH).enumerate() {
        let mut loan = p.loan()?;
        let b: &mut VoxelBlockBatch = &mut loan;
        b.header.stamp_ns = stamp_ns;
        b.header.frame_id = FrameId::truncating("world");
        b.depth_sequence = depth_sequence;
        b.voxel_size_m = map.params().voxel_size_m;
        b.truncation_m = map.params().truncation_m;
        b.batch_index = i as u32;
        b.batch_count = batches as u32;
        b.block_count = chunk.len() as u32;
        b.reserved = 0;
        for (dst, &slot) in b.blocks.iter_mut().zip(chunk) {
            bytemuck::bytes_of_mut(dst)
                .copy_from_slice(bytemuck::bytes_of(map.block(slot as usize)));
        }
        loan.send()?;
    }
    Ok(())
}

fn run_process(config: &FusionConfig, config_path: &Path, args: &RunArgs) -> anyhow::Result<()> {
    let params = config
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", config_path.display()))?;
    let rt = Runtime::from_env("fusion").context("joining the pipeline")?;
    let pipeline = rt.config().config.clone();
    let (pool, report) = open_pool(config, &params, &pipeline.pipeline.name)?;
    let mut map = TsdfMap::new(params, pool, report);
    map.crash_in_frame(args.crash_in_frame);
    if report.recovered {
        tracing::info!(
            pool = %map.pool().path().map(|p| p.display().to_string()).unwrap_or_default(),
            generation = report.generation,
            frames = map.frames_integrated(),
            blocks = map.slot_count(),
            rolled_back_blocks = report.rolled_back_blocks,
            "recovered the map after a restart"
        );
    }
    let mut engine = Engine::new(map, config.sync);
    let depth_sub = rt.subscriber::<DepthFrame>(&args.depth_topic)?;
    let label_sub = rt.subscriber::<LabelFrame>(&args.labels_topic)?;
    let cmd_sub = rt.subscriber::<OperatorCommand>(&args.commands_topic)?;
    let mut out = Outputs {
        blocks: config
            .publish
            .blocks
            .then(|| rt.publisher::<VoxelBlockBatch>(&args.blocks_topic))
            .transpose()?,
        segments: config
            .publish
            .segments
            .then(|| rt.publisher::<SegmentTable>(&args.segments_topic))
            .transpose()?,
        scratch: SegmentScratch::default(),
        infos: Vec::new(),
    };
    let servers = if config.requests.enabled {
        Some(fusion::service::create_servers(
            rt.node(),
            &pipeline,
            config.requests.initial_points,
            config.requests.initial_triangles,
        )?)
    } else {
        None
    };
    // The state after a restart, for late subscribers.
    out.publish_segments(engine.map(), shared_types::now_ns())?;
    let mut inputs: Vec<&dyn Input> = vec![&depth_sub, &label_sub, &cmd_sub];
    if let Some(s) = &servers {
        inputs.push(&s.points);
        inputs.push(&s.mesh);
        inputs.push(&s.blocks);
    }
    let started = Instant::now();
    let mut queries = Queries::default();
    let max_items = config.requests.max_items;
    let result = rt.run(&inputs, Some(Duration::from_millis(20)), |rt, _wake| {
        let now_ms = started.elapsed().as_millis() as u64;
        while let Some(s) = cmd_sub.receive()? {
            let cmd = *s.payload();
            drop(s);
            apply_command(&mut engine, &cmd);
            out.publish_segments(engine.map(), cmd.header.stamp_ns)?;
        }
        let mut failure: Option<transport::TransportError> = None;
        let mut done = |map: &TsdfMap, o: Outcome| {
            if o.stats.dropped_blocks > 0 {
                tracing::warn!(
                    dropped = o.stats.dropped_blocks,
                    capacity = map.pool().capacity(),
                    "the block pool is full"
                );
            }
            if let Err(e) = out.publish_frame(map, &o)
                && failure.is_none()
            {
                failure = Some(e);
            }
        };
        while let Some(s) = label_sub.receive()? {
            match LabelInput::from_message(s.payload()) {
                Ok(input) => engine.on_labels(&input, now_ms, &mut done),
                Err(e) => {
                    rt.count_error();
                    tracing::warn!("label frame {} ignored: {e}", s.payload().header.sequence);
                }
            }
        }
        while let Some(s) = depth_sub.receive()? {
            match DepthInput::from_message(s.payload()) {
                Ok(input) => engine.on_depth(&input, now_ms, &mut done),
                Err(e) => {
                    rt.count_error();
                    tracing::warn!("depth frame {} ignored: {e}", s.payload().header.sequence);
                }
            }
        }
        engine.on_tick(now_ms, &mut done);
        if let Some(e) = failure {
            return Err(e.into());
        }
        if let Some(s) = &servers {
            queries.serve(engine.map(), s, max_items)?;
        }
        let map = engine.map();
        rt.set_state(
            HealthState::Running,
            &format!(
                "{} frames ({} labelled), {} blocks, {} waiting",
                map.frames_integrated(),
                map.label_frames(),
                map.slot_count(),
                engine.waiting()
            ),
        );
        Ok::<_, anyhow::Error>(Flow::Continue)
    });
    // Orderly exit: what waits is integrated, the pool stays (or goes, if configured).
    engine.flush(&mut |map, o| {
        let _ = out.publish_frame(map, &o);
    });
    if config.persistence.remove_on_exit {
        let _ = engine.map().pool().remove_file();
    }
    result?;
    tracing::info!("terminated in order");
    Ok(())
}

fn apply_command(engine: &mut Engine, cmd: &OperatorCommand) {
    match cmd.kind() {
        Ok(OperatorCommandKind::SetAreaOfInterest) => {
            let c = cmd.aoi_center_m;
            let r = cmd.aoi_radius_m;
            if c.iter().all(|v| v.is_finite()) && r.is_finite() && r > 0.0 {
                engine.map_mut().set_area_of_interest(Some(Sphere {
                    center: c.map(|v| v as f32),
                    radius: r as f32,
                }));
                tracing::info!(center = ?c, radius_m = r, "area of interest set");
            } else {
                tracing::warn!(center = ?c, radius_m = r, "area of interest ignored: not finite or radius not positive");
            }
        }
        Ok(OperatorCommandKind::Reset) => {
            engine.map_mut().reset();
            engine.clear_cache();
            tracing::info!("map reset");
        }
        Ok(_) => {}
        Err(e) => tracing::warn!("operator command ignored: {e}"),
    }
}

/// Scratch of the request answers.
#[derive(Default)]
struct Queries {
    padded: fusion::grid::Padded,
    points: Vec<Point>,
    point_items: Vec<SurfacePoint>,
    mesh: Mesh,
    mesh_scratch: MeshScratch,
    triangle_items: Vec<MeshTriangle>,
    block_items: Vec<shared_types::VoxelBlock>,
    segments: Vec<SegmentInfo>,
    seg_scratch: SegmentScratch,
}

impl Queries {
    fn header(&mut self, map: &TsdfMap, segment_id: u32, checksum: bool) -> MapResponseHeader {
        let st = map.pool().committed();
        MapResponseHeader {
            status: protocol::STATUS_OK,
            segment_id,
            frames_integrated: st.frames_integrated,
            label_frames: st.label_frames,
            map_generation: st.generation,
            map_checksum: if checksum { map.checksum() } else { 0 },
            block_count: map.slot_count() as u32,
            segment_count: map.segments(&mut self.seg_scratch, &mut self.segments) as u32,
            voxel_size_m: map.params().voxel_size_m,
            truncation_m: map.params().truncation_m,
            ..Default::default()
        }
    }

    fn serve(
        &mut self,
        map: &TsdfMap,
        servers: &fusion::service::Servers,
        max_items: usize,
    ) -> anyhow::Result<()> {
        let (points, mesh) = (&servers.points, &servers.mesh);
        let mut block_items = std::mem::take(&mut self.block_items);
        servers
            .blocks
            .serve(&mut block_items, |req: &BlocksRequest, items| {
                let mut h = self.header(map, 0, false);
                let total = map.slot_count();
                let first = (req.first_block as usize).min(total);
                let n = (req.max_blocks.min(fusion::service::MAX_BLOCKS_PER_PAGE) as usize)
                    .min(total - first);
                items.extend((first..first + n).map(|slot| *map.block(slot)));
                h.item_count = n as u32;
                h
            })?;
        self.block_items = block_items;
        let mut point_items = std::mem::take(&mut self.point_items);
        points.serve(&mut point_items, |req: &PointsRequest, items| {
            let t0 = Instant::now();
            let mut h = self.header(
                map,
                req.segment_id,
                req.flags & protocol::WITH_CHECKSUM != 0,
            );
            let within = (req.flags & protocol::POINTS_IN_AOI != 0)
                .then(|| map.area_of_interest())
                .flatten()
                .map(|s| Aabb {
                    min: s.center.map(|v| v - s.radius),
                    max: s.center.map(|v| v + s.radius),
                });
            let q = PointQuery {
                segment: req.segment_id,
                scene_radius_m: (req.flags & protocol::POINTS_WITH_SCENE != 0)
                    .then_some(req.scene_radius_m),
                within,
            };
            self.points.clear();
            let (n_seg, n_scene) = query_points(map, &q, &mut self.padded, &mut self.points);
            if req.segment_id != 0 && n_seg == 0 {
                h.status = protocol::STATUS_UNKNOWN_SEGMENT;
            }
            let keep = self.points.len().min(max_items);
            if keep < self.points.len() {
                h.status = protocol::STATUS_TRUNCATED;
            }
            items.extend(self.points[..keep].iter().map(|p| SurfacePoint {
                position_m: p.position,
                normal: p.normal,
                label: p.label,
                confidence: p.confidence,
            }));
            h.item_count = n_seg.min(keep) as u32;
            h.extra_count = (keep - n_seg.min(keep)).min(n_scene) as u32;
            tracing::debug!(
                segment = req.segment_id,
                points = keep,
                ms = t0.elapsed().as_secs_f64() * 1e3,
                "points request"
            );
            h
        })?;
        self.point_items = point_items;
        let mut triangle_items = std::mem::take(&mut self.triangle_items);
        mesh.serve(&mut triangle_items, |req: &MeshRequest, items| {
            let t0 = Instant::now();
            let mut h = self.header(
                map,
                req.segment_id,
                req.flags & protocol::WITH_CHECKSUM != 0,
            );
            let region = if req.segment_id != 0 {
                MeshRegion::Segment(req.segment_id)
            } else {
                match map.area_of_interest() {
                    Some(s) => MeshRegion::Sphere(Sphere {
                        center: s.center,
                        radius: s.radius + map.params().aoi_margin_m,
                    }),
                    None => MeshRegion::All,
                }
            };
            extract(map, region, &mut self.mesh_scratch, &mut self.mesh);
            if req.segment_id != 0 && self.mesh.triangles.is_empty() {
                h.status = protocol::STATUS_UNKNOWN_SEGMENT;
            }
            if self.mesh.triangles.len() > max_items {
                self.mesh.triangles.truncate(max_items);
                h.status = protocol::STATUS_TRUNCATED;
            }
            fusion::service::soup(&self.mesh, items);
            h.item_count = items.len() as u32;
            h.extra_count = self.mesh.vertex_count() as u32;
            tracing::debug!(
                segment = req.segment_id,
                triangles = items.len(),
                ms = t0.elapsed().as_secs_f64() * 1e3,
                "mesh request"
            );
            h
        })?;
        self.triangle_items = triangle_items;
        Ok(())
    }
}

// ---- offline tools ----------------------------------------------------------------------

fn mesh_folder(
    dir: &Path,
    out: &Path,
    params: MapParams,
    max_frames: Option<usize>,
    every: usize,
    capacity: usize,
) -> anyhow::Result<()> {
    let folder = fusion::frames::FrameFolder::open(dir)?;
    let mut indices: Vec<usize> = (0..folder.frames.len()).step_by(every).collect();
    if let Some(m) = max_frames {
        indices.truncate(m);
    }
    eprintln!(
        "fusion mesh: {} of {} frames of {} ({}x{}, fx {} fy {} cx {} cy {}), voxel {} m, truncation {} m",
        indices.len(),
        folder.frames.len(),
        dir.display(),
        folder.width,
        folder.height,
        folder.intrinsics.fx,
        folder.intrinsics.fy,
        folder.intrinsics.cx,
        folder.intrinsics.cy,
        params.voxel_size_m,
        params.truncation_m
    );
    let mut map = TsdfMap::in_memory(params, capacity)?;
    let mut depth = Vec::new();
    let started = Instant::now();
    let mut integrate_s = 0.0;
    let mut last_report = Instant::now();
    let mut dropped = 0usize;
    for (n, &i) in indices.iter().enumerate() {
        if transport::shutdown_requested() {
            bail!("interrupted after {n} frames");
        }
        folder.read_depth(i, &mut depth)?;
        let f = &folder.frames[i];
        let view = DepthView {
            depth: &depth,
            width: folder.width,
            height: folder.height,
            depth_scale_m: 0.001,
            intrinsics: folder.intrinsics,
            world_from_camera: f.world_from_camera,
            sequence: f.number,
            stamp_ns: 0,
        };
        let t0 = Instant::now();
        let stats = map.integrate(&view, None)?;
        integrate_s += t0.elapsed().as_secs_f64();
        dropped += stats.dropped_blocks;
        if n + 1 == indices.len() || last_report.elapsed() >= Duration::from_secs(1) {
            eprintln!(
                "  [{:>5}/{}] {}: {} blocks, {:.1} ms/frame",
                n + 1,
                indices.len(),
                f.depth_path
                    .file_name()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                map.slot_count(),
                integrate_s * 1e3 / (n + 1) as f64
            );
            last_report = Instant::now();
        }
    }
    if dropped > 0 {
        eprintln!(
            "fusion mesh: warning: the map was full ({capacity} blocks); {dropped} blocks were not allocated (raise --capacity)"
        );
    }
    let t0 = Instant::now();
    let mut mesh = Mesh::default();
    extract(
        &map,
        MeshRegion::All,
        &mut MeshScratch::default(),
        &mut mesh,
    );
    let mesh_ms = t0.elapsed().as_secs_f64() * 1e3;
    fusion::ply::write_ply(&mesh, out)?;
    println!(
        "{}: {} vertices, {} faces ({} frames in {:.1} s, {:.1} ms/frame integration, {:.0} ms marching cubes, {} blocks)",
        out.display(),
        mesh.vertex_count(),
        mesh.triangles.len(),
        indices.len(),
        started.elapsed().as_secs_f64(),
        integrate_s * 1e3 / indices.len().max(1) as f64,
        mesh_ms,
        map.slot_count()
    );
    Ok(())
}

fn eval(
    scene: &Path,
    views: usize,
    distance: f64,
    seed: u64,
    params: MapParams,
    json: bool,
) -> anyhow::Result<()> {
    use fusion::eval::{EvalOptions, LabelSource, run};
    anyhow::ensure!(views > 0, "--views must be at least 1");
    let opts = EvalOptions {
        views,
        distance_m: distance,
        params,
        noise_seed: seed,
        ..EvalOptions::default()
    };
    let mut reports = Vec::new();
    for (noise, labels) in [
        (false, LabelSource::Segmentation),
        (true, LabelSource::Segmentation),
        (false, LabelSource::GroundTruth),
        (true, LabelSource::GroundTruth),
    ] {
        let r = run(scene, &opts, noise, labels)
            .with_context(|| format!("evaluating {}", scene.display()))?;
        eprintln!(
            "{:<5} noise, {:<12} labels: {} points, surface MAD {:.3} mm (median {:.3}, p95 {:.3}, {} beyond {} mm), purity {:.3} over {} objects ({:.3} with contact voxels; own labels {:.3}; label images {:.3}), {} map segments, {:.2} ms/frame",
            if noise { "D435" } else { "no" },
            format!("{labels:?}"),
            r.points,
            r.surface_mad_mm,
            r.surface_median_mm,
            r.surface_p95_mm,
            r.outliers,
            fusion::eval::DISTANCE_CAP_M * 1e3,
            r.segment_purity,
            r.objects.len(),
            r.segment_purity_with_contacts,
            r.own_label_purity,
            r.frame_object_purity,
            r.map_segments,
            r.integrate_ms
        );
        for o in &r.objects {
            eprintln!(
                "    {:<16} {:>6} voxels, label {:>4}, purity {:.3}, precision {:.3}, own {:.3}, unlabelled {:.3}, other labels {:?}",
                o.name,
                o.voxels,
                o.majority_label,
                o.purity,
                o.precision,
                o.own_share,
                o.unlabelled,
                o.others
            );
        }
        reports.push(r);
    }
    let summary = serde_json::json!({
        "surface_mad_mm": reports[0].surface_mad_mm,
        "surface_mad_noisy_mm": reports[1].surface_mad_mm,
        "segment_purity": reports[0].segment_purity,
    });
    if json {
        println!(
            "{}",
            serde_json::json!({
                "scene": scene.display().to_string(),
                "views": views,
                "voxel_size_m": params.voxel_size_m,
                "runs": reports,
                "segment_purity_noisy": reports[1].segment_purity,
                "segment_purity_truth_labels": reports[2].segment_purity,
            })
        );
    }
    println!("{summary}");
    Ok(())
}

fn request(what: RequestKind, timeout: Duration) -> anyhow::Result<()> {
    let path = std::env::var_os(transport::ENV_PIPELINE_CONFIG)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("config/pipeline.toml"));
    let pipeline = transport::LoadedConfig::load(&path)?;
    let node = transport::create_node(
        &pipeline.config.pipeline,
        &format!("fusion-request-{}", std::process::id()),
    )?;
    let client = fusion::service::MapClient::new(&node, &pipeline.config)?;
    let status = |h: &MapResponseHeader| match h.status {
        protocol::STATUS_OK => "ok",
        protocol::STATUS_UNKNOWN_SEGMENT => "unknown segment",
        protocol::STATUS_TRUNCATED => "truncated",
        _ => "failed",
    };
    match what {
        RequestKind::Points {
            segment,
            scene_radius,
            checksum,
            out,
            json,
        } => {
            let req = PointsRequest {
                segment_id: segment,
                flags: if scene_radius.is_some() {
                    protocol::POINTS_WITH_SCENE
                } else {
                    0
                } | if checksum { protocol::WITH_CHECKSUM } else { 0 },
                scene_radius_m: scene_radius.unwrap_or(0.0),
                reserved: 0,
            };
            let mut pts = Vec::new();
            let h = client.points(req, timeout, &mut pts)?;
            if json {
                println!(
                    "{}",
                    serde_json::json!({
                        "status": status(&h), "segment_id": h.segment_id, "segment_points": h.item_count,
                        "scene_points": h.extra_count, "frames_integrated": h.frames_integrated,
                        "label_frames": h.label_frames, "map_generation": h.map_generation,
                        "map_checksum": format!("{:016x}", h.map_checksum), "block_count": h.block_count,
                        "segment_count": h.segment_count,
                    })
                );
            } else {
                println!(
                    "segment {}: {} ({} points, {} scene points; map: {} frames, {} blocks, {} segments, generation {}{})",
                    h.segment_id,
                    status(&h),
                    h.item_count,
                    h.extra_count,
                    h.frames_integrated,
                    h.block_count,
                    h.segment_count,
                    h.map_generation,
                    if checksum {
                        format!(", checksum {:016x}", h.map_checksum)
                    } else {
                        String::new()
                    }
                );
            }
            if let Some(out) = out {
                use std::io::Write;
                let mut f = std::io::BufWriter::new(
                    std::fs::File::create(&out)
                        .with_context(|| format!("creating {}", out.display()))?,
                );
                writeln!(
                    f,
                    "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\nproperty uint label\nend_header",
                    pts.len()
                )?;
                for p in &pts {
                    let (q, n) = (p.position_m, p.normal);
                    writeln!(
                        f,
                        "{} {} {} {} {} {} {}",
                        q[0], q[1], q[2], n[0], n[1], n[2], p.label
                    )?;
                }
                f.flush()?;
                println!("{}: {} points", out.display(), pts.len());
            }
        }
        RequestKind::Mesh { segment, out } => {
            let req = MeshRequest {
                segment_id: segment.unwrap_or(0),
                ..Default::default()
            };
            let mut tris = Vec::new();
            let h = client.mesh(req, timeout, &mut tris)?;
            let mesh = fusion::service::index_mesh(&tris);
            fusion::ply::write_ply(&mesh, &out)?;
            println!(
                "{}: {} ({} vertices, {} faces; map: {} frames, {} blocks)",
                out.display(),
                status(&h),
                mesh.vertex_count(),
                mesh.triangles.len(),
                h.frames_integrated,
                h.block_count
            );
        }
    }
    Ok(())
}
