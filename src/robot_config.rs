//! `robot.toml`: the physical robot's configuration for `endotwin robot` (typed TOML,
//! `deny_unknown_fields`, one `file:line: field` error, like scenarios).
//!
//! It names the devices (Hyperion FBG interrogator, Dynamixel bus, MJPEG or V4L2 camera), the
//! fibre's calibration sheet and the camera's intrinsics, the endoscope's datasheet (elastic
//! model), the motor limits, the controller's parameters, the depth source, the real-time
//! clock's overrun policy and the safety supervisor's limits. See
//! `config/robot.example.toml`.

use std::cmp::Ordering;
use std::path::{Path, PathBuf};

use endotwin_controller::fbg::FbgFilterParams;
use endotwin_controller::shading_depth::ShadingParams;
use endotwin_controller::shape::ElasticModel;
use endotwin_controller::NavigatorParams;
use endotwin_hal::{CameraIntrinsics, MotorLimits};
use serde::{Deserialize, Serialize};

use crate::scenario::{
    default_motor_limits, fov_mask_into_roi, line_of, line_of_field, ScenarioError,
};

/// The whole robot configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// A short name for outputs.
    #[serde(default = "default_name")]
    pub name: String,
    /// The real-time clock and its overrun policy.
    #[serde(default)]
    pub clock: ClockConfig,
    /// When the session ends successfully, and its time limit.
    #[serde(default)]
    pub goal: RobotGoal,
    /// The safety supervisor's limits.
    #[serde(default)]
    pub safety: RobotSafety,
    /// The Dynamixel bus of q1, q2, q3.
    pub motors: MotorsConfig,
    /// The Hyperion FBG interrogator.
    pub fbg: FbgConfig,
    /// The endoscope camera.
    pub camera: CameraConfigRobot,
    /// The endoscope's elastic model (its datasheet), for the FBG energy.
    pub endoscope: ElasticModel,
    /// The depth estimator (on the robot: `shading` or `vden`; never the oracle).
    #[serde(default)]
    pub depth: RobotDepth,
    /// Controller parameters (the paper's defaults; same type as a scenario's `[controller]`).
    #[serde(default)]
    pub controller: NavigatorParams,
    /// FBG filter parameters (same type as a scenario's `[shape_sensing]`).
    #[serde(default)]
    pub shape_sensing: FbgFilterParams,
}

fn default_name() -> String {
    "robot".into()
}

/// The control clock.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClockConfig {
    /// Control rate in hertz (normally the camera's frame rate).
    pub rate_hz: f64,
    /// Control seconds per wall-clock second: 1 on the robot. Below 1 the loop runs in slow
    /// motion, for an emulated robot on a machine too slow to simulate in real time (it must
    /// equal the emulator's `--time-scale`).
    pub time_scale: f64,
    /// A step is an overrun when it starts later than its deadline by more than this, in
    /// seconds (of wall-clock time).
    pub overrun_tolerance_s: f64,
    /// This many consecutive overruns stop the insertion (q3 held at 0) until a step is on
    /// time again.
    pub stop_insertion_after_overruns: u32,
    /// This many consecutive overruns halt the session.
    pub halt_after_overruns: u32,
    /// Lock the control phase to the camera: after each deadline wait (up to one period) for
    /// a frame newer than the last step's, and shift the clock so that the next deadline falls
    /// `camera_sync_margin_s` before the next frame (minimum image latency).
    pub camera_sync: bool,
    /// How long before the expected frame the deadline is put, in s (wall clock).
    pub camera_sync_margin_s: f64,
}

impl Default for ClockConfig {
    fn default() -> Self {
        Self {
            rate_hz: 30.0,
            time_scale: 1.0,
            overrun_tolerance_s: 0.01,
            stop_insertion_after_overruns: 3,
            halt_after_overruns: 30,
            camera_sync: true,
            camera_sync_margin_s: 0.003,
        }
    }
}

