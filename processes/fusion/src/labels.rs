//! The incrementally segmented scene model (after Tateno et al. 2016): matching the segments
//! of a label frame to map labels, label propagation, merges, and the per-voxel
//! confidence rule. Plain data in, plain data out; [`crate::tsdf`] feeds it.
//!
//! Per label frame, the integration pass records every voxel of the touched blocks that lies
//! within the *label band* (`|measured sdf| <= band_voxels * voxel_size`, or its fused
//! `|tsdf|` below that after the update) and projects onto a labelled pixel, with the frame
//! segment `s` it sees; a recorded voxel that already carries a label `m` counts once towards
//! the overlap `c(s, m)`. Then:
//!
//! 1. **Matching.** For each frame segment `s`, let `L_s = Σ_m c(s, m)` (its voxels that
//!    already carried a label) and `m*` the label with the largest `c(s, m*)` (ties: the
//!    smaller label). `s` takes `m*` when `c(s, m*) >= match_min_voxels` and
//!    `c(s, m*) >= match_min_overlap * L_s`. Several frame segments may take the same label
//!    (an object split by an occluder stays one object). A segment that is not the *holder*
//!    of `m*` (another segment of the frame overlaps `m*` more) takes it only when
//!    `c(s, m*) >= match_min_share * n_s` (`n_s`: its band voxels): an object first glimpsed
//!    inside its neighbour's segment (entering at the image border, say) keeps only a few
//!    voxels of the neighbour's label, and would otherwise inherit that label for good,
//!    since the next frames match its own segment to the few voxels it already carries.
//! 2. **Propagation.** A segment that matches nothing gets a new label (labels are never
//!    reused) when it has at least `new_segment_min_voxels` band voxels; smaller ones leave
//!    their voxels unchanged.
//! 3. **Merges.** Let `V_m = Σ_s c(s, m)`. Segment `s` *covers* label `m` when
//!    `c(s, m) >= merge_min_voxels` and `c(s, m) >= merge_min_coverage * V_m`. A frame in
//!    which one segment covers both `m1` and `m2` is a join of the pair, a frame in which
//!    different segments cover them a separation. When
//!    `joins - merge_separation_weight * separations >= merge_min_views`, the larger label is
//!    merged into the smaller (every voxel relabelled). Evidence is kept in memory only (a
//!    restart delays a merge, no more). With `split_adjacent`, of two frame segments that
//!    touch in the label image and matched the same label, the one overlapping it less takes
//!    its next match or a new label (off by default: it lowered purity on both scenes).
//! 4. **Confidence rule** ([`vote`], once per voxel and frame): with frame label `l` and voxel
//!    label/confidence `(m, c)`: if `m == 0` (or `c <= 0`): `(l, 1)`; if `m == l`:
//!    `(m, min(c + 1, max_confidence))`; otherwise `c - 1`, and when that reaches 0 the voxel
//!    takes `(l, 1)`.
//! 5. **Protection against merged segments.** When a frame segment `s` covers a label `m`
//!    (as in step 3) but was matched to another label, the frame has put two map objects into
//!    one segment (under-segmentation, or one object the map still has as two): `s` casts no
//!    votes on the voxels of `m`. Whether the two are one object is left to the merge evidence
//!    of step 3, which a single view cannot decide.

use std::collections::BTreeMap;

use serde::Deserialize;
use shared_types::Voxel;

/// Parameters of the label update (`[labels]` of `config/fusion.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LabelParams {
    /// Voxels within this many voxel sizes of the measured surface take part.
    pub band_voxels: f32,
    /// Cap of the per-voxel confidence.
    pub max_confidence: f32,
    /// Share of a frame segment's previously labelled voxels its best label must hold.
    pub match_min_overlap: f32,
    /// Smallest overlap (voxels) that counts as a match.
    pub match_min_voxels: u32,
    /// Share of a frame segment's band voxels its best label must hold when another segment
    /// of the frame overlaps that label more (0: no such condition).
    pub match_min_share: f32,
    /// Smallest unmatched segment (band voxels) that gets a new label.
    pub new_segment_min_voxels: u32,
    /// Share of a label's voxels in the frame one segment must hold to cover it.
    pub merge_min_coverage: f32,
    /// Smallest overlap (voxels) that can cover a label.
    pub merge_min_voxels: u32,
    /// Net frames of coinciding labels before they are merged (0: never merge).
    pub merge_min_views: u32,
    /// Each map label goes to at most one frame segment per frame (the one overlapping it
    /// most); a segment whose best label went to another takes its next match or a new
    /// label, which splits a label the frame sees as two objects.
    pub one_to_one: bool,
    /// Two frame segments that touch in the label image (at least `adjacent_min_px` pixel
    /// pairs) are two objects for the frame: when both match the same map label, the one
    /// overlapping it less takes its next match not held by a touching segment, or a new
    /// label. Segments that do not touch may still share a label (an object cut in two by
    /// an occluder).
    pub split_adjacent: bool,
    /// Boundary pixel pairs (4-neighbours) from which two frame segments touch.
    pub adjacent_min_px: u32,
    /// Weight of a frame that sees two labels in different segments against the frames
    /// that see them in one: they merge when `joins - weight * separations` reaches
    /// `merge_min_views`.
    pub merge_separation_weight: f32,
}

