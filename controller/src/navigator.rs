//! The [`Navigator`]: one control step per [`SensorFrame`].
//!
//! Pipeline of a step (paper Fig. 1):
//! camera frame → depth ([`DepthEstimator`]) → ROI Omega and feature y ([`crate::roi`]) →
//! image error e = y - y_d → control law → insertion policy → motor limits → [`MotorCommand`].
//!
//! The control law here is the *proportional lumen-centring law*, the seam that the paper's
//! adaptive visual servoing and MPC (their own modules) replace:
//! qdot' = -K e_n, with e_n = (y - y_d) / (width / 2) the normalised image error and K a fixed
//! 2x2 gain matrix from image axes to the deflection motors (q1, q2). It needs the signs of
//! the image Jacobian, which the adaptive law learns instead.
//!
//! The state ([`NavigatorState`]) is plain serialisable data, so a run can be saved and
//! replayed; the depth estimator is not state and is passed in at construction.

use endotwin_hal::{MotorCommand, MotorLimits, SensorFrame, Stamp};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::depth::{DepthEstimator, DepthMap};
use crate::params::NavigatorParams;
use crate::roi::{self, Roi, RoiTracker, TrackEvent};

/// Why a navigator could not be built.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum NavigatorError {
    /// A parameter is out of range (the message names it).
    #[error("invalid controller parameters: {0}")]
    Params(String),
}

/// The navigator's internal state: plain data.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NavigatorState {
    /// Steps taken.
    pub steps: u64,
    /// Time of the previous step.
    pub last_stamp: Option<Stamp>,
    /// The image-feature tracker.
    pub tracker: RoiTracker,
    /// The last command sent.
    pub last_command: [f64; 3],
    /// Image width of the last frame, in pixels.
    pub image_width: u32,
    /// Image height of the last frame, in pixels.
    pub image_height: u32,
}

/// Per-step telemetry (ViSP style: the error and what produced the command).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    /// Image feature y (camera-frame pixels), if the lumen has been seen.
    pub y: Option<[f64; 2]>,
    /// Desired feature y_d (pixels).
    pub y_d: [f64; 2],
    /// Image error e = y - y_d (pixels).
    pub e_px: Option<[f64; 2]>,
    /// Normalised image error e / (width / 2) (dimensionless).
    pub e_norm: Option<[f64; 2]>,
    /// Whether the ROI was found in this step's frame (None = no new frame).
    pub roi_found: Option<bool>,
    /// What the feature tracker did.
    pub track_event: Option<TrackEvent>,
    /// Insertion speed scale from the insertion policy, in [0, 1].
    pub insertion_scale: f64,
    /// The depth estimator's name (`oracle` when the truth was used).
    pub depth_source: String,
    /// A depth estimation error message, if one occurred this step.
    pub depth_error: Option<String>,
    /// Whether the command had to be clamped to the motor limits.
    pub clamped: bool,
}

/// What one step returns: the command plus everything needed to inspect it.
#[derive(Debug, Clone)]
pub struct Step {
    /// The motor command to send.
    pub command: MotorCommand,
    /// Telemetry of the step.
    pub telemetry: Telemetry,
    /// The region of interest found this step, if any.
    pub roi: Option<Roi>,
    /// The depth map estimated this step, if any.
    pub depth: Option<DepthMap>,
}

/// The navigation controller.
pub struct Navigator {
    params: NavigatorParams,
    limits: MotorLimits,
    depth: Box<dyn DepthEstimator>,
    state: NavigatorState,
    /// Proportional seam gains: rows q1, q2; columns e_u, e_v (rad/s per unit normalised error).
    gain: [[f64; 2]; 2],
}

impl Navigator {
    /// Builds a navigator. `gain` maps the normalised image error (u, v) to deflection motor
    /// speeds (q1, q2) for the proportional law.
    pub fn new(params: NavigatorParams, limits: MotorLimits, depth: Box<dyn DepthEstimator>, gain: [[f64; 2]; 2]) -> Result<Self, NavigatorError> {
        params.validate().map_err(NavigatorError::Params)?;
        Ok(Self { params, limits, depth, state: NavigatorState::default(), gain })
    }