/// When a robot session ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotGoal {
    /// Encoder insertion q3 (wheel travel, m) at which the session ends successfully; none =
    /// run until the time limit or a stop (the robot has no ground-truth progress).
    pub insertion_m: Option<f64>,
    /// Time limit in control seconds.
    pub time_limit_s: f64,
}

impl Default for RobotGoal {
    fn default() -> Self {
        Self {
            insertion_m: None,
            time_limit_s: 600.0,
        }
    }
}

/// The safety supervisor's limits (on top of the motor limits the runner clamps to).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotSafety {
    /// Largest insertion speed q3dot sent to the wheels, in m/s (forward and back).
    pub max_insertion_speed_m_s: f64,
    /// FBG elastic energy above which insertion stops (q3dot forced to <= 0), in J.
    pub stop_insertion_energy_j: f64,
    /// FBG elastic energy above which the session halts, in J.
    pub max_elastic_energy_j: f64,
    /// Seconds without a lumen after which insertion stops.
    pub lost_lumen_stop_insertion_s: f64,
    /// Seconds without a lumen after which the session halts.
    pub lost_lumen_timeout_s: f64,
    /// Seconds without any FBG sample after which the session halts (the energy limit
    /// cannot be enforced blind).
    pub fbg_timeout_s: f64,
    /// A motor position this far beyond its limit (rad or m) halts the session.
    pub position_margin: f64,
    /// Consecutive steps in which a servo did not answer before the session halts (a
    /// hardware fault halts at once).
    pub max_missed_motor_reads: u32,
    /// Deflection range the controller's supervisor keeps: |q1|, |q2| at most this, in rad.
    pub max_deflection_rad: f64,
    /// The controller's safety supervisor (input screening, degraded / hold / retract / halt
    /// modes): the same `[safety.supervisor]` fields as a scenario's, with the same defaults.
    pub supervisor: endotwin_controller::SupervisorParams,
}

impl RobotSafety {
    /// The limits the controller's supervisor enforces on this robot.
    pub fn supervisor_limits(
        &self,
        motors: &MotorLimits,
    ) -> endotwin_controller::supervisor::SafetyLimits {
        endotwin_controller::supervisor::SafetyLimits {
            max_insertion_speed_m_s: self.max_insertion_speed_m_s,
            max_deflection_rad: self.max_deflection_rad,
            max_elastic_energy_j: self.max_elastic_energy_j,
            motors: motors.clone(),
        }
    }
}

impl Default for RobotSafety {
    fn default() -> Self {
        Self {
            max_insertion_speed_m_s: 0.02,
            stop_insertion_energy_j: 0.4,
            max_elastic_energy_j: 0.5,
            lost_lumen_stop_insertion_s: 2.0,
            lost_lumen_timeout_s: 10.0,
            fbg_timeout_s: 1.0,
            position_margin: 0.05,
            max_missed_motor_reads: 3,
            max_deflection_rad: 2.0,
            supervisor: endotwin_controller::SupervisorParams::default(),
        }
    }
}

/// The Dynamixel bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorsConfig {
    /// Serial port (e.g. `/dev/ttyUSB0`, or the emulator's pseudo-terminal).
    pub port: PathBuf,
    /// Baud rate (57600 is the servos' default).
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Servo IDs of [q1, q2, q3].
    #[serde(default = "default_ids")]
    pub ids: [u8; 3],
    /// Insertion wheel radius, in m (q3 = wheel angle x radius).
    pub wheel_radius_m: f64,
    /// Present-position readings (ticks) at q = 0; none = the positions at connect (homing).
    #[serde(default)]
    pub zero_ticks: Option<[i32; 3]>,
    /// Time to wait for each status packet, in s.
    #[serde(default = "default_motor_timeout")]
    pub timeout_s: f64,
    /// Largest |goal velocity| the driver sends, in units of 0.229 rpm (the servos' limit).
    #[serde(default = "default_max_units")]
    pub max_velocity_units: u32,
    /// Resolve positions between encoder ticks: integrate the sent velocity and keep the
    /// estimate inside the reading's quantisation interval (+-1/2 tick), so that the
    /// controller's image-flow adaptation does not see the 1.5 mrad steps of the encoder.
    #[serde(default = "default_true")]
    pub interpolate_ticks: bool,
    /// Position and speed limits the runner clamps every command to.
    #[serde(default = "default_motor_limits")]
    pub limits: MotorLimits,
}

