//! Pairs depth frames with their label frames and drives the map.
//!
//! Segmentation publishes the labels of a depth frame some milliseconds after the frame
//! itself; fusion wants both in one pass. The engine keeps a bounded cache of recent depth
//! frames (copied out of shared memory, buffers reused) and a bounded list of label frames
//! whose depth frame has not been seen yet, matched by `(depth_sequence, stamp_ns)` (the
//! sequence alone repeats when camera ingest restarts):
//!
//! - a depth frame waits up to `label_wait_ms` for its labels, then is integrated without
//!   them; when it is integrated, older waiting frames are integrated first (without labels:
//!   segmentation works in order, so their labels will not come), so frames enter the map in
//!   order;
//! - labels whose depth frame waits are integrated with it at once;
//! - labels whose depth frame was integrated without labels and is still cached are applied
//!   in a label-only pass ([`TsdfMap::apply_labels`]);
//! - labels that arrive before their depth frame wait (up to `pending_labels` of them, for
//!   `4 * label_wait_ms`); labels whose depth frame is not cached and does not come are
//!   counted as unmatched and dropped (without the depth they cannot be placed in 3D);
//! - when the cache is full, the oldest frame is evicted (integrated first if it waits).
//!
//! With `wait_for_labels = false` depth frames are integrated on arrival and all labels take
//! the label-only pass.

use serde::Deserialize;

use crate::math::{Pinhole, Rigid};
use crate::tsdf::{DepthView, FrameError, FrameStats, LabelView, TsdfMap};
use shared_types::{DepthFrame, LabelFrame, MAX_DEPTH_PIXELS};

/// Parameters of the pairing (`[sync]` of `config/fusion.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyncParams {
    /// Depth frames kept (waiting for labels, or integrated, for late labels).
    pub depth_cache_frames: usize,
    /// How long a depth frame waits for its labels, milliseconds.
    pub label_wait_ms: u64,
    /// Label frames kept while their depth frame has not arrived.
    pub pending_labels: usize,
    /// Whether depth frames wait for labels at all.
    pub wait_for_labels: bool,
}

impl Default for SyncParams {
    fn default() -> Self {
        Self {
            depth_cache_frames: 8,
            label_wait_ms: 150,
            pending_labels: 8,
            wait_for_labels: true,
        }
    }
}

/// A depth frame as received (borrowed from shared memory).
#[derive(Debug, Clone, Copy)]
pub struct DepthInput<'a> {
    /// The image and its camera.
    pub view: DepthView<'a>,
}

impl<'a> DepthInput<'a> {
    /// The input of a `DepthFrame` message, checked (image size, pose, intrinsics).
    pub fn from_message(f: &'a DepthFrame) -> Result<Self, String> {
        f.validate()?;
        let pose = Rigid::from_pose(&f.world_from_camera)
            .ok_or("world_from_camera is not a valid pose")?;
        let k = Pinhole::from_message(&f.intrinsics);
        if !k.is_usable() {
            return Err(format!("unusable intrinsics {:?}", f.intrinsics));
        }
        Ok(Self {
            view: DepthView {
                depth: f.depth(),
                width: f.width as usize,
                height: f.height as usize,
                depth_scale_m: f.depth_scale_m,
                intrinsics: k,
                world_from_camera: pose,
                sequence: f.header.sequence,
                stamp_ns: f.header.stamp_ns,
            },
        })
    }
}

/// A label frame as received.
#[derive(Debug, Clone, Copy)]
pub struct LabelInput<'a> {
    /// `header.sequence` of its depth frame.
    pub depth_sequence: u64,
    /// `header.stamp_ns` (the depth frame's).
    pub stamp_ns: u64,
    /// The label image.
    pub view: LabelView<'a>,
}

impl<'a> LabelInput<'a> {
    /// The input of a `LabelFrame` message, checked (image size, intrinsics).
    pub fn from_message(f: &'a LabelFrame) -> Result<Self, String> {
        let n = f.width as usize * f.height as usize;
        if n == 0 || n > MAX_DEPTH_PIXELS {
            return Err(format!(
                "label image {}x{} outside the capacity",
                f.width, f.height
            ));
        }
        let k = Pinhole::from_message(&f.intrinsics);
        if !k.is_usable() {
            return Err(format!("unusable intrinsics {:?}", f.intrinsics));
        }
        Ok(Self {
            depth_sequence: f.depth_sequence,
            stamp_ns: f.header.stamp_ns,
            view: LabelView {
                labels: f.label_image(),
                width: f.width as usize,
                height: f.height as usize,
                intrinsics: k,
            },
        })
    }
}

