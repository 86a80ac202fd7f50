//! The assembled twin: phantom, rod body, FBG fibre and camera, advanced on one integer
//! nanosecond clock and exposed through the `endotwin-hal` device traits.

use std::path::Path;

use endotwin_hal::{
    Camera, CameraFrame, DeviceError, ErrorKind, FbgCalibration, FbgInterrogator, FbgSample,
    MotorCommand, MotorFaults, MotorLimits, MotorState, Motors, Stamp,
};
use thiserror::Error;

use crate::body::ScopeBody;
use crate::config::{
    CameraConfig, EndoscopeConfig, FibreConfig, LightConfig, PhantomConfig, PhysicsConfig,
    TendonConfig, TissueConfig, WheelConfig,
};
use crate::fibre::FibreModel;
use crate::phantom::Phantom;
use crate::render::Renderer;
use crate::rng::SimRng;
use crate::truth::ScopeTruth;

/// Samples the twin's interrogator keeps before the oldest is dropped (an interrogator's
/// buffer; 256 samples = 0.256 s at 1 kHz).
pub const FIBRE_QUEUE_LEN: usize = 256;

/// Everything needed to build a twin: the twin's sections of a scenario, held once (a
/// scenario holds one `TwinConfig`, and its TOML tables `[phantom]` ... `[motors]` are these
/// fields, under the same names).
#[derive(Debug, Clone, PartialEq)]
pub struct TwinConfig {
    /// The phantom.
    pub phantom: PhantomConfig,
    /// The endoscope body.
    pub endoscope: EndoscopeConfig,
    /// Tendon drive.
    pub tendons: TendonConfig,
    /// Insertion wheels.
    pub wheels: WheelConfig,
    /// Physics.
    pub physics: PhysicsConfig,
    /// Tissue mechanics of the phantom.
    pub tissue: TissueConfig,
    /// Camera.
    pub camera: CameraConfig,
    /// Lights.
    pub lights: LightConfig,
    /// FBG fibre.
    pub fbg: FibreConfig,
    /// Motor limits.
    pub motors: MotorLimits,
}

/// A failure of one of the twin's simulated devices or of its construction.
#[derive(Debug, Error)]
#[error("{device}: {message}")]
pub struct TwinError {
    /// The device (`twin camera`, `twin fbg`, `twin motors`, `twin`).
    pub device: String,
    /// The error class.
    pub kind: ErrorKind,
    /// What happened.
    pub message: String,
}

impl TwinError {
    fn new(device: &str, kind: ErrorKind, message: impl ToString) -> Self {
        Self {
            device: device.to_string(),
            kind,
            message: message.to_string(),
        }
    }
}

impl DeviceError for TwinError {
    fn kind(&self) -> ErrorKind {
        self.kind
    }
    fn device(&self) -> &str {
        &self.device
    }
}

/// The latest rendered ground truth of the camera (sim-only).
#[derive(Debug, Clone)]
pub struct CameraTruth {
    /// Stamp of the frame it belongs to.
    pub stamp: Stamp,
    /// Ray distance per pixel, in metres (row-major).
    pub depth_m: Vec<f32>,
    /// World-from-camera pose the frame was rendered at.
    pub pose: nalgebra::Isometry3<f64>,
}

/// The digital twin.
pub struct Twin {
    phantom: Phantom,
    body: ScopeBody,
    fibre: FibreModel,
    renderer: Renderer,
    rng_camera: SimRng,
    rng_fibre: SimRng,
    dt_ns: u64,
    t_ns: u64,
    command: [f64; 3],
    camera_period_ns: u64,
    fibre_period_ns: u64,
    next_camera_ns: u64,
    next_fibre_ns: u64,
    camera_seq: u64,
    fibre_seq: u64,
    fibre_queue: std::collections::VecDeque<FbgSample>,
    camera_truth: Option<CameraTruth>,
    temperature_drift_k_per_s: f64,
    motor_seq: u64,
    /// Per wall vertex, its place in the compliant colon (for drawing the deformed wall).
    wall_params: Vec<(f64, usize, [f64; 3])>,
    wall_scratch: Vec<[f64; 3]>,
}