fn default_true() -> bool {
    true
}

fn default_baud() -> u32 {
    57600
}
fn default_ids() -> [u8; 3] {
    [1, 2, 3]
}
fn default_motor_timeout() -> f64 {
    0.05
}
fn default_max_units() -> u32 {
    // The XM430-W350's factory Velocity Limit (44): 350 units = 80 rpm (ROBOTIS e-manual).
    350
}

/// How the FBG interrogator is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FbgMode {
    /// The streaming port (51972): every acquisition is pushed; the newest is used.
    Stream,
    /// Poll `#GetPeaks` on the command port (51971) once per step.
    Poll,
}

/// The Hyperion interrogator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FbgConfig {
    /// `stream` or `poll`.
    #[serde(default = "default_fbg_mode")]
    pub mode: FbgMode,
    /// Address of the command port, `host:port` (51971 on the instrument).
    pub command: String,
    /// Address of the streaming port, `host:port` (51972 on the instrument).
    pub stream: String,
    /// The fibre's calibration sheet (JSON of `FbgCalibration`), relative to robot.toml.
    pub calibration: PathBuf,
    /// Timeout of each request or wait for a frame, in s.
    #[serde(default = "default_fbg_timeout")]
    pub timeout_s: f64,
}

fn default_fbg_mode() -> FbgMode {
    FbgMode::Stream
}
fn default_fbg_timeout() -> f64 {
    0.5
}

/// Which camera driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraKind {
    /// MJPEG over HTTP (a network camera, or the emulator).
    Mjpeg,
    /// V4L2 capture (a UVC capture card); needs the `v4l2` build feature.
    V4l2,
}

/// The endoscope camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfigRobot {
    /// `mjpeg` or `v4l2`.
    pub kind: CameraKind,
    /// For `mjpeg`: `http://host:port/path`.
    #[serde(default)]
    pub url: Option<String>,
    /// For `v4l2`: the device, e.g. `/dev/video0`.
    #[serde(default)]
    pub device: Option<PathBuf>,
    /// For `v4l2`: pixel format, `YUYV` or `MJPG`.
    #[serde(default = "default_fourcc")]
    pub fourcc: String,
    /// Timeout of the connection and of each frame, in s.
    #[serde(default = "default_camera_timeout")]
    pub timeout_s: f64,
    /// The camera's intrinsic calibration (size, focal lengths, principal point, lens).
    pub intrinsics: CameraIntrinsics,
    /// The image's round field of view (the black border of an endoscope's image): radius
    /// as a fraction of half the image's shorter side, centred on the image. The controller's
    /// ROI never takes a pixel outside it. Unset: the whole image is scene.
    #[serde(default)]
    pub fov_mask_radius_frac: Option<f64>,
}

fn default_fourcc() -> String {
    "MJPG".into()
}
fn default_camera_timeout() -> f64 {
    1.0
}

/// Depth sources valid on the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotDepthSource {
    /// Depth from the tip light's inverse-square shading.
    Shading,
    /// The VDEN network (ONNX Runtime).
    Vden,
}

/// The depth estimator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotDepth {
    /// `shading` or `vden` (the oracle does not exist on a robot).
    pub source: RobotDepthSource,
    /// VDEN: the ONNX model.
    pub model: PathBuf,
    /// VDEN: ONNX Runtime threads.
    pub threads: u32,
    /// Shading: its parameters.
    pub shading: ShadingParams,
}

impl Default for RobotDepth {
    fn default() -> Self {
        Self {
            source: RobotDepthSource::Shading,
            model: PathBuf::from("assets/vden-small-int8.onnx"),
            threads: 1,
            shading: ShadingParams::default(),
        }
    }
}