impl Default for LabelParams {
    fn default() -> Self {
        Self {
            band_voxels: 1.0,
            max_confidence: 20.0,
            match_min_overlap: 0.3,
            match_min_voxels: 8,
            match_min_share: 0.5,
            new_segment_min_voxels: 20,
            merge_min_coverage: 0.6,
            merge_min_voxels: 30,
            merge_min_views: 3,
            one_to_one: false,
            split_adjacent: false,
            adjacent_min_px: 4,
            merge_separation_weight: 1.0,
        }
    }
}

impl LabelParams {
    /// Checks the ranges; returns the offending key and why.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |k: &str, m: String| Err((k.to_string(), m));
        if !(self.band_voxels.is_finite() && self.band_voxels > 0.0) {
            return bad(
                "band_voxels",
                format!("expected > 0, found {}", self.band_voxels),
            );
        }
        if !(self.max_confidence.is_finite() && self.max_confidence >= 1.0) {
            return bad(
                "max_confidence",
                format!("expected >= 1, found {}", self.max_confidence),
            );
        }
        for (k, v) in [
            ("match_min_overlap", self.match_min_overlap),
            ("merge_min_coverage", self.merge_min_coverage),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 1.0) {
                return bad(k, format!("expected a share in (0, 1], found {v}"));
            }
        }
        if !(self.match_min_share.is_finite() && (0.0..=1.0).contains(&self.match_min_share)) {
            return bad(
                "match_min_share",
                format!("expected a share in [0, 1], found {}", self.match_min_share),
            );
        }
        if !(self.merge_separation_weight.is_finite() && self.merge_separation_weight >= 0.0) {
            return bad(
                "merge_separation_weight",
                format!("expected >= 0, found {}", self.merge_separation_weight),
            );
        }
        if self.merge_min_coverage <= 0.5 {
            return bad(
                "merge_min_coverage",
                format!(
                    "expected above 0.5 (a label is covered by at most one segment), found {}",
                    self.merge_min_coverage
                ),
            );
        }
        Ok(())
    }
}

/// Applies the confidence rule (module docs, step 4) for frame label `label` (never 0).
/// Returns whether the voxel changed.
#[inline]
pub fn vote(voxel: &mut Voxel, label: u32, max_confidence: f32) -> bool {
    debug_assert_ne!(label, 0);
    if voxel.label == 0 || voxel.confidence <= 0.0 {
        voxel.label = label;
        voxel.confidence = 1.0;
        return true;
    }
    if voxel.label == label {
        let c = (voxel.confidence + 1.0).min(max_confidence);
        let changed = c != voxel.confidence;
        voxel.confidence = c;
        return changed;
    }
    voxel.confidence -= 1.0;
    if voxel.confidence <= 0.0 {
        voxel.label = label;
        voxel.confidence = 1.0;
    }
    true
}

/// One overlap count `c(s, m)`: band voxels of frame segment `frame` that carried map
/// label `map`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Overlap {
    /// Frame segment.
    pub frame: u16,
    /// Map label (never 0).
    pub map: u32,
    /// Voxels.
    pub count: u32,
}

