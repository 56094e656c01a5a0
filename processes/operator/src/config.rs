//! `config/operator.toml`: typed, every key optional (defaults below), unknown keys are errors
//! that name the file, the key and its line ([`transport::config::parse_toml`]); the values
//! are checked after parsing ([`OperatorConfig::check`]) with the same kind of message.

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};

use serde::Deserialize;
use transport::ConfigError;

use crate::procedure::AoiLimits;

/// Environment variable that supplies (or overrides) `server.access_token`, so that a token
/// need not be written into a versioned file.
pub const ENV_ACCESS_TOKEN: &str = "RG_OPERATOR_TOKEN";

/// The whole file.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorConfig {
    /// `[server]`: HTTP/WebSocket server.
    pub server: ServerSection,
    /// `[robot]`: which robot and where it stands.
    pub robot: RobotSection,
    /// `[aoi]`: accepted areas of interest.
    pub aoi: AoiSection,
    /// `[exploration]`: view poses and next-best-view selection.
    pub exploration: ExplorationSection,
    /// `[execution]`: motion via the planner.
    pub execution: ExecutionSection,
    /// `[map]`: fusion's mesh service.
    pub map: MapSection,
    /// `[simulation]`: judging executed grasps against the simulator's ground truth.
    pub simulation: SimulationSection,
}

/// `[simulation]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulationSection {
    /// Camera ingest's config (relative to the working directory): when it exists and its
    /// source is the simulated camera, every executed grasp is judged against its scene's
    /// ground truth (`operator::truth`) and the verdict is reported in the status as
    /// `grasp_verdict`; otherwise (a real camera) there is no verdict.
    pub camera_config: PathBuf,
}

impl Default for SimulationSection {
    fn default() -> Self {
        Self {
            camera_config: PathBuf::from("config/camera_ingest.toml"),
        }
    }
}

/// `[server]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerSection {
    /// Address to listen on; loopback by default. Any other address requires
    /// `access_token` (or [`ENV_ACCESS_TOKEN`]).
    pub bind: IpAddr,
    /// TCP port (0: any free port, printed in the log).
    pub port: u16,
    /// Token every request must carry (`Authorization: Bearer <token>` or `?token=<token>`);
    /// empty: none (allowed on loopback only).
    pub access_token: String,
    /// Folder with the built browser UI (`processes/operator/ui/build.sh`), relative to the
    /// working directory.
    pub ui_dir: PathBuf,
    /// State pushes per second to each WebSocket client.
    pub state_hz: f64,
    /// Depth images per second to each WebSocket client.
    pub depth_hz: f64,
    /// Depth images are sent at most this wide (downsampled by an integer factor), pixels.
    pub depth_max_width: u32,
    /// WebSocket clients served at once.
    pub max_clients: usize,
    /// How long an HTTP command waits for the procedure's answer, ms.
    pub command_timeout_ms: u64,
}

impl Default for ServerSection {
    fn default() -> Self {
        Self {
            bind: IpAddr::V4(Ipv4Addr::LOCALHOST),
            port: 8088,
            access_token: String::new(),
            ui_dir: PathBuf::from("processes/operator/ui/dist"),
            state_hz: 10.0,
            depth_hz: 5.0,
            depth_max_width: 320,
            max_clients: 8,
            command_timeout_ms: 2000,
        }
    }
}

impl ServerSection {
    /// The socket address to bind.
    pub fn addr(&self) -> SocketAddr {
        SocketAddr::new(self.bind, self.port)
    }
}

/// `[robot]`.
pub type RobotSection = robot_model::config::RobotPlacement;

/// `[aoi]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AoiSection {
    /// Radius the UI proposes, m.
    pub default_radius_m: f64,
    /// Smallest accepted radius, m.
    pub min_radius_m: f64,
    /// Largest accepted radius, m.
    pub max_radius_m: f64,
    /// Largest distance of the centre from the world origin, m.
    pub max_distance_m: f64,
}