    /// The parameters.
    pub fn params(&self) -> &NavigatorParams {
        &self.params
    }

    /// The internal state (serialisable).
    pub fn state(&self) -> &NavigatorState {
        &self.state
    }

    /// Replaces the internal state (to resume a saved run).
    pub fn restore(&mut self, state: NavigatorState) {
        self.state = state;
    }

    /// Runs one control step.
    pub fn step(&mut self, frame: &SensorFrame) -> Step {
        let dt = match self.state.last_stamp {
            Some(prev) if frame.stamp.t_ns > prev.t_ns => (frame.stamp.t_ns - prev.t_ns) as f64 * 1e-9,
            _ => 0.0,
        };
        let mut tel = Telemetry { depth_source: self.depth.name().to_string(), ..Default::default() };
        let mut roi_out = None;
        let mut depth_out = None;

        if let Some(cam) = &frame.camera {
            self.state.image_width = cam.width;
            self.state.image_height = cam.height;
            match cam.validate().map_err(crate::depth::DepthError::Shape).and_then(|_| self.depth.estimate(cam)) {
                Ok(depth) => {
                    let sx = cam.width as f64 / depth.width.max(1) as f64;
                    let sy = cam.height as f64 / depth.height.max(1) as f64;
                    let prev = self.state.tracker.y.map(|y| [y[0] / sx, y[1] / sy]);
                    let roi = roi::extract(&depth, &self.params.roi, prev);
                    let p = roi.as_ref().map(|r| [r.centroid[0] * sx, r.centroid[1] * sy]);
                    tel.roi_found = Some(p.is_some());
                    tel.track_event = Some(self.state.tracker.update(p, cam.width as f64, &self.params.roi));
                    roi_out = roi;
                    depth_out = Some(depth);
                }
                Err(err) => {
                    tel.depth_error = Some(err.to_string());
                    tel.roi_found = Some(false);
                    tel.track_event = Some(self.state.tracker.update(None, cam.width as f64, &self.params.roi));
                }
            }
        }

        let (w, h) = (self.state.image_width as f64, self.state.image_height as f64);
        let y_d = [self.params.roi.desired[0] * w, self.params.roi.desired[1] * h];
        tel.y_d = y_d;
        tel.y = self.state.tracker.y;
        let lost = self.state.tracker.y.is_none() || self.state.tracker.lost_frames > 0;
        let mut qdot = [0.0; 3];
        if let (Some(y), false) = (self.state.tracker.y, lost) {
            let e = [y[0] - y_d[0], y[1] - y_d[1]];
            let half = (w * 0.5).max(1.0);
            let en = [e[0] / half, e[1] / half];
            tel.e_px = Some(e);
            tel.e_norm = Some(en);
            for (i, q) in qdot.iter_mut().take(2).enumerate() {
                *q = -(self.gain[i][0] * en[0] + self.gain[i][1] * en[1]);
            }
            let scale = self.insertion_scale(en[0].hypot(en[1]));
            tel.insertion_scale = scale;
            qdot[2] = scale * self.params.insertion.max_speed_m_s;
        }
        let period = if dt > 0.0 { dt } else { 0.0 };
        let clamped = self.limits.clamp(&frame.motors.position, qdot, period);
        tel.clamped = clamped != qdot;
        self.state.last_command = clamped;
        self.state.last_stamp = Some(frame.stamp);
        self.state.steps += 1;
        Step { command: MotorCommand { stamp: frame.stamp, velocity: clamped }, telemetry: tel, roi: roi_out, depth: depth_out }
    }