/// What one transaction was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutcomeKind {
    /// A depth frame, with its labels.
    WithLabels,
    /// A depth frame without labels (none came in time, or none were waited for).
    DepthOnly,
    /// Labels of a depth frame integrated before.
    LateLabels,
}

/// One transaction of the engine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outcome {
    /// What it was.
    pub kind: OutcomeKind,
    /// `header.sequence` of the depth frame.
    pub depth_sequence: u64,
    /// `header.stamp_ns` of the depth frame.
    pub stamp_ns: u64,
    /// What it did.
    pub stats: FrameStats,
}

/// Counters of the pairing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SyncCounters {
    /// Depth frames received.
    pub depth_frames: u64,
    /// Label frames received.
    pub label_frames: u64,
    /// Depth frames integrated with labels.
    pub with_labels: u64,
    /// Depth frames integrated without labels.
    pub depth_only: u64,
    /// Label frames applied late.
    pub late_labels: u64,
    /// Label frames dropped: no depth frame.
    pub unmatched_labels: u64,
    /// Label frames dropped: their frame had labels already.
    pub duplicate_labels: u64,
    /// Frames that could not be integrated (invalid).
    pub rejected: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Free,
    Waiting,
    Integrated { labelled: bool },
}

#[derive(Debug)]
struct CachedDepth {
    state: State,
    sequence: u64,
    stamp_ns: u64,
    width: usize,
    height: usize,
    depth_scale_m: f32,
    intrinsics: Pinhole,
    world_from_camera: Rigid,
    pixels: Vec<u16>,
    received_ms: u64,
    order: u64,
}

impl CachedDepth {
    fn view(&self) -> DepthView<'_> {
        DepthView {
            depth: &self.pixels,
            width: self.width,
            height: self.height,
            depth_scale_m: self.depth_scale_m,
            intrinsics: self.intrinsics,
            world_from_camera: self.world_from_camera,
            sequence: self.sequence,
            stamp_ns: self.stamp_ns,
        }
    }
}

#[derive(Debug)]
struct CachedLabels {
    used: bool,
    depth_sequence: u64,
    stamp_ns: u64,
    width: usize,
    height: usize,
    intrinsics: Pinhole,
    labels: Vec<u16>,
    received_ms: u64,
}

impl CachedLabels {
    fn view(&self) -> LabelView<'_> {
        LabelView {
            labels: &self.labels,
            width: self.width,
            height: self.height,
            intrinsics: self.intrinsics,
        }
    }
}

/// The map with its frame pairing.
#[derive(Debug)]
pub struct Engine {
    map: TsdfMap,
    params: SyncParams,
    depth: Vec<CachedDepth>,
    labels: Vec<CachedLabels>,
    order: u64,
    counters: SyncCounters,
}

impl Engine {
    /// An engine around `map`.
    pub fn new(map: TsdfMap, params: SyncParams) -> Self {
        let depth = (0..params.depth_cache_frames.max(1))
            .map(|_| CachedDepth {
                state: State::Free,
                sequence: 0,
                stamp_ns: 0,
                width: 0,
                height: 0,
                depth_scale_m: 0.001,
                intrinsics: Pinhole {
                    fx: 1.0,
                    fy: 1.0,
                    cx: 0.0,
                    cy: 0.0,
                },
                world_from_camera: Rigid::IDENTITY,
                pixels: Vec::new(),
                received_ms: 0,
                order: 0,
            })
            .collect();
        let labels = (0..params.pending_labels.max(1))
            .map(|_| CachedLabels {
                used: false,
                depth_sequence: 0,
                stamp_ns: 0,
                width: 0,
                height: 0,
                intrinsics: Pinhole {
                    fx: 1.0,
                    fy: 1.0,
                    cx: 0.0,
                    cy: 0.0,
                },
                labels: Vec::new(),
                received_ms: 0,
            })
            .collect();
        Self {
            map,
            params,
            depth,
            labels,
            order: 0,
            counters: SyncCounters::default(),
        }
    }