/// The result of matching one frame.
#[derive(Debug, Clone, Default)]
pub struct Matching {
    /// Map label per frame segment that occurs, sorted by frame segment: `(s, label)`;
    /// label 0 = the segment leaves voxels unchanged.
    pub assignment: Vec<(u16, u32)>,
    /// Labels created for this frame.
    pub new_labels: u32,
    /// Merges decided for this frame, `(from, into)`, `into < from`, in order.
    pub merges: Vec<(u32, u32)>,
    /// Map labels covered by a frame segment other than their own match, `(label, s)`,
    /// sorted by label: their voxels are not voted down by `s` (step 5).
    pub protected: Vec<(u32, u16)>,
}

impl Matching {
    /// Whether frame segment `s` must leave voxels of map label `m` alone (it covers `m`,
    /// but was matched to another label: the frame may have merged two objects).
    pub fn is_protected(&self, m: u32, s: u16) -> bool {
        self.protected
            .binary_search_by_key(&m, |&(l, _)| l)
            .is_ok_and(|i| self.protected[i].1 == s)
    }

    /// The label of frame segment `s` (0 when it leaves voxels unchanged or did not occur).
    pub fn label_of(&self, s: u16) -> u32 {
        self.assignment
            .binary_search_by_key(&s, |&(f, _)| f)
            .map(|i| self.assignment[i].1)
            .unwrap_or(0)
    }
}

/// Matches frames to the map and keeps the merge evidence between frames.
#[derive(Debug, Clone, Default)]
pub struct Labeller {
    /// Evidence that two labels are one object, keyed `(smaller, larger)`: frames that saw
    /// them in one segment (joins) and in different segments (separations).
    evidence: BTreeMap<(u32, u32), (u32, u32)>,
    scratch_v: BTreeMap<u32, u32>,
    scratch_owner: BTreeMap<u32, u16>,
    scratch_claim: BTreeMap<u32, (u16, u32)>,
}

impl Labeller {
    /// A labeller without evidence.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets all merge evidence (map reset).
    pub fn clear(&mut self) {
        self.evidence.clear();
    }

    /// The evidence of the pair `(a, b)`: `(joins, separations)`.
    pub fn evidence(&self, a: u32, b: u32) -> (u32, u32) {
        self.evidence
            .get(&(a.min(b), a.max(b)))
            .copied()
            .unwrap_or((0, 0))
    }

