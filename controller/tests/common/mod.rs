//! A synthetic plant with a known nonlinear image Jacobian (not the twin), shared by tests.
#![allow(dead_code)]

use endotwin_controller::depth::{DepthError, DepthEstimator, DepthMap};
use endotwin_controller::{FeatureObservation, Navigator, NavigatorParams, Step};
use endotwin_hal::{CameraFrame, MotorLimits, MotorState, Stamp};

/// A depth estimator that is never called (the tests feed features directly).
pub struct NoDepth;
impl DepthEstimator for NoDepth {
    fn name(&self) -> &str {
        "none"
    }
    fn estimate(&mut self, f: &CameraFrame) -> Result<DepthMap, DepthError> {
        Err(DepthError::Missing(f.stamp.seq))
    }
}

/// Motor limits of the plant: q1, q2 in [-2, 2] rad at 1 rad/s, q3 in [0, 1] m at 0.02 m/s.
pub fn limits() -> MotorLimits {
    MotorLimits {
        position_min: [-2.0, -2.0, 0.0],
        position_max: [2.0, 2.0, 1.0],
        velocity_max: [1.0, 1.0, 0.02],
    }
}

/// Amplitude of the lumen's lateral wave (half-widths) and its wavelength along the insertion (m).
pub const LUMEN_AMPLITUDE: f64 = 0.3;
/// Wavelength of the lumen's wave along the insertion, in m.
pub const LUMEN_WAVELENGTH_M: f64 = 0.4;

/// The plant's image feature: y_n = g(q1, q2) + h(q3) - c (image half-widths from the
/// centre), with the nonlinear deflection map g(q') = [sin(0.9 q2) + 0.15 q1,
/// sin(0.9 q1) - 0.1 q2] (rad), the lumen's wave h(q3) = A [sin(2 pi q3 / L),
/// (cos(2 pi q3 / L) - 1) / 2] and the lumen offset c (a set-point the test moves).
pub fn feature(q: [f64; 3], c: [f64; 2]) -> [f64; 2] {
    let ph = std::f64::consts::TAU * q[2] / LUMEN_WAVELENGTH_M;
    [
        (0.9 * q[1]).sin() + 0.15 * q[0] + LUMEN_AMPLITUDE * ph.sin() - c[0],
        (0.9 * q[0]).sin() - 0.1 * q[1] + 0.5 * LUMEN_AMPLITUDE * (ph.cos() - 1.0) - c[1],
    ]
}

/// The true normalised image Jacobian J_n(q) = dy_n/dq diag(qdot_max) of [`feature`].
pub fn true_jacobian(q: [f64; 3]) -> [[f64; 3]; 2] {
    let v = limits().velocity_max;
    let k = std::f64::consts::TAU / LUMEN_WAVELENGTH_M;
    let ph = k * q[2];
    [
        [
            0.15 * v[0],
            0.9 * (0.9 * q[1]).cos() * v[1],
            LUMEN_AMPLITUDE * k * ph.cos() * v[2],
        ],
        [
            0.9 * (0.9 * q[0]).cos() * v[0],
            -0.1 * v[1],
            -0.5 * LUMEN_AMPLITUDE * k * ph.sin() * v[2],
        ],
    ]
}

/// The plant: motor position q, the lumen offset c, the clock.
pub struct Plant {
    /// Lumen offset c (half-widths).
    pub c: [f64; 2],
    /// Motor position.
    pub q: [f64; 3],
    /// Time, ns.
    pub t_ns: u64,
    /// Image width in pixels.
    pub width: u32,
}

impl Plant {
    /// A plant at `q` with lumen offset `c`.
    pub fn new(c: [f64; 2], q: [f64; 3]) -> Self {
        Self {
            c,
            q,
            t_ns: 0,
            width: 256,
        }
    }

    /// The normalised feature now.
    pub fn y_n(&self) -> [f64; 2] {
        feature(self.q, self.c)
    }

    /// Moves the motors over `dt_s` at `qdot` (ideal motors, within their limits).
    pub fn advance(&mut self, qdot: [f64; 3], dt_s: f64) {
        let l = limits();
        for (a, &qd) in qdot.iter().enumerate() {
            self.q[a] = (self.q[a] + qd * dt_s).clamp(l.position_min[a], l.position_max[a]);
        }
        self.t_ns += (dt_s * 1e9).round() as u64;
    }

    /// The camera's feature observation (pixels; `None` when the lumen leaves the image).
    pub fn observe(&self) -> FeatureObservation {
        let half = self.width as f64 / 2.0;
        let y = self.y_n();
        let inside = y.iter().all(|v| v.abs() < 1.0);
        FeatureObservation {
            stamp: Stamp::new(self.t_ns, self.t_ns / 33_333_333),
            p_px: if inside {
                Some([half + y[0] * half, half + y[1] * half])
            } else {
                None
            },
            width: self.width,
            height: self.width,
        }
    }

    /// The motor state.
    pub fn motors(&self) -> MotorState {
        MotorState::at_rest(Stamp::new(self.t_ns, 0), self.q)
    }
}

/// Params for the synthetic plant: the paper's gains, no feature smoothing (the plant's
/// feature is noise-free); a lumen offset change (> 4 % of the width in one frame) is taken
/// as a jump at once, so it does not count as image flow.
pub fn params() -> NavigatorParams {
    let mut p = NavigatorParams::default();
    p.roi.smoothing = 1.0;
    p.roi.jump_fraction = 0.04;
    p.roi.jump_confirm_frames = 1;
    p
}

/// Runs the closed loop for `steps` steps at 30 Hz; returns every step.
pub fn run(nav: &mut Navigator, plant: &mut Plant, steps: usize) -> Vec<Step> {
    let dt = 1.0 / 30.0;
    let mut out = Vec::with_capacity(steps);
    for _ in 0..steps {
        let s = nav.step_feature(
            Stamp::new(plant.t_ns, 0),
            &plant.motors(),
            Some(plant.observe()),
            None,
        );
        plant.advance(s.command.velocity, dt);
        out.push(s);
    }
    out
}

/// Builds a navigator on the plant's limits.
pub fn navigator(p: NavigatorParams) -> Navigator {
    Navigator::new(p, limits(), Box::new(NoDepth)).expect("valid params")
}