impl Twin {
    /// Builds the twin. `seed` is the scenario's seed (the twin's random streams fork from
    /// it); `base_dir` resolves the scenario's relative paths.
    pub fn new(cfg: &TwinConfig, seed: u64, base_dir: &Path) -> Result<Self, TwinError> {
        let root = SimRng::new(seed);
        let phantom = Phantom::from_config(&cfg.phantom, base_dir)
            .map_err(|e| TwinError::new("twin phantom", ErrorKind::Configuration, e))?;
        let mut rng_body = root.fork("body");
        let body = ScopeBody::new_with_tissue(
            &cfg.endoscope,
            &cfg.tendons,
            &cfg.wheels,
            &cfg.physics,
            &cfg.motors,
            &phantom,
            Some(&cfg.tissue),
            &mut rng_body,
        )
        .map_err(|e| TwinError::new("twin body", ErrorKind::Configuration, e))?;
        let sensed = cfg.endoscope.active_length_m + cfg.endoscope.passive_length_m;
        let fibre = FibreModel::new(&cfg.fbg, sensed, cfg.endoscope.active_length_m)
            .map_err(|e| TwinError::new("twin fbg", ErrorKind::Configuration, e))?
            .with_strain_field(crate::fibre::StrainField::Cellwise);
        let renderer = Renderer::new(&phantom, &cfg.camera, &cfg.lights)
            .map_err(|e| TwinError::new("twin camera", ErrorKind::Configuration, e))?;
        let dt_ns = Stamp::ns_from_seconds(cfg.physics.dt_s).max(1);
        let wall_params = body
            .colon()
            .map(|c| c.vertex_params(&phantom.mesh))
            .unwrap_or_default();
        Ok(Self {
            phantom,
            body,
            fibre,
            renderer,
            rng_camera: root.fork("camera"),
            rng_fibre: root.fork("fbg"),
            dt_ns,
            t_ns: 0,
            command: [0.0; 3],
            camera_period_ns: Stamp::ns_from_seconds(1.0 / cfg.camera.fps).max(1),
            fibre_period_ns: Stamp::ns_from_seconds(1.0 / cfg.fbg.rate_hz).max(1),
            next_camera_ns: 0,
            next_fibre_ns: 0,
            camera_seq: 0,
            fibre_seq: 0,
            fibre_queue: std::collections::VecDeque::new(),
            camera_truth: None,
            temperature_drift_k_per_s: cfg.fbg.temperature_drift_k_per_s,
            motor_seq: 0,
            wall_params,
            wall_scratch: Vec::new(),
        })
    }

    /// The phantom.
    pub fn phantom(&self) -> &Phantom {
        &self.phantom
    }

    /// The simulated time, in nanoseconds.
    pub fn time_ns(&self) -> u64 {
        self.t_ns
    }

    /// Ground truth of the body now (sim-only).
    pub fn truth(&self) -> ScopeTruth {
        let mut t = self.body.truth();
        t.t_ns = self.t_ns;
        t
    }

    /// Ground truth of the latest camera frame (sim-only).
    pub fn camera_truth(&self) -> Option<&CameraTruth> {
        self.camera_truth.as_ref()
    }

    /// The FBG fibre's calibration (what a vendor would ship with the fibre).
    pub fn fbg_calibration(&self) -> &FbgCalibration {
        self.fibre.calibration()
    }

    /// The camera's intrinsics.
    pub fn intrinsics(&self) -> endotwin_hal::CameraIntrinsics {
        self.renderer.intrinsics()
    }

    /// Fault injection (physics): scales the insertion wheels' grip by `grip` in [0, 1]
    /// (1 = as configured). With less grip the wheels slip and the encoder's q3 runs ahead of
    /// the shaft.
    pub fn set_wheel_grip(&mut self, grip: f64) {
        self.body.set_wheel_grip(grip);
    }

    /// Fault injection (physics): a stalled motor (`axis` 0..3) does not follow its command.
    pub fn set_motor_stalled(&mut self, axis: usize, stalled: bool) {
        self.body.set_motor_stalled(axis, stalled);
    }