    /// Matches one frame (module docs, steps 1–3).
    ///
    /// `overlaps` are the counts `c(s, m)` (any order, unique `(s, m)`; it is sorted in
    /// place); `segment_voxels` the band voxels per frame segment `(s, n_s)`, sorted by `s`;
    /// `next_label` the label counter (advanced for new labels). At most `max_merges` merges
    /// are decided; further ones wait for a later frame. `adjacent` lists the pairs of
    /// frame segments `(a, b)`, `a < b`, that touch in the label image, sorted (used with
    /// `split_adjacent`).
    #[allow(clippy::too_many_arguments)]
    pub fn match_frame(
        &mut self,
        params: &LabelParams,
        overlaps: &mut [Overlap],
        segment_voxels: &[(u16, u32)],
        adjacent: &[(u16, u16)],
        next_label: &mut u32,
        max_merges: usize,
        out: &mut Matching,
    ) {
        out.assignment.clear();
        out.merges.clear();
        out.protected.clear();
        out.new_labels = 0;
        overlaps.sort_unstable_by(|a, b| {
            a.frame
                .cmp(&b.frame)
                .then(b.count.cmp(&a.count))
                .then(a.map.cmp(&b.map))
        });
        // V_m.
        self.scratch_v.clear();
        for o in overlaps.iter() {
            *self.scratch_v.entry(o.map).or_insert(0) += o.count;
        }
        self.scratch_owner.clear();
        // The holder of each label: the segment that overlaps it most (ties: the smaller
        // segment). With one-to-one matching it claims the label.
        self.scratch_claim.clear();
        for o in overlaps.iter() {
            let e = self
                .scratch_claim
                .entry(o.map)
                .or_insert((o.frame, o.count));
            if o.count > e.1 {
                *e = (o.frame, o.count);
            }
        }
        let mut i = 0;
        for &(s, n_s) in segment_voxels {
            while i < overlaps.len() && overlaps[i].frame < s {
                i += 1;
            }
            let start = i;
            while i < overlaps.len() && overlaps[i].frame == s {
                i += 1;
            }
            let mine = &overlaps[start..i];
            let labelled: u32 = mine.iter().map(|o| o.count).sum();
            let claim = &self.scratch_claim;
            let held = |m: u32| claim.get(&m).is_some_and(|&(f, _)| f == s);
            let best = mine.iter().find(|o| !params.one_to_one || held(o.map));
            let label = match best {
                Some(best)
                    if best.count >= params.match_min_voxels
                        && best.count as f32 >= params.match_min_overlap * labelled as f32
                        && (held(best.map)
                            || best.count as f32 >= params.match_min_share * n_s as f32) =>
                {
                    best.map
                }
                _ if n_s >= params.new_segment_min_voxels && *next_label < u32::MAX => {
                    *next_label += 1;
                    out.new_labels += 1;
                    *next_label - 1
                }
                _ => 0,
            };
            out.assignment.push((s, label));
            // Covered labels of this segment.
            let mut covered: [u32; 16] = [0; 16];
            let mut nc = 0;
            for o in mine {
                let v = self.scratch_v.get(&o.map).copied().unwrap_or(0);
                if o.count >= params.merge_min_voxels
                    && o.count as f32 >= params.merge_min_coverage * v as f32
                {
                    self.scratch_owner.insert(o.map, s);
                    if nc < covered.len() {
                        covered[nc] = o.map;
                        nc += 1;
                    }
                }
            }
            if params.merge_min_views > 0 {
                for a in 0..nc {
                    for b in a + 1..nc {
                        let key = (covered[a].min(covered[b]), covered[a].max(covered[b]));
                        self.evidence.entry(key).or_insert((0, 0)).0 += 1;
                    }
                }
            }
        }
        if params.split_adjacent && !adjacent.is_empty() {
            split_adjacent(params, overlaps, segment_voxels, adjacent, next_label, out);
        }
        // Evidence against: both covered, by different segments.
        if params.merge_min_views > 0 {
            let owners: Vec<(u32, u16)> =
                self.scratch_owner.iter().map(|(&m, &s)| (m, s)).collect();
            for (i, &(a, sa)) in owners.iter().enumerate() {
                for &(b, sb) in &owners[i + 1..] {
                    if sa != sb {
                        self.evidence.entry((a, b)).or_insert((0, 0)).1 += 1;
                    }
                }
            }
        }
        // Covered labels that are not their segment's match keep their voxels (step 5).
        for (&m, &s) in &self.scratch_owner {
            if out.label_of(s) != m {
                out.protected.push((m, s));
            }
        }
        if params.merge_min_views == 0 {
            return;
        }
        // Merges, smallest pairs first; a label merged away in this frame is not used again.
        let weight = params.merge_separation_weight;
        let ready: Vec<(u32, u32)> = self
            .evidence
            .iter()
            .filter(|(_, (j, n))| *j as f32 - weight * *n as f32 >= params.merge_min_views as f32)
            .map(|(k, _)| *k)
            .collect();
        for (a, b) in ready {
            if out.merges.len() >= max_merges {
                break;
            }
            let resolve = |mut l: u32, merges: &[(u32, u32)]| {
                while let Some(&(_, into)) = merges.iter().find(|(from, _)| *from == l) {
                    l = into;
                }
                l
            };
            let (ra, rb) = (resolve(a, &out.merges), resolve(b, &out.merges));
            self.evidence.remove(&(a, b));
            if ra == rb {
                continue;
            }
            let (into, from) = (ra.min(rb), ra.max(rb));
            out.merges.push((from, into));
        }
        if out.merges.is_empty() {
            return;
        }
        // Re-key evidence of merged labels and resolve assignments.
        let merges = out.merges.clone();
        let resolve = |mut l: u32| {
            while let Some(&(_, into)) = merges.iter().find(|(from, _)| *from == l) {
                l = into;
            }
            l
        };
        let old = std::mem::take(&mut self.evidence);
        for ((a, b), e) in old {
            let (ra, rb) = (resolve(a), resolve(b));
            if ra != rb {
                let key = (ra.min(rb), ra.max(rb));
                let entry = self.evidence.entry(key).or_insert((0, 0));
                *entry = (entry.0.max(e.0), entry.1.max(e.1));
            }
        }
        for (_, l) in &mut out.assignment {
            *l = resolve(*l);
        }
        // A merged label is no longer protected from its (now same) segment.
        out.protected.retain(|&(m, s)| {
            resolve(m)
                != out.assignment[out
                    .assignment
                    .binary_search_by_key(&s, |&(f, _)| f)
                    .expect("segment")]
                .1
        });
    }
}