impl RobotConfig {
    /// Parses and checks `robot.toml` text; `file` names it in errors.
    pub fn from_toml(text: &str, file: &Path) -> Result<Self, ScenarioError> {
        let err = |line, field: Option<String>, message: String| ScenarioError {
            file: file.to_path_buf(),
            line,
            field,
            message,
        };
        let de = toml::de::Deserializer::parse(text).map_err(|e| {
            err(
                e.span().map(|s| line_of(text, s.start)),
                None,
                e.message().trim().to_string(),
            )
        })?;
        let mut cfg: RobotConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.inner();
            let field = (path != "." && !path.is_empty()).then_some(path);
            let line = inner
                .span()
                .map(|s| line_of(text, s.start))
                .or_else(|| field.as_deref().and_then(|f| line_of_field(text, f)));
            err(line, field, inner.message().trim().to_string())
        })?;
        cfg.check()
            .map_err(|(field, message)| err(line_of_field(text, &field), Some(field), message))?;
        fov_mask_into_roi(cfg.camera.fov_mask_radius_frac, &mut cfg.controller.roi)
            .map_err(|(field, message)| err(line_of_field(text, &field), Some(field), message))?;
        Ok(cfg)
    }

    /// Reads and checks a `robot.toml`.
    pub fn load(file: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(file).map_err(|e| ScenarioError {
            file: file.to_path_buf(),
            line: None,
            field: None,
            message: format!("cannot read the robot configuration: {e}"),
        })?;
        Self::from_toml(&text, file)
    }

    /// The control period in integer nanoseconds of control time.
    pub fn period_ns(&self) -> u64 {
        endotwin_hal::Stamp::ns_from_seconds(1.0 / self.clock.rate_hz).max(1)
    }

    fn check(&self) -> Result<(), (String, String)> {
        let f = |field: &str, msg: String| Err((field.to_string(), msg));
        let pos = |v: f64| v.is_finite() && v > 0.0;
        for (name, v) in [
            ("clock.rate_hz", self.clock.rate_hz),
            ("clock.time_scale", self.clock.time_scale),
            ("clock.overrun_tolerance_s", self.clock.overrun_tolerance_s),
            (
                "clock.camera_sync_margin_s",
                self.clock.camera_sync_margin_s,
            ),
            ("goal.time_limit_s", self.goal.time_limit_s),
            (
                "safety.max_insertion_speed_m_s",
                self.safety.max_insertion_speed_m_s,
            ),
            (
                "safety.stop_insertion_energy_j",
                self.safety.stop_insertion_energy_j,
            ),
            (
                "safety.max_elastic_energy_j",
                self.safety.max_elastic_energy_j,
            ),
            (
                "safety.lost_lumen_stop_insertion_s",
                self.safety.lost_lumen_stop_insertion_s,
            ),
            (
                "safety.lost_lumen_timeout_s",
                self.safety.lost_lumen_timeout_s,
            ),
            ("safety.fbg_timeout_s", self.safety.fbg_timeout_s),
            ("motors.wheel_radius_m", self.motors.wheel_radius_m),
            ("motors.timeout_s", self.motors.timeout_s),
            ("fbg.timeout_s", self.fbg.timeout_s),
            ("camera.timeout_s", self.camera.timeout_s),
        ] {
            if !pos(v) {
                return f(name, format!("must be positive and finite, got {v}"));
            }
        }
        if self.clock.time_scale.is_nan() || self.clock.time_scale > 1.0 {
            return f(
                "clock.time_scale",
                format!(
                    "must be at most 1 (real time), got {}",
                    self.clock.time_scale
                ),
            );
        }
        if self.clock.halt_after_overruns == 0 || self.clock.stop_insertion_after_overruns == 0 {
            return f(
                "clock.halt_after_overruns",
                "overrun counts must be at least 1".into(),
            );
        }
        if self.clock.stop_insertion_after_overruns > self.clock.halt_after_overruns {
            return f(
                "clock.stop_insertion_after_overruns",
                "must not exceed clock.halt_after_overruns".into(),
            );
        }
        if self.safety.stop_insertion_energy_j > self.safety.max_elastic_energy_j {
            return f(
                "safety.stop_insertion_energy_j",
                "must not exceed safety.max_elastic_energy_j".into(),
            );
        }
        if self.safety.lost_lumen_stop_insertion_s > self.safety.lost_lumen_timeout_s {
            return f(
                "safety.lost_lumen_stop_insertion_s",
                "must not exceed safety.lost_lumen_timeout_s".into(),
            );
        }
        if !pos(self.safety.max_deflection_rad) {
            return f(
                "safety.max_deflection_rad",
                format!(
                    "must be positive and finite, got {}",
                    self.safety.max_deflection_rad
                ),
            );
        }
        self.safety
            .supervisor
            .validate()
            .map_err(|m| match m.split_once(": ") {
                Some((field, why)) => (field.to_string(), why.to_string()),
                None => ("safety.supervisor".to_string(), m),
            })?;
        let missed_s = self.safety.max_missed_motor_reads as f64 / self.clock.rate_hz;
        if self.safety.supervisor.motor_timeout_s <= missed_s {
            return f(
                "safety.supervisor.motor_timeout_s",
                format!(
                    "{} s would halt before safety.max_missed_motor_reads = {} steps ({missed_s:.3} s at {} Hz) are ridden through; raise it or lower the count",
                    self.safety.supervisor.motor_timeout_s, self.safety.max_missed_motor_reads, self.clock.rate_hz
                ),
            );
        }
        if !(self.safety.position_margin.is_finite() && self.safety.position_margin >= 0.0) {
            return f("safety.position_margin", "must be non-negative".into());
        }
        if let Some(g) = self.goal.insertion_m {
            if !pos(g) {
                return f("goal.insertion_m", format!("must be positive, got {g}"));
            }
        }
        let ids = self.motors.ids;
        if ids.iter().any(|&i| i > 252) || ids[0] == ids[1] || ids[1] == ids[2] || ids[0] == ids[2]
        {
            return f(
                "motors.ids",
                format!("need three distinct IDs in 0..=252, got {ids:?}"),
            );
        }
        let l = &self.motors.limits;
        for i in 0..3 {
            if l.position_min[i].partial_cmp(&l.position_max[i]) != Some(Ordering::Less) {
                return f(
                    "motors.limits.position_min",
                    format!("axis {}: position_min must be below position_max", i + 1),
                );
            }
            if !pos(l.velocity_max[i]) {
                return f(
                    "motors.limits.velocity_max",
                    format!("axis {}: must be positive", i + 1),
                );
            }
        }
        let k = &self.camera.intrinsics;
        if k.width < 16
            || k.height < 16
            || !(pos(k.fx) && pos(k.fy) && k.cx.is_finite() && k.cy.is_finite())
        {
            return f(
                "camera.intrinsics",
                format!("need width, height >= 16 and positive finite fx, fy, got {k:?}"),
            );
        }
        match self.camera.kind {
            CameraKind::Mjpeg if self.camera.url.is_none() => {
                return f("camera.url", "required for kind = \"mjpeg\"".into())
            }
            CameraKind::Mjpeg => {
                parse_http_url(self.camera.url.as_deref().unwrap_or_default())
                    .map_err(|m| ("camera.url".to_string(), m))?;
            }
            CameraKind::V4l2 if self.camera.device.is_none() => {
                return f("camera.device", "required for kind = \"v4l2\"".into())
            }
            CameraKind::V4l2 => {
                if !matches!(self.camera.fourcc.as_str(), "YUYV" | "MJPG") {
                    return f(
                        "camera.fourcc",
                        format!("must be YUYV or MJPG, got {}", self.camera.fourcc),
                    );
                }
            }
        }
        let e = &self.endoscope;
        for (name, v) in [
            (
                "endoscope.active_bending_stiffness_nm2",
                e.active_bending_stiffness_nm2,
            ),
            (
                "endoscope.shaft_bending_stiffness_nm2",
                e.shaft_bending_stiffness_nm2,
            ),
            (
                "endoscope.torsional_stiffness_nm2",
                e.torsional_stiffness_nm2,
            ),
            ("endoscope.active_length_m", e.active_length_m),
            ("endoscope.sensed_length_m", e.sensed_length_m),
        ] {
            if !pos(v) {
                return f(name, format!("must be positive and finite, got {v}"));
            }
        }
        self.depth
            .shading
            .validate()
            .map_err(|m| ("depth.shading".to_string(), m))?;
        self.controller.validate().map_err(|m| {
            let field = m
                .split_whitespace()
                .next()
                .unwrap_or("controller")
                .trim_end_matches(':')
                .to_string();
            (
                format!("controller.{}", field.trim_start_matches("controller.")),
                m,
            )
        })
    }
}