impl Default for AoiSection {
    fn default() -> Self {
        let l = AoiLimits::default();
        Self {
            default_radius_m: 0.15,
            min_radius_m: l.min_radius_m,
            max_radius_m: l.max_radius_m,
            max_distance_m: l.max_distance_m,
        }
    }
}

impl AoiSection {
    /// The procedure's limits.
    pub fn limits(&self) -> AoiLimits {
        AoiLimits {
            min_radius_m: self.min_radius_m,
            max_radius_m: self.max_radius_m,
            max_distance_m: self.max_distance_m,
        }
    }
}

/// `[exploration] order`: how the view poses are drawn and in which order they are visited.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ExplorationOrder {
    /// Directions on a Fibonacci spiral over the cap, visited best expected information gain
    /// first ([`crate::nbv::next_best_view`]).
    #[default]
    Nbv,
    /// The paper's method: directions drawn uniformly at random on the cap (seeded by
    /// `seed`), visited in the order drawn.
    Random,
}

impl ExplorationOrder {
    /// The config spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Nbv => "nbv",
            Self::Random => "random",
        }
    }
}

/// `[exploration]`: see [`crate::views`] and [`crate::nbv`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExplorationSection {
    /// View poses sampled on the spherical cap (the feasible ones are used).
    pub views: usize,
    /// `"nbv"`: spiral directions, best expected gain first; `"random"`: directions drawn
    /// uniformly on the cap, visited as drawn (the paper's method).
    pub order: ExplorationOrder,
    /// Seed of the random directions of `order = "random"` (the same seed draws the same
    /// directions for every area).
    pub seed: u64,
    /// Exploration does not stop on the gain rule (`min_gain_fraction`) before this many
    /// views were reached; it still ends when every view was tried.
    pub min_views: usize,
    /// Camera distance from the area's centre, m.
    pub distance_m: f64,
    /// Half opening angle of the cap around `cap_axis`, degrees.
    pub cap_half_angle_deg: f64,
    /// Axis of the cap (world frame, need not be unit): the camera looks along its opposite.
    pub cap_axis: [f64; 3],
    /// Rotations about the optical axis tried per view for IK.
    pub roll_steps: usize,
    /// IK restarts per view and roll.
    pub ik_max_restarts: usize,
    /// Every link must stay this far outside the area's sphere, m.
    pub link_clearance_m: f64,
    /// Edge of the exploration grid's voxels, m.
    pub grid_voxel_m: f64,
    /// Rays cast per view for the information gain, columns and rows.
    pub gain_rays: [usize; 2],
    /// Field of view of the depth camera for the gain, horizontal and vertical, degrees.
    pub fov_deg: [f64; 2],
    /// Depth beyond which measurements and gain rays are ignored, m.
    pub max_range_m: f64,
    /// Exploration ends (after `min_views` views) when the best remaining view would observe
    /// fewer unknown voxels than this share of the area's voxels; with either order.
    pub min_gain_fraction: f64,
    /// Every n-th depth pixel in each direction updates the exploration grid.
    pub depth_stride: usize,
    /// Time at a reached view before the next is chosen (frames integrate), ms.
    pub settle_ms: u64,
}

impl Default for ExplorationSection {
    fn default() -> Self {
        Self {
            views: 10,
            order: ExplorationOrder::Nbv,
            seed: 1,
            min_views: 5,
            distance_m: 0.45,
            cap_half_angle_deg: 55.0,
            cap_axis: [0.0, 0.0, 1.0],
            roll_steps: 4,
            ik_max_restarts: 20,
            link_clearance_m: 0.02,
            grid_voxel_m: 0.02,
            gain_rays: [24, 18],
            fov_deg: [87.0, 58.0],
            max_range_m: 2.0,
            min_gain_fraction: 0.01,
            depth_stride: 8,
            settle_ms: 400,
        }
    }
}