/// The frame segments that touch a segment which matched the same label split off (see
/// [`LabelParams::split_adjacent`]): per label, segments by decreasing overlap; one touching
/// a segment that keeps the label takes its next match (thresholds as in step 1) that no
/// touching segment holds, else a new label (or none when it is small).
fn split_adjacent(
    params: &LabelParams,
    overlaps: &[Overlap],
    segment_voxels: &[(u16, u32)],
    adjacent: &[(u16, u16)],
    next_label: &mut u32,
    out: &mut Matching,
) {
    let touches = |a: u16, b: u16| adjacent.binary_search(&(a.min(b), a.max(b))).is_ok();
    // Overlaps sorted by frame segment, then count (descending), then label.
    let of = |s: u16| {
        let start = overlaps.partition_point(|o| o.frame < s);
        let end = overlaps.partition_point(|o| o.frame <= s);
        &overlaps[start..end]
    };
    let mut order: Vec<(u32, u32, u16)> = out
        .assignment
        .iter()
        .filter(|&&(_, l)| l != 0)
        .map(|&(s, l)| {
            let c = of(s).iter().find(|o| o.map == l).map_or(0, |o| o.count);
            (l, c, s)
        })
        .collect();
    if order.len() < 2 {
        return;
    }
    order.sort_unstable_by(|a, b| a.0.cmp(&b.0).then(b.1.cmp(&a.1)).then(a.2.cmp(&b.2)));
    let mut i = 0;
    while i < order.len() {
        let label = order[i].0;
        let mut j = i;
        while j < order.len() && order[j].0 == label {
            j += 1;
        }
        for k in i + 1..j {
            let s = order[k].2;
            let keeps = |t: u16| {
                order[i..k]
                    .iter()
                    .any(|&(_, _, o)| o == t && out.label_of(o) == label)
            };
            if !order[i..k]
                .iter()
                .any(|&(_, _, o)| keeps(o) && touches(s, o))
            {
                continue;
            }
            let mine = of(s);
            let labelled: u32 = mine.iter().map(|o| o.count).sum();
            let held_by_touching = |m: u32| {
                out.assignment
                    .iter()
                    .any(|&(t, l)| l == m && t != s && touches(s, t))
            };
            let next = mine.iter().find(|o| {
                o.map != label
                    && o.count >= params.match_min_voxels
                    && o.count as f32 >= params.match_min_overlap * labelled as f32
                    && !held_by_touching(o.map)
            });
            let n_s = segment_voxels
                .binary_search_by_key(&s, |&(f, _)| f)
                .map_or(0, |x| segment_voxels[x].1);
            let new = match next {
                Some(o) => o.map,
                None if n_s >= params.new_segment_min_voxels && *next_label < u32::MAX => {
                    *next_label += 1;
                    out.new_labels += 1;
                    *next_label - 1
                }
                None => 0,
            };
            let x = out
                .assignment
                .binary_search_by_key(&s, |&(f, _)| f)
                .expect("segment");
            out.assignment[x].1 = new;
        }
        i = j;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn voxel(label: u32, confidence: f32) -> Voxel {
        Voxel {
            tsdf_m: 0.0,
            weight: 1.0,
            label,
            confidence,
        }
    }

    /// `check(start, frame labels, expected (label, confidence))`.
    fn check(start: (u32, f32), votes: &[u32], expected: (u32, f32)) {
        let mut v = voxel(start.0, start.1);
        for &l in votes {
            vote(&mut v, l, 3.0);
        }
        assert_eq!(
            (v.label, v.confidence),
            expected,
            "start {start:?} votes {votes:?}"
        );
    }

    #[test]
    fn confidence_rule() {
        check((0, 0.0), &[5], (5, 1.0));
        check((5, 1.0), &[5, 5], (5, 3.0));
        check((5, 3.0), &[5], (5, 3.0)); // capped
        check((5, 2.0), &[7], (5, 1.0));
        check((5, 2.0), &[7, 7], (7, 1.0)); // reaches 0: takes the new label
        check((5, 1.0), &[7, 5], (5, 1.0));
    }

    fn params() -> LabelParams {
        LabelParams {
            match_min_voxels: 5,
            new_segment_min_voxels: 10,
            merge_min_voxels: 10,
            merge_min_views: 2,
            merge_separation_weight: 1.0,
            split_adjacent: true,
            ..LabelParams::default()
        }
    }

    fn ov(frame: u16, map: u32, count: u32) -> Overlap {
        Overlap { frame, map, count }
    }

    #[test]
    fn matching_and_new_labels() {
        let mut l = Labeller::new();
        let mut next = 4;
        let mut m = Matching::default();
        // Segment 1 mostly label 2, segment 2 unlabelled and big, segment 3 tiny and new.
        let mut o = vec![ov(1, 2, 40), ov(1, 3, 10), ov(2, 3, 2)];
        l.match_frame(
            &params(),
            &mut o,
            &[(1, 60), (2, 50), (3, 4)],
            &[],
            &mut next,
            8,
            &mut m,
        );
        assert_eq!(m.label_of(1), 2);
        assert_eq!(m.label_of(2), 4, "weak overlap: a new label");
        assert_eq!(m.label_of(3), 0, "too small for a new label");
        assert_eq!(m.new_labels, 1);
        assert_eq!(next, 5);
        assert!(m.merges.is_empty());
    }

    /// One frame on a fresh labeller (next label 9).
    fn one_frame(p: &LabelParams, overlaps: &[Overlap], segments: &[(u16, u32)]) -> Matching {
        let (mut l, mut next, mut m) = (Labeller::new(), 9, Matching::default());
        let mut o = overlaps.to_vec();
        l.match_frame(p, &mut o, segments, &[], &mut next, 8, &mut m);
        m
    }

    #[test]
    fn a_glimpse_inside_the_neighbours_segment_does_not_hand_its_label_on() {
        // Frame 1 of an object entering the image had it inside the ground's segment: 30 of
        // its voxels carry the ground's label 2. Now it is a segment of its own (3, 120 band
        // voxels), while the ground's segment (1) holds label 2 on 900 voxels.
        let glimpse = [ov(1, 2, 900), ov(3, 2, 30)];
        let segments = [(1, 1500), (3, 120)];
        let m = one_frame(&params(), &glimpse, &segments);
        assert_eq!(m.label_of(1), 2, "the holder keeps its label");
        assert_eq!(m.label_of(3), 9, "30 of 120 voxels: a new object");
        let off = LabelParams {
            match_min_share: 0.0,
            ..params()
        };
        assert_eq!(
            one_frame(&off, &glimpse, &segments).label_of(3),
            2,
            "without the share, it inherits the ground's label"
        );
        // A part of an object cut in two by an occluder: it is not the label's holder, but
        // most of its voxels carry the label, so it keeps it.
        let m = one_frame(
            &params(),
            &[ov(1, 4, 300), ov(2, 4, 80)],
            &[(1, 320), (2, 100)],
        );
        assert_eq!((m.label_of(1), m.label_of(2)), (4, 4));
        // The holder itself needs no share (an object growing into view: most of its band
        // voxels are new).
        let m = one_frame(&params(), &[ov(1, 4, 40)], &[(1, 400)]);
        assert_eq!(m.label_of(1), 4);
    }

    #[test]
    fn labels_that_keep_coinciding_are_merged() {
        let mut l = Labeller::new();
        let mut next = 10;
        let mut m = Matching::default();
        let frame = |l: &mut Labeller, next: &mut u32, m: &mut Matching| {
            let mut o = vec![ov(1, 3, 50), ov(1, 7, 40), ov(2, 5, 30)];
            l.match_frame(&params(), &mut o, &[(1, 90), (2, 30)], &[], next, 8, m);
        };
        frame(&mut l, &mut next, &mut m);
        assert!(m.merges.is_empty());
        assert_eq!(l.evidence(3, 7), (1, 0));
        // Segment 1 matched label 3 but covers 7 too: it must not vote 7's voxels down.
        assert!(m.is_protected(7, 1));
        assert!(!m.is_protected(7, 2) && !m.is_protected(3, 1));
        // A frame that sees 3 and 7 in different segments takes the evidence back.
        let mut o = vec![ov(1, 3, 50), ov(2, 7, 40)];
        l.match_frame(
            &params(),
            &mut o,
            &[(1, 50), (2, 40)],
            &[],
            &mut next,
            8,
            &mut m,
        );
        assert_eq!(l.evidence(3, 7), (1, 1));
        frame(&mut l, &mut next, &mut m);
        frame(&mut l, &mut next, &mut m);
        assert_eq!(m.merges, vec![(7, 3)]);
        assert_eq!(m.label_of(1), 3);
        assert_eq!(m.label_of(2), 5);
        assert_eq!(l.evidence(3, 7), (0, 0));
    }

    #[test]
    fn touching_segments_of_one_label_split() {
        let mut l = Labeller::new();
        let mut next = 10;
        let mut m = Matching::default();
        // Label 4 is seen by segments 1 (most), 2 (touching 1) and 3 (apart: occluded);
        // segment 2 overlaps label 6 too.
        let mut o = vec![ov(1, 4, 200), ov(2, 4, 40), ov(2, 6, 20), ov(3, 4, 30)];
        l.match_frame(
            &params(),
            &mut o,
            &[(1, 220), (2, 70), (3, 30)],
            &[(1, 2)],
            &mut next,
            8,
            &mut m,
        );
        assert_eq!(m.label_of(1), 4);
        assert_eq!(m.label_of(2), 6, "next match");
        assert_eq!(m.label_of(3), 4, "apart: keeps the label");
        // Without another match: a new label.
        let mut o = vec![ov(1, 4, 200), ov(2, 4, 40)];
        l.match_frame(
            &params(),
            &mut o,
            &[(1, 220), (2, 70)],
            &[(1, 2)],
            &mut next,
            8,
            &mut m,
        );
        assert_eq!((m.label_of(1), m.label_of(2)), (4, 10));
        // Switched off: both keep it.
        let p = LabelParams {
            split_adjacent: false,
            ..params()
        };
        let mut o = vec![ov(1, 4, 200), ov(2, 4, 40)];
        l.match_frame(
            &p,
            &mut o,
            &[(1, 220), (2, 70)],
            &[(1, 2)],
            &mut next,
            8,
            &mut m,
        );
        assert_eq!((m.label_of(1), m.label_of(2)), (4, 4));
    }

    #[test]
    fn separations_outweigh_joins() {
        let mut l = Labeller::new();
        let mut next = 10;
        let mut m = Matching::default();
        let p = LabelParams {
            merge_separation_weight: 2.0,
            ..params()
        };
        let join = |l: &mut Labeller, next: &mut u32, m: &mut Matching| {
            let mut o = vec![ov(1, 3, 50), ov(1, 7, 40)];
            l.match_frame(&p, &mut o, &[(1, 90)], &[], next, 8, m);
        };
        let mut o = vec![ov(1, 3, 50), ov(2, 7, 40)];
        l.match_frame(
            &p,
            &mut o,
            &[(1, 50), (2, 40)],
            &[(1, 2)],
            &mut next,
            8,
            &mut m,
        );
        for _ in 0..3 {
            join(&mut l, &mut next, &mut m);
            assert!(m.merges.is_empty());
        }
        assert_eq!(l.evidence(3, 7), (3, 1));
        join(&mut l, &mut next, &mut m);
        assert_eq!(m.merges, vec![(7, 3)], "4 - 2 * 1 >= 2");
    }

    #[test]
    fn one_to_one_splits_a_label_claimed_twice() {
        let mut l = Labeller::new();
        let mut next = 10;
        let mut m = Matching::default();
        let p = LabelParams {
            one_to_one: true,
            ..params()
        };
        // Both segments overlap label 4 only; segment 2 overlaps it more and keeps it.
        let mut o = vec![ov(1, 4, 20), ov(2, 4, 60)];
        l.match_frame(&p, &mut o, &[(1, 30), (2, 70)], &[], &mut next, 8, &mut m);
        assert_eq!(m.label_of(2), 4);
        assert_eq!(m.label_of(1), 10, "split off with a new label");
        // Without one-to-one both keep it.
        let mut o = vec![ov(1, 4, 20), ov(2, 4, 60)];
        l.match_frame(
            &params(),
            &mut o,
            &[(1, 30), (2, 70)],
            &[],
            &mut next,
            8,
            &mut m,
        );
        assert_eq!((m.label_of(1), m.label_of(2)), (4, 4));
    }

    #[test]
    fn params_are_checked() {
        assert!(LabelParams::default().validate().is_ok());
        let bad = LabelParams {
            merge_min_coverage: 0.4,
            ..LabelParams::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "merge_min_coverage");
        let bad = LabelParams {
            match_min_share: 1.5,
            ..LabelParams::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "match_min_share");
    }
}