    /// Integrates the physics up to `t_ns` with the last command held. The fibre is sampled
    /// at its own rate on the way (each sample sees the strain of the latest physics step: a
    /// zero-order hold when the interrogator is faster than the physics), into a bounded FIFO
    /// that [`FbgInterrogator::read`] drains.
    pub fn advance_to(&mut self, t_ns: u64) {
        while self.t_ns + self.dt_ns <= t_ns {
            self.body.step(self.command);
            self.t_ns += self.dt_ns;
            if self.next_fibre_ns <= self.t_ns {
                // The strain of this step, read by every sample it holds for (computed once).
                let eps = self.fibre.core_strains(&self.body.strain());
                while self.next_fibre_ns <= self.t_ns {
                    self.sample_fibre(self.next_fibre_ns, &eps);
                    self.next_fibre_ns += self.fibre_period_ns;
                }
            }
        }
    }

    fn sample_fibre(&mut self, t_ns: u64, eps: &[f64]) {
        let dt_k = self.temperature_drift_k_per_s * t_ns as f64 * 1e-9;
        let stamp = Stamp::new(t_ns, self.fibre_seq);
        let s = self
            .fibre
            .sample_strained(stamp, eps, dt_k, &mut self.rng_fibre);
        self.fibre_seq += 1;
        if self.fibre_queue.len() >= FIBRE_QUEUE_LEN {
            self.fibre_queue.pop_front();
        }
        self.fibre_queue.push_back(s);
    }
}

impl Camera for Twin {
    type Error = TwinError;
    fn grab(&mut self, now: Stamp) -> Result<Option<CameraFrame>, TwinError> {
        if now.t_ns < self.next_camera_ns {
            return Ok(None);
        }
        let pose = self.body.camera_pose();
        if let Some(colon) = self.body.colon() {
            // The camera sees the wall as it is now: moved with the colon, yielded under the scope.
            colon.deform_vertices(
                &self.phantom.mesh.vertices,
                &self.wall_params,
                &mut self.wall_scratch,
            );
            self.renderer
                .set_vertices(&self.wall_scratch, &self.phantom.mesh.triangles)
                .map_err(|e| TwinError::new("twin camera", ErrorKind::Other, e))?;
        }
        let stamp = Stamp::new(now.t_ns, self.camera_seq);
        let out = self
            .renderer
            .render(&pose, stamp, &mut self.rng_camera)
            .map_err(|e| TwinError::new("twin camera", ErrorKind::Other, e))?;
        self.camera_seq += 1;
        self.next_camera_ns = now.t_ns + self.camera_period_ns - self.camera_period_ns / 2;
        let truth = CameraTruth {
            stamp,
            depth_m: out.depth_m,
            pose,
        };
        self.camera_truth = Some(truth);
        Ok(Some(out.frame))
    }
}

impl FbgInterrogator for Twin {
    type Error = TwinError;
    fn read(&mut self, _now: Stamp) -> Result<Option<FbgSample>, TwinError> {
        if self.fibre_seq == 0 {
            let eps = self.fibre.core_strains(&self.body.strain());
            self.sample_fibre(self.t_ns, &eps);
            self.next_fibre_ns = self.t_ns + self.fibre_period_ns;
        }
        Ok(self.fibre_queue.pop_front())
    }
}

impl Motors for Twin {
    type Error = TwinError;
    fn state(&mut self) -> Result<MotorState, TwinError> {
        let (position, velocity) = self.body.motor_state();
        let stamp = Stamp::new(self.t_ns, self.motor_seq);
        self.motor_seq += 1;
        Ok(MotorState {
            stamp,
            position,
            velocity,
            enabled: [true; 3],
            faults: [MotorFaults::default(); 3],
        })
    }
    fn command(&mut self, cmd: &MotorCommand) -> Result<(), TwinError> {
        if !cmd.is_finite() {
            return Err(TwinError::new(
                "twin motors",
                ErrorKind::InvalidData,
                format!("non-finite command {:?} rejected", cmd.velocity),
            ));
        }
        self.command = cmd.velocity;
        Ok(())
    }
    fn halt(&mut self) -> Result<(), TwinError> {
        self.command = [0.0; 3];
        Ok(())
    }
}
