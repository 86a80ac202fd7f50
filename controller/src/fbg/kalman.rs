//! The Kalman filter over time on the curvature/torsion state of each grating (the paper's
//! robust, filtering-based sensing, section III.A and its reference lu2021robust).
//!
//! # Process model
//!
//! Each grating j carries the state `x_j = [kappa1, kappa2, tau]` (1/m, 1/m, rad/m) with a
//! random-walk process model, `x_j(t + dt) = x_j(t) + w`, `w ~ N(0, Q dt)`,
//! `Q = diag(q_kappa^2, q_kappa^2, q_tau^2)`. The shape of an endoscope changes by actuation
//! and contact at rates nobody knows in advance, so the filter assumes no dynamics and lets
//! the process noise say how fast curvature and torsion may wander: curvature is measured
//! well (about 0.02 1/m at 1 pm) and gets a large `q_kappa`, so it follows the fibre with
//! almost no lag; torsion is measured poorly (about 2.5 rad/m per grating at 1 pm, see
//! `strain`) and gets a small `q_tau`, so it is averaged over many samples.
//!
//! The state prediction of this model is the identity on the mean (and `P + Q dt` on the
//! covariance); [`super::FbgShapeSensor::predict`] combines it with the follow-the-leader
//! shift of the paper's eq. (fbgCons2) for the passive part.
//!
//! # Measurement and gating
//!
//! The measurement is the per-grating least-squares solution over the cores (full:
//! `z = [kappa1, kappa2, tau]`, or curvature only when the central core or too many outer
//! cores are missing) with its covariance `R` from the wavelength noise. An innovation whose
//! squared Mahalanobis distance `nu' S^-1 nu` exceeds the chi-square gate is rejected; after
//! `max_rejections` consecutive rejections the filter re-initialises from the measurement (a
//! real, fast change of shape rather than an outlier).

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

/// A measurement of one grating's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GratingMeasurement {
    /// Curvature and torsion, with their covariance.
    Full {
        /// `[kappa1, kappa2, tau]`.
        z: Vector3<f64>,
        /// Covariance of `z`.
        r: Matrix3<f64>,
    },
    /// Curvature only (torsion unobservable at this grating in this sample).
    Curvature {
        /// `[kappa1, kappa2]`.
        z: Vector2<f64>,
        /// Covariance of `z`.
        r: Matrix2<f64>,
    },
    /// No usable measurement.
    None,
}

/// What one update did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdateOutcome {
    /// The measurement was fused.
    Accepted,
    /// The measurement failed the gate and was ignored.
    Gated,
    /// After repeated gating the filter restarted from the measurement.
    Reinitialised,
    /// There was no measurement: the prediction is carried.
    Missing,
}

/// The filter of one grating.
#[derive(Debug, Clone, PartialEq)]
pub struct GratingFilter {
    /// State `[kappa1, kappa2, tau]`.
    pub x: Vector3<f64>,
    /// State covariance.
    pub p: Matrix3<f64>,
    /// Whether the state has been initialised from a measurement.
    pub initialised: bool,
    /// Consecutive gated measurements.
    pub rejections: u32,
}

/// Prior variance of an unobserved torsion, (rad/m)^2.
const TAU_PRIOR_VAR: f64 = 100.0;

/// Chi-square gate for `dof` degrees of freedom at the one-sided normal quantile `z`
/// (Wilson-Hilferty approximation: 16.5 for 3 dof at z = 3.09, exact 16.27).
pub fn chi2_gate(dof: usize, z: f64) -> f64 {
    let k = dof.max(1) as f64;
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}

impl Default for GratingFilter {
    fn default() -> Self {
        Self { x: Vector3::zeros(), p: Matrix3::identity() * TAU_PRIOR_VAR, initialised: false, rejections: 0 }
    }
}

impl GratingFilter {
    /// Time update of the random walk: `P += Q dt` (the mean is unchanged).
    pub fn predict(&mut self, q_dt: &Matrix3<f64>) {
        if self.initialised {
            self.p += q_dt;
        }
    }

    fn init(&mut self, m: &GratingMeasurement) {
        match *m {
            GratingMeasurement::Full { z, r } => {
                self.x = z;
                self.p = r;
            }
            GratingMeasurement::Curvature { z, r } => {
                let tau = if self.initialised { self.x.z } else { 0.0 };
                let tau_var = if self.initialised { self.p[(2, 2)] } else { TAU_PRIOR_VAR };
                self.x = Vector3::new(z.x, z.y, tau);
                self.p = Matrix3::zeros();
                self.p.fixed_view_mut::<2, 2>(0, 0).copy_from(&r);
                self.p[(2, 2)] = tau_var;
            }
            GratingMeasurement::None => return,
        }
        self.initialised = true;
        self.rejections = 0;
    }

