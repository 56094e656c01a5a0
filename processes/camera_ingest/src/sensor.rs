//! The simulated depth camera: rasteriser + noise model, writing into caller buffers.

use nalgebra::Isometry3;

use crate::camera::CameraModel;
use crate::noise::{self, NoiseConfig, NoiseScratch, NoiseStats, SensorConfig};
use crate::render::{Rasterizer, RenderScene, RenderStats};
use crate::scene::Scene;

/// A simulated camera could not be set up or could not capture.
#[derive(Debug, thiserror::Error)]
pub enum SimCameraError {
    /// The camera model is not usable.
    #[error("invalid camera model: {0}")]
    Camera(String),
    /// A noise parameter is out of range (`key` below `[noise]`).
    #[error("invalid noise parameter `{key}`: {message}")]
    Noise {
        /// The key, e.g. `dropout.dark`.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The sensor range or scale is not usable.
    #[error("invalid sensor range: {0}")]
    Sensor(String),
    /// The scene has more primitives than the renderer can label.
    #[error("the scene has {0} primitives, more than the renderer's {max}", max = crate::render::MAX_PRIMITIVES)]
    TooManyPrimitives(usize),
    /// An output buffer does not have `width * height` entries.
    #[error("{what} buffer has {got} entries, expected width * height = {expected}")]
    BufferSize {
        /// Which buffer.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The camera's pixel count.
        expected: usize,
    },
}

/// What one capture did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CaptureStats {
    /// Rasteriser counts.
    pub render: RenderStats,
    /// Noise model counts.
    pub noise: NoiseStats,
    /// Pixels with a depth measurement in the output.
    pub valid_pixels: usize,
}

/// A simulated D435-class depth camera looking at a scene.
///
/// ```
/// use camera_ingest::{CameraModel, NoiseConfig, Scene, SensorConfig, SimCamera, look_at};
/// use nalgebra::{Point3, Vector3};
///
/// let scene = Scene::from_toml_str(
///     "[[objects]]\nname = \"floor\"\nshape = \"plane\"\nextent_m = [4, 4]\n",
///     "inline.toml".as_ref(),
/// )?;
/// let camera = CameraModel::D435_SIM_640X480;
/// let mut sim = SimCamera::new(&scene, camera, NoiseConfig::disabled(), SensorConfig::default())?;
/// let pose = look_at(&Point3::new(0.0, 0.0, 1.0), &Point3::origin(), &Vector3::x()).unwrap();
/// let mut depth = vec![0u16; camera.pixel_count()];
/// let mut labels = vec![0u16; camera.pixel_count()];
/// sim.capture(&pose, 0, &mut depth, &mut labels)?;
/// assert!(depth.iter().all(|&d| d == 1000)); // the floor, 1 m below, in millimetres
/// assert!(labels.iter().all(|&l| l == 1));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone)]
pub struct SimCamera {
    scene: RenderScene,
    rasterizer: Rasterizer,
    noise: NoiseConfig,
    sensor: SensorConfig,
    scratch: NoiseScratch,
}

impl SimCamera {
    /// Tessellates `scene` and checks the parameters.
    pub fn new(
        scene: &Scene,
        camera: CameraModel,
        noise: NoiseConfig,
        sensor: SensorConfig,
    ) -> Result<Self, SimCameraError> {
        camera.validate().map_err(SimCameraError::Camera)?;
        noise
            .validate()
            .map_err(|(key, message)| SimCameraError::Noise { key, message })?;
        let s = &sensor;
        if !(s.depth_scale_m.is_finite() && s.depth_scale_m > 0.0) {
            return Err(SimCameraError::Sensor(format!(
                "depth_scale_m must be positive, found {}",
                s.depth_scale_m
            )));
        }
        if !(s.min_depth_m.is_finite()
            && s.max_depth_m.is_finite()
            && 0.0 <= s.min_depth_m
            && s.min_depth_m < s.max_depth_m)
        {
            return Err(SimCameraError::Sensor(format!(
                "expected 0 <= min_depth_m < max_depth_m, found {} and {}",
                s.min_depth_m, s.max_depth_m
            )));
        }
        if s.max_depth_m / s.depth_scale_m > f64::from(u16::MAX) {
            return Err(SimCameraError::Sensor(format!(
                "max_depth_m {} does not fit 16 bits at depth_scale_m {}",
                s.max_depth_m, s.depth_scale_m
            )));
        }
        if scene.primitives.len() > crate::render::MAX_PRIMITIVES {
            return Err(SimCameraError::TooManyPrimitives(scene.primitives.len()));
        }
        Ok(Self {
            scene: RenderScene::new(scene),
            rasterizer: Rasterizer::new(camera),
            noise,
            sensor,
            scratch: NoiseScratch::default(),
        })
    }

    /// The camera model.
    pub fn camera(&self) -> &CameraModel {
        self.rasterizer.camera()
    }

    /// The noise parameters.
    pub fn noise(&self) -> &NoiseConfig {
        &self.noise
    }

    /// The sensor's range and scale.
    pub fn sensor(&self) -> &SensorConfig {
        &self.sensor
    }

    /// The tessellated scene.
    pub fn render_scene(&self) -> &RenderScene {
        &self.scene
    }

    /// The exact geometry of the last capture (inverse depth, primitive per pixel).
    pub fn geometry(&self) -> &crate::render::GeometryBuffers {
        self.rasterizer.buffers()
    }

    /// Renders the view from `world_from_camera` (optical frame) and writes the sensor's
    /// depth image (units of `depth_scale_m`, 0 = no measurement) into `depth` and the
    /// ground-truth instance labels (0 = nothing) into `labels`, both row-major with
    /// `width * height` entries. `frame_index` selects the noise stream.
    ///
    /// Labels are geometric truth: the instance seen at each pixel, whether or not the
    /// sensor measured a depth there.
    pub fn capture(
        &mut self,
        world_from_camera: &Isometry3<f64>,
        frame_index: u64,
        depth: &mut [u16],
        labels: &mut [u16],
    ) -> Result<CaptureStats, SimCameraError> {
        let expected = self.camera().pixel_count();
        for (what, got) in [("depth", depth.len()), ("labels", labels.len())] {
            if got != expected {
                return Err(SimCameraError::BufferSize {
                    what,
                    got,
                    expected,
                });
            }
        }
        let render = self.rasterizer.render(&self.scene, world_from_camera);
        let cam = *self.rasterizer.camera();
        let g = self.rasterizer.buffers();
        let noise = noise::apply(
            &self.noise,
            &self.sensor,
            cam.fx,
            g.width,
            g.height,
            &g.inv_depth,
            &g.primitive,
            self.scene.surfaces(),
            frame_index,
            &mut self.scratch,
            depth,
        );
        let table = self.scene.labels();
        for (l, &p) in labels.iter_mut().zip(&g.primitive) {
            *l = table[p as usize];
        }
        let valid_pixels = depth.iter().filter(|&&d| d != 0).count();
        Ok(CaptureStats {
            render,
            noise,
            valid_pixels,
        })
    }
}

/// Sets `labels` to 0 wherever `depth` has no measurement (for consumers that want truth
/// labels only where the sensor saw something). Both are row-major with the same size.
pub fn mask_labels_by_depth(labels: &mut [u16], depth: &[u16]) {
    for (l, &d) in labels.iter_mut().zip(depth) {
        if d == 0 {
            *l = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn masking_clears_labels_without_depth() {
        let mut labels = [1, 2, 3, 4];
        super::mask_labels_by_depth(&mut labels, &[500, 0, 700, 0]);
        assert_eq!(labels, [1, 0, 3, 0]);
    }
}