    /// The map.
    pub fn map(&self) -> &TsdfMap {
        &self.map
    }

    /// The map, mutable (commands: area of interest, reset; queries).
    pub fn map_mut(&mut self) -> &mut TsdfMap {
        &mut self.map
    }

    /// The counters.
    pub fn counters(&self) -> &SyncCounters {
        &self.counters
    }

    /// Forgets cached frames (after a map reset).
    pub fn clear_cache(&mut self) {
        for d in &mut self.depth {
            d.state = State::Free;
        }
        for l in &mut self.labels {
            l.used = false;
        }
    }

    /// Number of depth frames waiting for labels.
    pub fn waiting(&self) -> usize {
        self.depth
            .iter()
            .filter(|d| d.state == State::Waiting)
            .count()
    }

    fn integrate_slot(
        &mut self,
        i: usize,
        label: Option<usize>,
        done: &mut impl FnMut(&TsdfMap, Outcome),
    ) {
        let d = &self.depth[i];
        let result = match label {
            Some(l) => self.map.integrate(&d.view(), Some(&self.labels[l].view())),
            None => self.map.integrate(&d.view(), None),
        };
        let (seq, stamp) = (d.sequence, d.stamp_ns);
        self.depth[i].state = State::Integrated {
            labelled: label.is_some(),
        };
        if let Some(l) = label {
            self.labels[l].used = false;
        }
        self.report(
            result,
            seq,
            stamp,
            if label.is_some() {
                OutcomeKind::WithLabels
            } else {
                OutcomeKind::DepthOnly
            },
            done,
        );
    }

    fn report(
        &mut self,
        result: Result<FrameStats, FrameError>,
        seq: u64,
        stamp: u64,
        kind: OutcomeKind,
        done: &mut impl FnMut(&TsdfMap, Outcome),
    ) {
        match result {
            Ok(stats) => {
                match kind {
                    OutcomeKind::WithLabels => self.counters.with_labels += 1,
                    OutcomeKind::DepthOnly => self.counters.depth_only += 1,
                    OutcomeKind::LateLabels => self.counters.late_labels += 1,
                }
                done(
                    &self.map,
                    Outcome {
                        kind,
                        depth_sequence: seq,
                        stamp_ns: stamp,
                        stats,
                    },
                );
            }
            Err(e) => {
                self.counters.rejected += 1;
                tracing::warn!(depth_sequence = seq, "frame not integrated: {e}");
            }
        }
    }

    /// Integrates the waiting frames received before `order` (without labels).
    fn flush_older(&mut self, order: u64, done: &mut impl FnMut(&TsdfMap, Outcome)) {
        loop {
            let oldest = (0..self.depth.len())
                .filter(|&i| self.depth[i].state == State::Waiting && self.depth[i].order < order)
                .min_by_key(|&i| self.depth[i].order);
            match oldest {
                Some(i) => self.integrate_slot(i, None, done),
                None => return,
            }
        }
    }

    fn find_labels(&self, seq: u64, stamp: u64) -> Option<usize> {
        self.labels
            .iter()
            .position(|l| l.used && l.depth_sequence == seq && l.stamp_ns == stamp)
    }

    /// A depth frame arrived at `now_ms` (any monotonic clock in milliseconds).
    pub fn on_depth(
        &mut self,
        input: &DepthInput<'_>,
        now_ms: u64,
        done: &mut impl FnMut(&TsdfMap, Outcome),
    ) {
        self.counters.depth_frames += 1;
        let v = &input.view;
        if v.depth.len() != v.width * v.height || v.width == 0 {
            self.counters.rejected += 1;
            tracing::warn!(
                depth_sequence = v.sequence,
                "depth frame has {} pixels for {}x{}",
                v.depth.len(),
                v.width,
                v.height
            );
            return;
        }
        // A slot: free, else the oldest integrated, else the oldest waiting (integrated now).
        let pick = |s: &Self, want: fn(State) -> bool| {
            (0..s.depth.len())
                .filter(|&i| want(s.depth[i].state))
                .min_by_key(|&i| s.depth[i].order)
        };
        let slot = match pick(self, |s| s == State::Free)
            .or_else(|| pick(self, |s| matches!(s, State::Integrated { .. })))
        {
            Some(i) => i,
            None => {
                let i = pick(self, |s| s == State::Waiting).expect("cache has slots");
                self.flush_older(self.depth[i].order + 1, done);
                i
            }
        };
        self.order += 1;
        let d = &mut self.depth[slot];
        d.state = State::Waiting;
        d.sequence = v.sequence;
        d.stamp_ns = v.stamp_ns;
        d.width = v.width;
        d.height = v.height;
        d.depth_scale_m = v.depth_scale_m;
        d.intrinsics = v.intrinsics;
        d.world_from_camera = v.world_from_camera;
        d.pixels.clear();
        d.pixels.extend_from_slice(v.depth);
        d.received_ms = now_ms;
        d.order = self.order;
        let order = self.order;
        if let Some(l) = self.find_labels(v.sequence, v.stamp_ns) {
            self.flush_older(order, done);
            self.integrate_slot(slot, Some(l), done);
        } else if !self.params.wait_for_labels {
            self.flush_older(order, done);
            self.integrate_slot(slot, None, done);
        }
    }