    /// The insertion policy's speed scale g(|e_n|) (see [`crate::params::InsertionPolicy`]).
    pub fn insertion_scale(&self, e_norm: f64) -> f64 {
        let p = &self.params.insertion;
        if !e_norm.is_finite() {
            return 0.0;
        }
        ((p.stop_error - e_norm) / (p.stop_error - p.centred_error)).clamp(0.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::{DepthError, DepthKind};
    use endotwin_hal::{CameraFrame, CameraIntrinsics, MotorState};

    /// A depth "estimator" that places a deep blob at a fixed pixel, for testing the seam.
    struct Blob(u32, u32);
    impl DepthEstimator for Blob {
        fn name(&self) -> &str {
            "test-blob"
        }
        fn estimate(&mut self, f: &CameraFrame) -> Result<DepthMap, DepthError> {
            let mut v = vec![1.0f32; (f.width * f.height) as usize];
            for y in 0..f.height {
                for x in 0..f.width {
                    let d = ((x as f32 - self.0 as f32).powi(2) + (y as f32 - self.1 as f32).powi(2)).sqrt();
                    v[(y * f.width + x) as usize] = 10.0 / (1.0 + d);
                }
            }
            Ok(DepthMap { width: f.width, height: f.height, values: v, kind: DepthKind::Relative })
        }
    }

    fn limits() -> MotorLimits {
        MotorLimits { position_min: [-3.0, -3.0, 0.0], position_max: [3.0, 3.0, 1.0], velocity_max: [1.0, 1.0, 0.02] }
    }

    fn frame(t: u64, w: u32) -> SensorFrame {
        let k = CameraIntrinsics::equidistant(w, w, 2.4);
        SensorFrame {
            stamp: Stamp::new(t, t),
            camera: Some(CameraFrame { stamp: Stamp::new(t, t), width: w, height: w, rgb: vec![0; (3 * w * w) as usize], intrinsics: k }),
            fbg: None,
            motors: MotorState::at_rest(Stamp::new(t, t), [0.0, 0.0, 0.1]),
        }
    }

    #[test]
    fn lumen_right_of_centre_commands_q2_and_slows_insertion() {
        let mut nav = Navigator::new(NavigatorParams::default(), limits(), Box::new(Blob(48, 32)), [[0.0, 1.0], [1.0, 0.0]]).unwrap();
        let s = nav.step(&frame(0, 64));
        let e = s.telemetry.e_px.unwrap();
        assert!((e[0] - 16.0).abs() < 1.0 && e[1].abs() < 1.0, "{e:?}");
        assert!(s.command.velocity[1] < 0.0);
        assert!(s.command.velocity[0].abs() < 0.05);
        // |e_n| = 0.5 = stop_error: insertion stopped.
        assert!(s.command.velocity[2].abs() < 1e-3);
        let mut nav = Navigator::new(NavigatorParams::default(), limits(), Box::new(Blob(32, 32)), [[0.0, 1.0], [1.0, 0.0]]).unwrap();
        let s = nav.step(&frame(0, 64));
        assert!((s.command.velocity[2] - 0.01).abs() < 1e-9, "centred lumen inserts at full speed");
    }

    #[test]
    fn no_camera_no_lumen_means_stop() {
        let mut nav = Navigator::new(NavigatorParams::default(), limits(), Box::new(Blob(1, 1)), [[1.0, 0.0], [0.0, 1.0]]).unwrap();
        let mut f = frame(0, 32);
        f.camera = None;
        let s = nav.step(&f);
        assert_eq!(s.command.velocity, [0.0; 3]);
    }

    #[test]
    fn state_serialises() {
        let mut nav = Navigator::new(NavigatorParams::default(), limits(), Box::new(Blob(10, 20)), [[1.0, 0.0], [0.0, 1.0]]).unwrap();
        nav.step(&frame(0, 32));
        let json = serde_json::to_string(nav.state()).unwrap();
        let back: NavigatorState = serde_json::from_str(&json).unwrap();
        assert_eq!(&back, nav.state());
    }

    #[test]
    fn bad_params_rejected() {
        let p = NavigatorParams { mu_e: -1.0, ..Default::default() };
        assert!(Navigator::new(p, limits(), Box::new(Blob(0, 0)), [[0.0; 2]; 2]).is_err());
    }
}