/// `[execution]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExecutionSection {
    /// How long a planning request may take, ms.
    pub plan_timeout_ms: u64,
    /// A motion counts as failed when the arm has not reached the goal this long after the
    /// trajectory's planned duration, ms.
    pub motion_margin_ms: u64,
    /// Largest joint error at which a goal counts as reached, rad.
    pub goal_tolerance_rad: f64,
    /// When the planner refuses a grasp (no collision-free approach, unreachable), the next
    /// ranked candidate is planned, up to this many candidates in all (1: no fallback).
    pub max_plan_attempts: u32,
    /// Selected, waiting for grasp candidates: after this long the procedure fails with
    /// a message (grasp detection restarted or is stuck), ms.
    pub candidates_timeout_ms: u64,
    /// The pipeline process that drives the arm: while it reports `faulted`, a running
    /// exploration or execution fails at once with its reason.
    pub arm_process: String,
}

impl Default for ExecutionSection {
    fn default() -> Self {
        Self {
            plan_timeout_ms: 10_000,
            motion_margin_ms: 5000,
            goal_tolerance_rad: 0.02,
            max_plan_attempts: 10,
            candidates_timeout_ms: 20_000,
            arm_process: "arm_driver".into(),
        }
    }
}

/// `[map]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapSection {
    /// How long a mesh request to fusion may take, ms.
    pub mesh_timeout_ms: u64,
    /// Meshes with more triangles are cut for the browser.
    pub max_triangles: usize,
}

impl Default for MapSection {
    fn default() -> Self {
        Self {
            mesh_timeout_ms: 3000,
            max_triangles: 400_000,
        }
    }
}