    /// A label frame arrived at `now_ms`.
    pub fn on_labels(
        &mut self,
        input: &LabelInput<'_>,
        now_ms: u64,
        done: &mut impl FnMut(&TsdfMap, Outcome),
    ) {
        self.counters.label_frames += 1;
        let found = self.depth.iter().position(|d| {
            d.state != State::Free
                && d.sequence == input.depth_sequence
                && d.stamp_ns == input.stamp_ns
        });
        // Keep a copy: the frame may have to wait, and the pass reads it after the sample is
        // released.
        let l = self.store_labels(input, now_ms);
        match found {
            Some(i) => match self.depth[i].state {
                State::Waiting => {
                    let order = self.depth[i].order;
                    self.flush_older(order, done);
                    self.integrate_slot(i, Some(l), done);
                }
                State::Integrated { labelled: false } => {
                    let result = self
                        .map
                        .apply_labels(&self.depth[i].view(), &self.labels[l].view());
                    self.labels[l].used = false;
                    self.depth[i].state = State::Integrated { labelled: true };
                    let (seq, stamp) = (self.depth[i].sequence, self.depth[i].stamp_ns);
                    self.report(result, seq, stamp, OutcomeKind::LateLabels, done);
                }
                State::Integrated { labelled: true } => {
                    self.labels[l].used = false;
                    self.counters.duplicate_labels += 1;
                }
                State::Free => unreachable!("found a used slot"),
            },
            None => {
                // Waits for its depth frame (see on_tick for the time limit).
            }
        }
    }

    fn store_labels(&mut self, input: &LabelInput<'_>, now_ms: u64) -> usize {
        let i = match self.labels.iter().position(|l| !l.used) {
            Some(i) => i,
            None => {
                let oldest = (0..self.labels.len())
                    .min_by_key(|&i| self.labels[i].received_ms)
                    .expect("slots");
                self.counters.unmatched_labels += 1;
                oldest
            }
        };
        let l = &mut self.labels[i];
        l.used = true;
        l.depth_sequence = input.depth_sequence;
        l.stamp_ns = input.stamp_ns;
        l.width = input.view.width;
        l.height = input.view.height;
        l.intrinsics = input.view.intrinsics;
        l.labels.clear();
        l.labels.extend_from_slice(input.view.labels);
        l.received_ms = now_ms;
        i
    }

    /// Time passed: integrates frames whose labels did not come in time and drops labels
    /// whose depth frame did not come.
    pub fn on_tick(&mut self, now_ms: u64, done: &mut impl FnMut(&TsdfMap, Outcome)) {
        let wait = self.params.label_wait_ms;
        loop {
            let due = (0..self.depth.len())
                .filter(|&i| {
                    self.depth[i].state == State::Waiting
                        && now_ms.saturating_sub(self.depth[i].received_ms) >= wait
                })
                .min_by_key(|&i| self.depth[i].order);
            match due {
                Some(i) => {
                    let order = self.depth[i].order;
                    self.flush_older(order, done);
                    self.integrate_slot(i, None, done);
                }
                None => break,
            }
        }
        for l in &mut self.labels {
            if l.used && now_ms.saturating_sub(l.received_ms) >= 4 * wait.max(1) {
                l.used = false;
                self.counters.unmatched_labels += 1;
            }
        }
    }

