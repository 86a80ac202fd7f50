//! `[hardware]`: the physical robot's devices, the one table a robot configuration adds to a
//! scenario (`endotwin robot --config robot.toml`; see `config/robot.example.toml`).
//!
//! Everything the controller and the safety supervisor use on the robot comes from the
//! scenario's own tables, read exactly as `endotwin run` reads them: `[controller]`,
//! `[shape_sensing]`, `[depth]`, `[safety]`, `[goal]`, the motor limits `[motors]`, the frame
//! rate and lens model `[camera]`, the insertion wheels `[wheels]` and the scope's datasheet
//! `[endoscope]`. `[hardware]` names what only a robot has: the Dynamixel bus, the Hyperion
//! interrogator, the camera's driver (and, optionally, its measured calibration), the
//! real-time clock's overrun policy, and the watchdogs on the devices. The twin's other
//! tables (phantom, tissue, physics, lights, fibre, faults) may stay in the file; the robot
//! does not read them.

use std::path::PathBuf;

use endotwin_hal::CameraIntrinsics;
use serde::{Deserialize, Serialize};

/// `[hardware]`: the robot's devices and real-time policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HardwareConfig {
    /// The real-time clock and its overrun policy.
    #[serde(default)]
    pub clock: ClockConfig,
    /// The Dynamixel bus of q1, q2, q3.
    pub motors: MotorBus,
    /// The Hyperion FBG interrogator.
    pub fbg: FbgDevice,
    /// The endoscope camera's driver.
    pub camera: CameraDevice,
    /// Watchdogs on the devices.
    #[serde(default)]
    pub watchdog: Watchdog,
}

/// `[hardware.clock]`: the control clock. Its rate is the scenario's `camera.fps`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClockConfig {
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
            time_scale: 1.0,
            overrun_tolerance_s: 0.01,
            stop_insertion_after_overruns: 3,
            halt_after_overruns: 30,
            camera_sync: true,
            camera_sync_margin_s: 0.003,
        }
    }
}

/// `[hardware.motors]`: the Dynamixel bus. The wheel radius is the scenario's
/// `wheels.radius_m`, the limits its `[motors]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorBus {
    /// Serial port (e.g. `/dev/ttyUSB0`, or the emulator's pseudo-terminal).
    pub port: PathBuf,
    /// Baud rate (57600 is the servos' default).
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Servo IDs of [q1, q2, q3].
    #[serde(default = "default_ids")]
    pub ids: [u8; 3],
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

/// `[hardware.fbg]`: the Hyperion interrogator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FbgDevice {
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

/// `[hardware.camera]`: the endoscope camera's driver. The image's size, lens model and
/// round field of view are the scenario's `[camera]` unless a measured calibration is given.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDevice {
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
    /// The camera's measured intrinsic calibration (size, focal lengths, principal point,
    /// lens). Unset: the ideal camera of the scenario's `[camera]` (size, field of view,
    /// distortion), as the twin renders it.
    #[serde(default)]
    pub intrinsics: Option<CameraIntrinsics>,
}

fn default_fourcc() -> String {
    "MJPG".into()
}
fn default_camera_timeout() -> f64 {
    1.0
}

/// `[hardware.watchdog]`: limits on the devices themselves, which the twin's ideal devices
/// never break.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Watchdog {
    /// Seconds without any FBG sample after which the session halts (the energy limit
    /// cannot be enforced blind).
    pub fbg_timeout_s: f64,
    /// A motor position this far beyond its limit (rad or m) halts the session.
    pub position_margin: f64,
    /// Consecutive steps in which a servo did not answer before the session halts (a
    /// hardware fault halts at once).
    pub max_missed_motor_reads: u32,
}

impl Default for Watchdog {
    fn default() -> Self {
        Self {
            fbg_timeout_s: 1.0,
            position_margin: 0.05,
            max_missed_motor_reads: 3,
        }
    }
}

impl HardwareConfig {
    /// Semantic checks: the failing field (a full dotted path, `hardware.clock.time_scale`)
    /// and the reason.
    pub fn check(&self) -> Result<(), (String, String)> {
        let f = |field: &str, msg: String| Err((format!("hardware.{field}"), msg));
        let pos = |v: f64| v.is_finite() && v > 0.0;
        for (name, v) in [
            ("clock.time_scale", self.clock.time_scale),
            ("clock.overrun_tolerance_s", self.clock.overrun_tolerance_s),
            (
                "clock.camera_sync_margin_s",
                self.clock.camera_sync_margin_s,
            ),
            ("motors.timeout_s", self.motors.timeout_s),
            ("fbg.timeout_s", self.fbg.timeout_s),
            ("camera.timeout_s", self.camera.timeout_s),
            ("watchdog.fbg_timeout_s", self.watchdog.fbg_timeout_s),
        ] {
            if !pos(v) {
                return f(name, format!("must be positive and finite, got {v}"));
            }
        }
        if self.clock.time_scale > 1.0 {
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
                "must not exceed hardware.clock.halt_after_overruns".into(),
            );
        }
        let margin = self.watchdog.position_margin;
        if !(margin.is_finite() && margin >= 0.0) {
            return f("watchdog.position_margin", "must be non-negative".into());
        }
        let ids = self.motors.ids;
        if ids.iter().any(|&i| i > 252) || ids[0] == ids[1] || ids[1] == ids[2] || ids[0] == ids[2]
        {
            return f(
                "motors.ids",
                format!("need three distinct IDs in 0..=252, got {ids:?}"),
            );
        }
        if let Some(k) = &self.camera.intrinsics {
            if k.width < 16
                || k.height < 16
                || !(pos(k.fx) && pos(k.fy) && k.cx.is_finite() && k.cy.is_finite())
            {
                return f(
                    "camera.intrinsics",
                    format!("need width, height >= 16 and positive finite fx, fy, got {k:?}"),
                );
            }
        }
        match self.camera.kind {
            CameraKind::Mjpeg => match self.camera.url.as_deref() {
                None => return f("camera.url", "required for kind = \"mjpeg\"".into()),
                Some(url) => {
                    parse_http_url(url).map_err(|m| ("hardware.camera.url".to_string(), m))?;
                }
            },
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
        Ok(())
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