/// Splits `http://host:port/path` into (`host:port`, `/path`).
pub fn parse_http_url(url: &str) -> Result<(String, String), String> {
    let rest = url
        .strip_prefix("http://")
        .ok_or_else(|| format!("`{url}` is not an http:// URL"))?;
    let (host, path) = match rest.find('/') {
        Some(i) => (&rest[..i], &rest[i..]),
        None => (rest, "/"),
    };
    if host.is_empty() || !host.contains(':') {
        return Err(format!("`{url}`: need host:port"));
    }
    Ok((host.to_string(), path.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../config/robot.example.toml");

    #[test]
    fn example_parses() {
        let c = RobotConfig::from_toml(EXAMPLE, Path::new("config/robot.example.toml")).unwrap();
        assert_eq!(c.depth.source, RobotDepthSource::Shading);
        assert_eq!(c.motors.ids, [1, 2, 3]);
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let bad = EXAMPLE.replace("rate_hz = 30.0", "rate_hz = 30.0\nbogus = 1");
        let e = RobotConfig::from_toml(&bad, Path::new("r.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("r.toml:") && e.contains("bogus"), "{e}");
        let bad = EXAMPLE.replace("time_scale = 1.0", "time_scale = -2.0");
        let e = RobotConfig::from_toml(&bad, Path::new("r.toml")).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("clock.time_scale"));
        assert!(e.line.is_some(), "{e}");
        let bad = EXAMPLE.replace("source = \"shading\"", "source = \"oracle\"");
        let e = RobotConfig::from_toml(&bad, Path::new("r.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("depth.source") && e.contains("oracle"), "{e}");
    }

    #[test]
    fn supervisor_section_is_read_and_checked() {
        let c = RobotConfig::from_toml(EXAMPLE, Path::new("r.toml")).unwrap();
        assert_eq!(c.safety.supervisor.vision_hold_s, 0.5);
        let limits = c.safety.supervisor_limits(&c.motors.limits);
        assert_eq!(
            (limits.max_insertion_speed_m_s, limits.max_deflection_rad),
            (0.02, 2.0)
        );
        let tuned = EXAMPLE.replace("vision_hold_s = 0.5", "vision_hold_s = 0.25");
        assert_eq!(
            RobotConfig::from_toml(&tuned, Path::new("r.toml"))
                .unwrap()
                .safety
                .supervisor
                .vision_hold_s,
            0.25
        );
        let bad = EXAMPLE.replace(
            "degraded_insertion_scale = 0.5",
            "degraded_insertion_scale = 3.0",
        );
        let e = RobotConfig::from_toml(&bad, Path::new("r.toml")).unwrap_err();
        assert_eq!(
            e.field.as_deref(),
            Some("safety.supervisor.degraded_insertion_scale"),
            "{e}"
        );
        assert!(e.line.is_some(), "{e}");
        let bad = EXAMPLE.replace(
            "stall_detect_s = 0.5",
            "stall_detect_s = 0.5\nbogus_s = 1.0",
        );
        let e = RobotConfig::from_toml(&bad, Path::new("r.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("bogus_s"), "{e}");
    }

    #[test]
    fn urls() {
        assert_eq!(
            parse_http_url("http://127.0.0.1:8080/stream").unwrap(),
            ("127.0.0.1:8080".into(), "/stream".into())
        );
        assert_eq!(parse_http_url("http://cam:81").unwrap().1, "/");
        assert!(parse_http_url("rtsp://x:1/").is_err());
    }
}