    /// Integrates every waiting frame now (shutdown, tests).
    pub fn flush(&mut self, done: &mut impl FnMut(&TsdfMap, Outcome)) {
        self.flush_older(u64::MAX, done);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tsdf::MapParams;
    use crate::tsdf::tests::{view, wall};

    fn engine(params: SyncParams) -> Engine {
        Engine::new(
            TsdfMap::in_memory(MapParams::default(), 4096).unwrap(),
            params,
        )
    }

    #[test]
    fn pairs_depth_and_labels_in_any_order_and_times_out() {
        let mut e = engine(SyncParams::default());
        let (depth, k) = wall(0.5);
        let labels = vec![1u16; 160 * 120];
        let lv = LabelView {
            labels: &labels,
            width: 160,
            height: 120,
            intrinsics: k,
        };
        let mut log = Vec::new();
        let mut done = |_: &TsdfMap, o: Outcome| log.push((o.kind, o.depth_sequence));
        // Depth first, then labels.
        e.on_depth(
            &DepthInput {
                view: view(&depth, k, Rigid::IDENTITY, 0),
            },
            0,
            &mut done,
        );
        e.on_labels(
            &LabelInput {
                depth_sequence: 0,
                stamp_ns: 0,
                view: lv,
            },
            5,
            &mut done,
        );
        // Labels first, then depth.
        e.on_labels(
            &LabelInput {
                depth_sequence: 1,
                stamp_ns: 1000,
                view: lv,
            },
            10,
            &mut done,
        );
        e.on_depth(
            &DepthInput {
                view: view(&depth, k, Rigid::IDENTITY, 1),
            },
            12,
            &mut done,
        );
        // No labels: integrated after the wait.
        e.on_depth(
            &DepthInput {
                view: view(&depth, k, Rigid::IDENTITY, 2),
            },
            20,
            &mut done,
        );
        e.on_tick(100, &mut done);
        e.on_tick(200, &mut done);
        // Late labels for frame 2; labels with a wrong stamp never match.
        e.on_labels(
            &LabelInput {
                depth_sequence: 2,
                stamp_ns: 2000,
                view: lv,
            },
            210,
            &mut done,
        );
        e.on_labels(
            &LabelInput {
                depth_sequence: 2,
                stamp_ns: 99,
                view: lv,
            },
            211,
            &mut done,
        );
        e.on_tick(2000, &mut done);
        assert_eq!(
            log,
            vec![
                (OutcomeKind::WithLabels, 0),
                (OutcomeKind::WithLabels, 1),
                (OutcomeKind::DepthOnly, 2),
                (OutcomeKind::LateLabels, 2),
            ]
        );
        let c = *e.counters();
        assert_eq!(c.unmatched_labels, 1);
        assert_eq!(e.map().frames_integrated(), 3);
        assert_eq!(e.map().label_frames(), 3);
    }

    #[test]
    fn frames_enter_in_order_and_a_full_cache_evicts() {
        let mut e = engine(SyncParams {
            depth_cache_frames: 2,
            ..SyncParams::default()
        });
        let (depth, k) = wall(0.5);
        let labels = vec![1u16; 160 * 120];
        let lv = LabelView {
            labels: &labels,
            width: 160,
            height: 120,
            intrinsics: k,
        };
        let mut log = Vec::new();
        let mut done = |_: &TsdfMap, o: Outcome| log.push((o.kind, o.depth_sequence));
        for s in 0..3 {
            e.on_depth(
                &DepthInput {
                    view: view(&depth, k, Rigid::IDENTITY, s),
                },
                s,
                &mut done,
            );
        }
        // Frame 0 was evicted (integrated) to make room for frame 2.
        assert_eq!(e.counters().depth_only, 1);
        // Labels of frame 2: frame 1 goes in first, without labels.
        e.on_labels(
            &LabelInput {
                depth_sequence: 2,
                stamp_ns: 2000,
                view: lv,
            },
            3,
            &mut done,
        );
        assert_eq!(
            log,
            vec![
                (OutcomeKind::DepthOnly, 0),
                (OutcomeKind::DepthOnly, 1),
                (OutcomeKind::WithLabels, 2)
            ]
        );
        assert_eq!(e.waiting(), 0);
    }
}
