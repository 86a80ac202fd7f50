//! [`SimCamera`]: the twin's camera behind the hal [`Camera`] trait.
//!
//! It exposes a frame every `1 / fps` seconds of simulated time (exposure stamps are exact
//! multiples of the period, so traces are reproducible), from the pose last given with
//! [`SimCamera::set_tip_pose`], and keeps that frame's ground-truth ray depth for the runner.

use endotwin_hal::{Camera, CameraFrame, DeviceError, ErrorKind, Stamp};
use nalgebra::Isometry3;

use super::error::RenderError;
use super::renderer::Renderer;
use crate::rng::SimRng;

/// The name the camera's errors carry.
pub const CAMERA_DEVICE: &str = "twin camera (wgpu renderer)";

impl DeviceError for RenderError {
    fn kind(&self) -> ErrorKind {
        match self {
            RenderError::NoAdapter { .. }
            | RenderError::BadAdapterChoice { .. }
            | RenderError::BadCamera { .. }
            | RenderError::BadLights { .. } => ErrorKind::Configuration,
            RenderError::BadMesh { .. } | RenderError::BadPose(_) => ErrorKind::InvalidData,
            RenderError::Device { .. } => ErrorKind::Hardware,
            RenderError::Io { .. } => ErrorKind::Other,
        }
    }
    fn device(&self) -> &str {
        CAMERA_DEVICE
    }
}

/// The simulated endoscope camera at the tip.
#[derive(Debug)]
pub struct SimCamera {
    renderer: Renderer,
    rng: SimRng,
    period_ns: u64,
    next_ns: u64,
    seq: u64,
    tip_from_camera: Isometry3<f64>,
    world_from_camera: Option<Isometry3<f64>>,
    last_depth_m: Option<(Stamp, Vec<f32>)>,
}

impl SimCamera {
    /// A camera rendering with `renderer` at `fps` frames per second, its sensor noise drawn
    /// from `noise_rng` (give it the scenario's `camera.noise` stream). `tip_from_camera` places
    /// the camera in the tip link's frame (identity: the link's axes are the camera's OpenCV
    /// axes, z forward).
    pub fn new(
        renderer: Renderer,
        fps: f64,
        noise_rng: SimRng,
        tip_from_camera: Isometry3<f64>,
    ) -> Result<Self, RenderError> {
        if !(fps.is_finite() && fps > 0.0 && fps <= 10_000.0) {
            return Err(RenderError::BadCamera {
                field: "camera.fps",
                reason: format!("{fps} is not in (0, 10000] frames per second"),
            });
        }
        Ok(Self {
            renderer,
            rng: noise_rng,
            period_ns: Stamp::ns_from_seconds(1.0 / fps).max(1),
            next_ns: 0,
            seq: 0,
            tip_from_camera,
            world_from_camera: None,
            last_depth_m: None,
        })
    }

    /// Sets the tip link's pose (world from tip) for the next exposures.
    pub fn set_tip_pose(&mut self, world_from_tip: &Isometry3<f64>) {
        self.world_from_camera = Some(world_from_tip * self.tip_from_camera);
    }

    /// The camera's pose (world from camera), once a tip pose was set.
    pub fn world_from_camera(&self) -> Option<Isometry3<f64>> {
        self.world_from_camera
    }

    /// Ground truth of the last frame grabbed: its stamp and ray depth (metres, NaN = no surface).
    pub fn last_depth_m(&self) -> Option<(Stamp, &[f32])> {
        self.last_depth_m.as_ref().map(|(s, d)| (*s, d.as_slice()))
    }

    /// The renderer (for its intrinsics and adapter).
    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }
}

impl Camera for SimCamera {
    type Error = RenderError;

    /// Returns a frame when an exposure time (a multiple of the period) has been reached since
    /// the last one, stamped with that exposure time; `None` otherwise or before any pose is set.
    /// When several periods passed, only the newest exposure is rendered.
    fn grab(&mut self, now: Stamp) -> Result<Option<CameraFrame>, RenderError> {
        let Some(pose) = self.world_from_camera else {
            return Ok(None);
        };
        if now.t_ns < self.next_ns {
            return Ok(None);
        }
        let exposure = now.t_ns - (now.t_ns - self.next_ns) % self.period_ns;
        let stamp = Stamp::new(exposure, self.seq);
        let f = self.renderer.render(&pose, stamp, &mut self.rng)?;
        self.seq += 1;
        self.next_ns = exposure + self.period_ns;
        self.last_depth_m = Some((stamp, f.depth_m));
        Ok(Some(f.frame))
    }
}