impl OperatorConfig {
    /// Parses and checks `text`; `path` is named in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let config: Self = transport::config::parse_toml(text, path)?;
        config.check(path)?;
        Ok(config)
    }

    /// Reads, parses and checks `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Takes the access token from [`ENV_ACCESS_TOKEN`] when set (and non-empty), then
    /// re-checks the token rule.
    pub fn apply_env_token(
        &mut self,
        value: Option<String>,
        path: &Path,
    ) -> Result<(), ConfigError> {
        if let Some(t) = value.filter(|t| !t.is_empty()) {
            self.server.access_token = t;
        }
        self.check(path)
    }

    /// Value checks the schema cannot express.
    pub fn check(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |key: &str, message: String| {
            Err(ConfigError::Invalid {
                path: path.to_path_buf(),
                key: key.into(),
                message,
            })
        };
        let s = &self.server;
        if !s.bind.is_loopback() && s.access_token.is_empty() {
            return bad(
                "server.access_token",
                format!(
                    "bind address {} is not loopback: set an access token (or {ENV_ACCESS_TOKEN})",
                    s.bind
                ),
            );
        }
        if !s.access_token.is_empty() && s.access_token.len() < 16 {
            return bad(
                "server.access_token",
                format!(
                    "expected at least 16 characters, found {}",
                    s.access_token.len()
                ),
            );
        }
        if s.access_token.chars().any(|c| !c.is_ascii_graphic()) {
            return bad(
                "server.access_token",
                "expected printable ASCII without spaces".into(),
            );
        }
        for (key, v) in [
            ("server.state_hz", s.state_hz),
            ("server.depth_hz", s.depth_hz),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 60.0) {
                return bad(key, format!("expected a rate in (0, 60] Hz, found {v}"));
            }
        }
        if s.depth_max_width < 16 {
            return bad(
                "server.depth_max_width",
                format!("expected at least 16 pixels, found {}", s.depth_max_width),
            );
        }
        if s.max_clients == 0 {
            return bad("server.max_clients", "expected at least 1".into());
        }
        let a = &self.aoi;
        if !(a.min_radius_m > 0.0 && a.min_radius_m <= a.max_radius_m) {
            return bad(
                "aoi.min_radius_m",
                format!(
                    "expected 0 < min_radius_m <= max_radius_m, found {} and {}",
                    a.min_radius_m, a.max_radius_m
                ),
            );
        }
        if !(a.default_radius_m >= a.min_radius_m && a.default_radius_m <= a.max_radius_m) {
            return bad(
                "aoi.default_radius_m",
                format!(
                    "expected a radius within [{}, {}], found {}",
                    a.min_radius_m, a.max_radius_m, a.default_radius_m
                ),
            );
        }
        if !(a.max_distance_m.is_finite() && a.max_distance_m > 0.0) {
            return bad(
                "aoi.max_distance_m",
                format!("expected > 0, found {}", a.max_distance_m),
            );
        }
        let e = &self.exploration;
        if e.views == 0 || e.views > 64 {
            return bad(
                "exploration.views",
                format!("expected 1..=64, found {}", e.views),
            );
        }
        if e.min_views > e.views {
            return bad(
                "exploration.min_views",
                format!(
                    "expected at most exploration.views = {}, found {}",
                    e.views, e.min_views
                ),
            );
        }
        if !(e.distance_m.is_finite() && e.distance_m > 0.0) {
            return bad(
                "exploration.distance_m",
                format!("expected > 0 m, found {}", e.distance_m),
            );
        }
        if !(e.cap_half_angle_deg >= 0.0 && e.cap_half_angle_deg < 90.0) {
            return bad(
                "exploration.cap_half_angle_deg",
                format!("expected [0, 90) degrees, found {}", e.cap_half_angle_deg),
            );
        }
        let axis_norm = e.cap_axis.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(axis_norm.is_finite() && axis_norm > 1e-9) {
            return bad("exploration.cap_axis", "expected a non-zero vector".into());
        }
        if e.roll_steps == 0 {
            return bad("exploration.roll_steps", "expected at least 1".into());
        }
        if !(e.grid_voxel_m.is_finite() && e.grid_voxel_m >= 0.002) {
            return bad(
                "exploration.grid_voxel_m",
                format!("expected at least 0.002 m, found {}", e.grid_voxel_m),
            );
        }
        if e.gain_rays.contains(&0) {
            return bad("exploration.gain_rays", "expected two counts >= 1".into());
        }
        if e.fov_deg.iter().any(|f| !(*f > 0.0 && *f < 180.0)) {
            return bad(
                "exploration.fov_deg",
                format!("expected angles in (0, 180) degrees, found {:?}", e.fov_deg),
            );
        }
        if !(e.max_range_m.is_finite() && e.max_range_m > 0.0) {
            return bad(
                "exploration.max_range_m",
                format!("expected > 0, found {}", e.max_range_m),
            );
        }
        if !(0.0..=1.0).contains(&e.min_gain_fraction) {
            return bad(
                "exploration.min_gain_fraction",
                format!("expected [0, 1], found {}", e.min_gain_fraction),
            );
        }
        if e.depth_stride == 0 {
            return bad("exploration.depth_stride", "expected at least 1".into());
        }
        if self.execution.goal_tolerance_rad.is_nan() || self.execution.goal_tolerance_rad <= 0.0 {
            return bad(
                "execution.goal_tolerance_rad",
                format!("expected > 0, found {}", self.execution.goal_tolerance_rad),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<OperatorConfig, ConfigError> {
        OperatorConfig::parse(text, Path::new("operator.toml"))
    }

    #[test]
    fn empty_file_gives_the_defaults() {
        let c = parse("").unwrap();
        assert_eq!(c.server, ServerSection::default());
        assert!(c.server.bind.is_loopback());
        assert_eq!(c.exploration.views, 10);
    }

    #[test]
    fn shipped_config_parses_and_matches_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/operator.toml");
        let c = OperatorConfig::load(&path).unwrap();
        assert_eq!(c.server, ServerSection::default());
        assert_eq!(c.robot, RobotSection::default());
        assert_eq!(c.aoi, AoiSection::default());
        assert_eq!(c.exploration, ExplorationSection::default());
        assert_eq!(c.execution, ExecutionSection::default());
        assert_eq!(c.map, MapSection::default());
    }

    #[test]
    fn unknown_key_names_file_key_and_line() {
        let e = parse("[server]\nport = 80\nprot = 3\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("operator.toml"), "{e}");
        assert!(e.contains("server.prot") || e.contains("prot"), "{e}");
        assert!(e.contains("line 3"), "{e}");
    }

    #[test]
    fn wrong_type_names_the_key() {
        let e = parse("[exploration]\nviews = \"many\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("exploration.views"), "{e}");
    }

    #[test]
    fn exploration_order_seed_and_min_views() {
        let c = parse("").unwrap();
        assert_eq!(c.exploration.order, ExplorationOrder::Nbv);
        assert_eq!(c.exploration.min_views, 5);
        let c = parse("[exploration]\norder = \"random\"\nseed = 7\nmin_views = 0\n").unwrap();
        assert_eq!(c.exploration.order, ExplorationOrder::Random);
        assert_eq!(c.exploration.seed, 7);
        assert_eq!(c.exploration.min_views, 0);
        assert_eq!(c.exploration.order.as_str(), "random");
        // A misspelt order names the file, the key, the line and what is expected.
        let e = parse("[exploration]\nviews = 8\norder = \"best\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("operator.toml"), "{e}");
        assert!(e.contains("exploration.order"), "{e}");
        assert!(e.contains("line 3"), "{e}");
        assert!(e.contains("nbv") && e.contains("random"), "{e}");
        let e = parse("[exploration]\nmin_views = 11\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("exploration.min_views") && e.contains("at most exploration.views = 10"),
            "{e}"
        );
        let e = parse("[exploration]\nseed = -1\n").unwrap_err().to_string();
        assert!(e.contains("exploration.seed"), "{e}");
    }

    #[test]
    fn non_loopback_needs_a_token() {
        let e = parse("[server]\nbind = \"0.0.0.0\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("server.access_token") && e.contains("not loopback"),
            "{e}"
        );
        let e = parse("[server]\nbind = \"0.0.0.0\"\naccess_token = \"short\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("at least 16"), "{e}");
        let c =
            parse("[server]\nbind = \"0.0.0.0\"\naccess_token = \"0123456789abcdef\"\n").unwrap();
        assert_eq!(c.server.access_token, "0123456789abcdef");
        // The environment variable supplies it too.
        let mut c = OperatorConfig::default();
        c.server.bind = "192.0.2.1".parse().unwrap();
        assert!(c.check(Path::new("x")).is_err());
        c.apply_env_token(Some("fedcba9876543210".into()), Path::new("x"))
            .unwrap();
        assert_eq!(c.server.access_token, "fedcba9876543210");
    }

    #[test]
    fn value_checks_name_the_key() {
        for (text, key) in [
            ("[aoi]\nmin_radius_m = 0.6\n", "aoi.min_radius_m"),
            ("[aoi]\ndefault_radius_m = 0.01\n", "aoi.default_radius_m"),
            ("[exploration]\nviews = 0\n", "exploration.views"),
            (
                "[exploration]\ncap_half_angle_deg = 95.0\n",
                "exploration.cap_half_angle_deg",
            ),
            (
                "[exploration]\ncap_axis = [0.0, 0.0, 0.0]\n",
                "exploration.cap_axis",
            ),
            (
                "[exploration]\nfov_deg = [0.0, 50.0]\n",
                "exploration.fov_deg",
            ),
            (
                "[exploration]\nviews = 4\nmin_views = 5\n",
                "exploration.min_views",
            ),
            ("[server]\nstate_hz = 0.0\n", "server.state_hz"),
            (
                "[execution]\ngoal_tolerance_rad = -1.0\n",
                "execution.goal_tolerance_rad",
            ),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
    }
}