    /// Measurement update with gating (`gates[dof - 1]` is the chi-square threshold for a
    /// measurement of `dof` components).
    pub fn update(&mut self, m: &GratingMeasurement, gates: &[f64; 3], max_rejections: u32) -> UpdateOutcome {
        if matches!(m, GratingMeasurement::None) {
            return UpdateOutcome::Missing;
        }
        if !self.initialised {
            self.init(m);
            return UpdateOutcome::Accepted;
        }
        let accepted = match *m {
            GratingMeasurement::Full { z, r } => {
                let s = self.p + r;
                let Some(s_inv) = s.try_inverse() else { return UpdateOutcome::Missing };
                let nu = z - self.x;
                if nu.dot(&(s_inv * nu)) > gates[2] {
                    false
                } else {
                    let k = self.p * s_inv;
                    self.x += k * nu;
                    let i_k = Matrix3::identity() - k;
                    // Joseph form keeps P symmetric and positive.
                    self.p = i_k * self.p * i_k.transpose() + k * r * k.transpose();
                    true
                }
            }
            GratingMeasurement::Curvature { z, r } => {
                let s = self.p.fixed_view::<2, 2>(0, 0).into_owned() + r;
                let Some(s_inv) = s.try_inverse() else { return UpdateOutcome::Missing };
                let nu = z - self.x.fixed_rows::<2>(0).into_owned();
                if nu.dot(&(s_inv * nu)) > gates[1] {
                    false
                } else {
                    let pht = self.p.fixed_view::<3, 2>(0, 0).into_owned();
                    let k = pht * s_inv;
                    self.x += k * nu;
                    let mut h = nalgebra::Matrix2x3::zeros();
                    h[(0, 0)] = 1.0;
                    h[(1, 1)] = 1.0;
                    let i_kh = Matrix3::identity() - k * h;
                    self.p = i_kh * self.p * i_kh.transpose() + k * r * k.transpose();
                    true
                }
            }
            GratingMeasurement::None => return UpdateOutcome::Missing,
        };
        if accepted {
            self.rejections = 0;
            UpdateOutcome::Accepted
        } else {
            self.rejections += 1;
            if self.rejections >= max_rejections.max(1) {
                self.init(m);
                UpdateOutcome::Reinitialised
            } else {
                UpdateOutcome::Gated
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn static_state_is_averaged_and_outliers_gated() {
        let mut f = GratingFilter::default();
        let r = Matrix3::identity() * 1.0;
        let q = Matrix3::identity() * 1e-4;
        let gates = [chi2_gate(1, 3.09), chi2_gate(2, 3.09), chi2_gate(3, 3.09)];
        assert!((gates[2] - 16.27).abs() < 0.5);
        let truth = Vector3::new(1.0, -2.0, 0.5);
        // Deterministic +-1 "noise".
        for i in 0..400 {
            let sgn = if i % 2 == 0 { 1.0 } else { -1.0 };
            f.predict(&q);
            let z = truth + Vector3::new(sgn, -sgn, sgn);
            assert_ne!(f.update(&GratingMeasurement::Full { z, r }, &gates, 3), UpdateOutcome::Reinitialised);
        }
        assert!((f.x - truth).norm() < 0.1, "{:?}", f.x);
        // One wild outlier is gated.
        f.predict(&q);
        let out = f.update(&GratingMeasurement::Full { z: truth + Vector3::new(50.0, 0.0, 0.0), r }, &gates, 3);
        assert_eq!(out, UpdateOutcome::Gated);
        assert!((f.x - truth).norm() < 0.1);
        // Persistent change: re-initialise after 3 rejections.
        let new = truth + Vector3::new(50.0, 0.0, 0.0);
        let mut last = UpdateOutcome::Accepted;
        for _ in 0..2 {
            f.predict(&q);
            last = f.update(&GratingMeasurement::Full { z: new, r }, &gates, 3);
        }
        assert_eq!(last, UpdateOutcome::Reinitialised);
        assert!((f.x - new).norm() < 1e-12);
        // Curvature-only keeps the torsion.
        f.predict(&q);
        let tau = f.x.z;
        f.update(&GratingMeasurement::Curvature { z: Vector2::new(new.x, new.y), r: Matrix2::identity() }, &gates, 3);
        assert!((f.x.z - tau).abs() < 1e-9);
    }
}
