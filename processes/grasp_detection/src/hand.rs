//! Hand geometry and detection parameters.

use serde::Deserialize;

/// Geometry of a parallel two-finger hand (GPD's parameterisation), metres.
///
/// Hand frame: the hand moves along `approach` to grasp, the fingers close along `closing`,
/// `hand_axis = approach × closing` is the direction of the hand's height. The fingers are
/// boxes `finger_width` (along closing) × `hand_depth` (along approach) × `hand_height`
/// (along the hand axis), their inner faces `outer_diameter - 2 finger_width` apart when open;
/// the hand base (palm) is behind the fingers.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct HandGeometry {
    /// Finger thickness along the closing direction.
    pub finger_width: f64,
    /// Outer width of the open hand (maximum aperture + 2 finger widths).
    pub outer_diameter: f64,
    /// Finger length, from the palm to the fingertips.
    pub hand_depth: f64,
    /// Finger height along the hand axis.
    pub hand_height: f64,
    /// Minimum depth of the object between the fingers.
    pub init_bite: f64,
    /// Depth of the hand body behind the fingers (along approach), checked like the fingers.
    pub palm_depth: f64,
    /// Width of the hand body along the closing direction.
    pub palm_width: f64,
    /// Height of the hand body along the hand axis.
    pub palm_height: f64,
}

impl Default for HandGeometry {
    /// The project's default gripper (`config/robots/rescue_arm.urdf`), the same numbers as
    /// GPD's default hand.
    fn default() -> Self {
        Self {
            finger_width: 0.01,
            outer_diameter: 0.12,
            hand_depth: 0.06,
            hand_height: 0.02,
            init_bite: 0.01,
            // The hand body: `gripper_base_link`'s collision box in the URDF.
            palm_depth: 0.05,
            palm_width: 0.15,
            palm_height: 0.05,
        }
    }
}

impl HandGeometry {
    /// Maximum aperture between the finger inner faces.
    pub fn max_aperture(&self) -> f64 {
        self.outer_diameter - 2.0 * self.finger_width
    }

    /// Distance between the inner finger faces while the hand approaches a grasp `width`
    /// wide: `width + 2 · preshape_margin` as the motion planner opens a pre-shaped gripper
    /// (its `open_margin_m` = 2 · the detector's `preshape_margin`), at most the aperture; a
    /// margin of 0 means the hand opens fully (GPD).
    pub fn approach_opening(&self, width: f64, preshape_margin: f64) -> f64 {
        if preshape_margin > 0.0 {
            (width + 2.0 * preshape_margin).min(self.max_aperture())
        } else {
            self.max_aperture()
        }
    }

    /// Checks the numbers make a hand.
    pub fn validate(&self) -> Result<(), String> {
        let all = [
            self.finger_width,
            self.outer_diameter,
            self.hand_depth,
            self.hand_height,
            self.init_bite,
        ];
        if all.iter().any(|v| !v.is_finite() || *v <= 0.0) {
            return Err(format!("every hand dimension must be positive: {self:?}"));
        }
        if self.max_aperture() <= 0.0 {
            return Err(format!(
                "outer_diameter {} leaves no aperture for two fingers of {}",
                self.outer_diameter, self.finger_width
            ));
        }
        if self.palm_width < self.outer_diameter || self.palm_height < self.hand_height {
            return Err(format!(
                "the palm ({} x {}) must be at least as wide and high as the fingers ({} x {})",
                self.palm_width, self.palm_height, self.outer_diameter, self.hand_height
            ));
        }
        if self.init_bite >= self.hand_depth {
            return Err(format!(
                "init_bite {} must be below hand_depth {}",
                self.init_bite, self.hand_depth
            ));
        }
        Ok(())
    }
}

/// Parameters of candidate generation (GPD's names where they exist).
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectParams {
    /// Voxel edge of the downsampled cloud, m.
    pub voxel_size: f64,
    /// Neighbourhood radius for normals and local frames, m.
    pub nn_radius: f64,
    /// Number of sample points on the segment.
    pub num_samples: usize,
    /// Hand orientations per sample (rotations about the curvature axis, -90°..90°).
    pub num_orientations: usize,
    /// Finger placements along the closing axis per orientation.
    pub num_finger_placements: usize,
    /// Half-angle of the friction cone, degrees.
    pub friction_cone_deg: f64,
    /// Points per contact region that must lie inside the friction cone.
    pub min_viable: usize,
    /// Thickness of a contact region along the closing axis, m.
    pub contact_band: f64,
    /// The contact point of each side must lie this far inside the friction cone, degrees.
    pub contact_cone_margin_deg: f64,
    /// Where each flat finger first touches: the contact region's points within this of
    /// its extreme along the closing axis, m. The finger's push must lie in the friction
    /// cones (less the margin) about their normals (`contact::in_friction_hull`): a face
    /// beside a rounding rests on the rounding, one on a concave wall on its two edges.
    pub touch_depth: f64,
    /// When a sample's best hand rests on a concave wall (a ring's hole, a pipe's bore) off
    /// its centre, move the sample sideways onto the wall's vertex and search it again: a
    /// flat face holds there on its two edges, and keeps holding a millimetre or two off.
    pub recentre_concave: bool,
    /// Smallest object width between the contacts, m.
    pub min_aperture: f64,
    /// Clearance kept between the hand and scene points, m. At least half the voxel diagonal
    /// (0.0026 m for 3 mm voxels), so that no raw point of a downsampled voxel touches the hand.
    pub clearance: f64,
    /// A scene point within this distance of a segment point counts as the object's own,
    /// not another object's, m: a fused map's labels are imperfect, and points of the
    /// object's surface that carry a neighbour's label would otherwise stop every hand
    /// before the object.
    pub own_radius: f64,
    /// Pre-shaped opening: the fingers open only this far beyond the object on each side
    /// (the motion planner opens the gripper to the grasp width plus its `open_margin_m`,
    /// so this must be at least half of that), m; the finger lanes are checked there, not at
    /// the hand's full aperture. 0: GPD's hand, always fully open.
    pub preshape_margin: f64,
    /// Seed of the sampler.
    pub seed: u64,
}

impl Default for DetectParams {
    fn default() -> Self {
        Self {
            voxel_size: 0.003,
            nn_radius: 0.01,
            num_samples: 500,
            num_orientations: 8,
            num_finger_placements: 10,
            friction_cone_deg: 20.0,
            min_viable: 6,
            contact_band: 0.004,
            contact_cone_margin_deg: 3.0,
            touch_depth: 0.0015,
            recentre_concave: true,
            min_aperture: 0.002,
            clearance: 0.004,
            own_radius: 0.006,
            preshape_margin: 0.0,
            seed: 1,
        }
    }
}

impl DetectParams {
    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.voxel_size > 0.0
            && self.nn_radius > 0.0
            && self.contact_band > 0.0
            && self.touch_depth >= 0.0
            && self.clearance >= 0.0
            && self.own_radius >= 0.0
            && self.preshape_margin >= 0.0)
        {
            return Err(
                "voxel_size, nn_radius and contact_band must be positive, clearance, \
                 own_radius, preshape_margin and touch_depth non-negative"
                    .into(),
            );
        }
        if self.num_samples == 0 || self.num_orientations == 0 || self.num_finger_placements == 0 {
            return Err(
                "num_samples, num_orientations and num_finger_placements must be at least 1".into(),
            );
        }
        if !(0.0..90.0).contains(&self.friction_cone_deg) {
            return Err(format!(
                "friction_cone_deg {} must be in [0, 90)",
                self.friction_cone_deg
            ));
        }
        Ok(())
    }
}
