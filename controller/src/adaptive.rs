//! Learning-based adaptive visual servoing (paper section II.C).
//!
//! Two adaptive RBF networks W_i theta(q), i in {1, 2}, give the rows of the image Jacobian
//! (eq. visJnn / esti_visJnn): J_c(q) = [W_1 theta(q), W_2 theta(q)]^T in R^{2x3}, with
//! W_i in R^{3 x xi} and theta the normalised Gaussian basis of [`crate::rbf`].
//!
//! ## Units (internal, documented)
//!
//! The networks work in normalised coordinates so that the paper's gains (mu_e, mu_y,
//! Gamma_W^-1 = I) act alike on every axis:
//!
//! * image: y_n = y / (W / 2) and e_n = (y - y_d) / (W / 2), W the image width in pixels, so
//!   e_n is the error in image half-widths (the telemetry also reports pixels);
//! * motors: u = qdot / qdot_max per axis (fraction of the motor speed limit), so u in [-1, 1];
//! * hence J_n maps u to the normalised image flow (half-widths per second):
//!   ydot_n = J_n u, and the physical Jacobian is J_c = (W / 2) J_n diag(1 / qdot_max)
//!   (pixels per rad, pixels per rad, pixels per metre).
//!
//! The pseudo-inverse in these coordinates is a weighted pseudo-inverse in physical ones, which
//! removes the rad-vs-metre scale dependence of the plain Moore-Penrose inverse.

use nalgebra::{Matrix2, Matrix2x3, Matrix3x2, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::rbf::RbfBasis;

/// How one sample updates the weights: the paper's gradient law or its normalised form.
///
/// Per network row i the regressor is phi = u (x) theta(q') (eq. adaptive's Q(qdot) Theta(q)),
/// and s_i = mu_e e_i + mu_y ydot~_i. With g = Gamma_W^-1 dt:
///
/// * `gradient` (the paper's eq. adaptive, explicit Euler): W_i += g s_i phi^T. One sample
///   removes the fraction g mu_y |phi|^2 of its flow error: the rate collapses with u^2 for the
///   small motions of a servo that has converged, and above 2 (g mu_y |phi|^2 > 2, i.e.
///   Gamma_W^-1 > 2 / (dt mu_y |phi|^2)) the step overshoots and diverges. At 30 Hz with both
///   deflection motors at full speed (|u|^2 = 2, |theta|^2 ≈ 0.25 near a centre of the
///   default basis) that is Gamma_W^-1 ≈ 600, and a sample is removed in one step (fraction 1)
///   at about 300: the gain that can be used is bounded by the largest motion the law will
///   ever see.
/// * `normalised` (opt-in, see `NavigatorParams::adapt_law`): W_i += g s_i phi^T / (1 + kappa |phi|^2) with
///   kappa = g mu_y. This is the implicit (backward) Euler step of the same gradient flow, and
///   equally the normalised LMS update W_i += s_i phi^T / (mu_y (eps + |phi|^2)) with
///   regulariser eps = 1 / kappa: the a-posteriori flow error of the sample is its a-priori
///   error divided by 1 + kappa |phi|^2, so no gain overshoots, whatever the motion. For
///   kappa |phi|^2 << 1 (small gains or small motions) it is the paper's law; for large
///   motions the step saturates at removing the sample's error. A large Gamma_W^-1, which the
///   paper's Gamma_W = I in its units (mm, motor counts) amounts to in these normalised units
///   (about (counts per rad x qdot_max)^2 ~ 1e6), is then stable; small motions still adapt
///   at the rate g mu_y |phi|^2, so the noise of a barely moving servo is not amplified.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum AdaptLaw {
    /// The paper's eq. adaptive as written (explicit Euler of the gradient law).
    #[default]
    Gradient,
    /// The normalised (implicit-Euler, NLMS) form of eq. adaptive.
    Normalised,
}

impl AdaptLaw {
    /// The name used in scenarios.
    pub fn as_str(self) -> &'static str {
        match self {
            AdaptLaw::Gradient => "gradient",
            AdaptLaw::Normalised => "normalised",
        }
    }
}

/// Gains of the composite adaptation law (eq. adaptive) plus two robustness terms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdaptGains {
    /// mu_e: weight of the tracking error e. Paper: 0.01.
    pub mu_e: f64,
    /// mu_y: weight of the image flow error. Paper: 0.2.
    pub mu_y: f64,
    /// Diagonal of Gamma_W^-1. Paper: 1 (identity).
    pub gamma_inv: f64,
    /// sigma-modification leakage (1/s) pulling weights towards their initial values; 0 is
    /// the paper's law. A robustness addition.
    pub leak: f64,
    /// Projection bound on the Frobenius norm of all weights of one network set; the
    /// estimate is scaled back onto this ball if it leaves it (keeps weights bounded with noisy
    /// flow). A robustness addition; infinite disables it.
    pub bound: f64,
    /// The update form (see [`AdaptLaw`]); the image networks use it, the shape predictor's
    /// J_s network always runs the plain gradient law.
    pub law: AdaptLaw,
}

/// The two image-Jacobian networks (eq. visJnn).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageJacobianNet {
    /// The shared basis theta(q).
    pub basis: RbfBasis,
    /// W_i, i in {0, 1} (image u and v rows), each 3 x xi stored row-major: `w[i][a * xi + j]`
    /// is the weight of neuron j for motor axis a.
    pub weights: [Vec<f64>; 2],
    /// The initial weights (the target of the leakage term).
    pub initial: [Vec<f64>; 2],
}

impl ImageJacobianNet {
    /// Networks whose estimate equals `initial_jn` (a normalised 2x3 Jacobian, see the module
    /// docs) everywhere: every neuron gets the same weights and the activations sum to 1.
    /// `None` starts from zero (no a-priori knowledge, as in the paper; needs exploration).
    pub fn new(basis: RbfBasis, initial_jn: Option<[[f64; 3]; 2]>) -> Self {
        let xi = basis.len();
        let j0 = initial_jn.unwrap_or([[0.0; 3]; 2]);
        let mk = |i: usize| -> Vec<f64> {
            let mut w = vec![0.0; 3 * xi];
            for a in 0..3 {
                let v = if j0[i][a].is_finite() { j0[i][a] } else { 0.0 };
                for j in 0..xi {
                    w[a * xi + j] = v;
                }
            }
            w
        };
        let weights = [mk(0), mk(1)];
        Self {
            basis,
            initial: weights.clone(),
            weights,
        }
    }

    /// Number of neurons xi.
    pub fn neurons(&self) -> usize {
        self.basis.len()
    }

    /// J_n(q') = [W_1 theta(q'), W_2 theta(q')]^T (eq. esti_visJnn), normalised units.
    pub fn jacobian(&self, q: [f64; 2]) -> Matrix2x3<f64> {
        let theta = self.basis.eval(q);
        self.jacobian_with(&theta)
    }

    /// J_n for precomputed activations `theta`.
    pub fn jacobian_with(&self, theta: &[f64]) -> Matrix2x3<f64> {
        let xi = self.neurons();
        let mut j = Matrix2x3::zeros();
        for i in 0..2 {
            for a in 0..3 {
                let row = &self.weights[i][a * xi..(a + 1) * xi];
                j[(i, a)] = row.iter().zip(theta).map(|(w, t)| w * t).sum();
            }
        }
        j
    }

    /// The image flow error ydot~ = ydot - J_n(q') u (eq. esti_visFlowE), normalised units.
    pub fn flow_error(&self, q: [f64; 2], u: [f64; 3], ydot_n: [f64; 2]) -> [f64; 2] {
        let p = self.jacobian(q) * Vector3::from(u);
        [ydot_n[0] - p[0], ydot_n[1] - p[1]]
    }

    /// One step of the composite adaptation law (eq. adaptive):
    /// W_i += dt Gamma_W^-1 (mu_e e_i + mu_y ydot~_i) u theta(q')^T / m^2, for each row i, which
    /// is eq. adaptive's Q(qdot) Theta(q) [mu_e e + mu_y ydot~] written per network, with
    /// m^2 = 1 for the paper's [`AdaptLaw::Gradient`] and m^2 = 1 + dt Gamma_W^-1 mu_y |u|^2
    /// |theta|^2 for [`AdaptLaw::Normalised`] (|phi|^2 = |u (x) theta|^2 = |u|^2 |theta|^2);
    /// then the leakage and the norm projection of [`AdaptGains`]. Non-finite inputs are
    /// ignored.
    pub fn adapt(
        &mut self,
        q: [f64; 2],
        u: [f64; 3],
        e_n: [f64; 2],
        flow_err_n: [f64; 2],
        g: &AdaptGains,
        dt: f64,
    ) {
        let all = u
            .iter()
            .chain(e_n.iter())
            .chain(flow_err_n.iter())
            .all(|v| v.is_finite());
        if !(all && dt > 0.0 && dt.is_finite()) {
            return;
        }
        let theta = self.basis.eval(q);
        let xi = self.neurons();
        let m2 = match g.law {
            AdaptLaw::Gradient => 1.0,
            AdaptLaw::Normalised => {
                let phi2 =
                    u.iter().map(|v| v * v).sum::<f64>() * theta.iter().map(|v| v * v).sum::<f64>();
                1.0 + g.gamma_inv * dt * g.mu_y * phi2
            }
        };
        for i in 0..2 {
            let s = g.gamma_inv * (g.mu_e * e_n[i] + g.mu_y * flow_err_n[i]) * dt / m2;
            for (a, &ua) in u.iter().enumerate() {
                for (j, &tj) in theta.iter().enumerate() {
                    let k = a * xi + j;
                    self.weights[i][k] +=
                        s * ua * tj - g.leak * dt * (self.weights[i][k] - self.initial[i][k]);
                }
            }
        }
        let norm = self.weight_norm();
        if g.bound.is_finite() && g.bound > 0.0 && norm > g.bound {
            let k = g.bound / norm;
            for w in self.weights.iter_mut() {
                w.iter_mut().for_each(|x| *x *= k);
            }
        }
    }

    /// Frobenius norm of all weights.
    pub fn weight_norm(&self) -> f64 {
        self.weights
            .iter()
            .flat_map(|w| w.iter())
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt()
    }
}

/// The guarded Moore-Penrose pseudo-inverse of a 2x3 Jacobian:
/// J^+ = sum_i sigma_i / (sigma_i^2 + rho^2) v_i u_i^T over the singular triplets, with the
/// damping rho^2 = max(0, sigma_min_ok^2 - sigma_i^2) active only for singular values below
/// `sigma_min_ok` (damped least squares near a singularity, exact pseudo-inverse elsewhere).
/// Returns zeros for a non-finite J.
pub fn pinv_guarded(j: &Matrix2x3<f64>, sigma_min_ok: f64) -> Matrix3x2<f64> {
    if !j.iter().all(|v| v.is_finite()) {
        return Matrix3x2::zeros();
    }
    // J^+ = J^T (J J^T)^-1 via the 2x2 eigen-decomposition of J J^T (symmetric, closed form),
    // each eigenvalue damped as above.
    let g: Matrix2<f64> = j * j.transpose();
    let (a, b, d) = (g[(0, 0)], g[(0, 1)], g[(1, 1)]);
    let tr = 0.5 * (a + d);
    let disc = (0.25 * (a - d).powi(2) + b * b).sqrt();
    let l1 = tr + disc;
    let l2 = (tr - disc).max(0.0);
    let v1 = if b.abs() > 1e-300 || (a - d).abs() > 1e-300 {
        let v = if b.abs() > 1e-300 {
            Vector2::new(l1 - d, b)
        } else if a >= d {
            Vector2::new(1.0, 0.0)
        } else {
            Vector2::new(0.0, 1.0)
        };
        v / v.norm()
    } else {
        Vector2::new(1.0, 0.0)
    };
    let v2 = Vector2::new(-v1[1], v1[0]);
    let s2 = sigma_min_ok.max(0.0).powi(2);
    let inv = |l: f64| {
        let rho2 = (s2 - l).max(0.0);
        let den = l + rho2;
        if den > 1e-300 {
            1.0 / den
        } else {
            0.0
        }
    };
    let ginv = v1 * v1.transpose() * inv(l1) + v2 * v2.transpose() * inv(l2);
    let p = j.transpose() * ginv;
    if p.iter().all(|v| v.is_finite()) {
        p
    } else {
        Matrix3x2::zeros()
    }
}

/// The smallest singular value of a 2x3 Jacobian.
pub fn sigma_min(j: &Matrix2x3<f64>) -> f64 {
    let g: Matrix2<f64> = j * j.transpose();
    let (a, b, d) = (g[(0, 0)], g[(0, 1)], g[(1, 1)]);
    let l2 = 0.5 * (a + d) - (0.25 * (a - d).powi(2) + b * b).sqrt();
    l2.max(0.0).sqrt()
}

/// The paper's velocity law qdot = -mu_c J^+ e (section II.C, after eq. adaptive), in
/// normalised units: returns u = -mu_c J_n^+ e_n (guarded pseudo-inverse, see
/// [`pinv_guarded`]).
pub fn velocity_law(j: &Matrix2x3<f64>, e_n: [f64; 2], mu_c: f64, sigma_min_ok: f64) -> [f64; 3] {
    let u = -mu_c * pinv_guarded(j, sigma_min_ok) * Vector2::from(e_n);
    [u[0], u[1], u[2]]
}

/// The velocity law with the insertion speed prescribed by the insertion policy: the deflection
/// speeds solve J' u' = -mu_c e_n - J_3 u3 in the least-squares sense (J' the two deflection
/// columns, J_3 the insertion column), so the image motion caused by the insertion is
/// compensated. Returns [u1, u2, u3].
pub fn velocity_law_with_insertion(
    j: &Matrix2x3<f64>,
    e_n: [f64; 2],
    mu_c: f64,
    u3: f64,
    sigma_min_ok: f64,
) -> [f64; 3] {
    let jd = Matrix2x3::new(j[(0, 0)], j[(0, 1)], 0.0, j[(1, 0)], j[(1, 1)], 0.0);
    let rhs = -mu_c * Vector2::from(e_n) - Vector2::new(j[(0, 2)], j[(1, 2)]) * u3;
    let u = pinv_guarded(&jd, sigma_min_ok) * rhs;
    [u[0], u[1], u3]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pinv_matches_analytic_for_full_rank() {
        let j = Matrix2x3::new(2.0, 0.0, 0.0, 0.0, 0.5, 0.0);
        let p = pinv_guarded(&j, 1e-3);
        assert!(
            (p[(0, 0)] - 0.5).abs() < 1e-12
                && (p[(1, 1)] - 2.0).abs() < 1e-12
                && p[(2, 0)].abs() < 1e-12
        );
        let j = Matrix2x3::new(1.0, 2.0, 0.3, -0.5, 1.0, 0.7);
        let p = pinv_guarded(&j, 1e-6);
        let i = j * p;
        assert!((i - Matrix2::identity()).norm() < 1e-10, "{i}");
    }

    #[test]
    fn pinv_is_bounded_near_singularity() {
        let j = Matrix2x3::new(1.0, 0.0, 0.0, 1e-9, 0.0, 0.0);
        let p = pinv_guarded(&j, 0.1);
        assert!(p.norm() < 10.0, "{p}");
        assert_eq!(pinv_guarded(&Matrix2x3::zeros(), 0.1), Matrix3x2::zeros());
        let mut nan = Matrix2x3::zeros();
        nan[(0, 0)] = f64::NAN;
        assert_eq!(pinv_guarded(&nan, 0.1), Matrix3x2::zeros());
    }

    #[test]
    fn initial_jacobian_is_reproduced_everywhere() {
        let b = RbfBasis::new(9, 0.6, [-1.0; 2], [1.0; 2]);
        let j0 = [[0.1, 0.9, -0.2], [1.1, 0.0, 0.3]];
        let net = ImageJacobianNet::new(b, Some(j0));
        for q in [[0.0, 0.0], [0.7, -0.4]] {
            let j = net.jacobian(q);
            for i in 0..2 {
                for a in 0..3 {
                    assert!((j[(i, a)] - j0[i][a]).abs() < 1e-12);
                }
            }
        }
    }

    /// The normalised law's a-posteriori flow error is the a-priori one divided by
    /// 1 + kappa |phi|^2 (the implicit-Euler / NLMS property), at any gain; the paper's
    /// gradient law overshoots (and reverses the error's sign) at the same gain.
    #[test]
    fn normalised_law_never_overshoots() {
        let b = RbfBasis::new(9, 0.6, [-1.0; 2], [1.0; 2]);
        let truth = Matrix2x3::new(0.3, -3.7, 0.1, 3.4, 0.2, -0.1);
        let q = [0.1, -0.2];
        let u = [1.0, -1.0, 0.3];
        let yd = truth * Vector3::from(u);
        let dt = 1.0 / 30.0;
        for (law, gamma) in [
            (AdaptLaw::Normalised, 30.0),
            (AdaptLaw::Normalised, 1e6),
            (AdaptLaw::Gradient, 1e3),
        ] {
            let g = AdaptGains {
                mu_e: 0.0,
                mu_y: 0.2,
                gamma_inv: gamma,
                leak: 0.0,
                bound: f64::INFINITY,
                law,
            };
            let mut net = ImageJacobianNet::new(b.clone(), None);
            let f0 = net.flow_error(q, u, [yd[0], yd[1]]);
            net.adapt(q, u, [0.0; 2], f0, &g, dt);
            let f1 = net.flow_error(q, u, [yd[0], yd[1]]);
            let theta2: f64 = b.eval(q).iter().map(|t| t * t).sum();
            let phi2 = u.iter().map(|v| v * v).sum::<f64>() * theta2;
            let k = gamma * dt * g.mu_y * phi2;
            for i in 0..2 {
                match law {
                    AdaptLaw::Normalised => {
                        let want = f0[i] / (1.0 + k);
                        assert!((f1[i] - want).abs() < 1e-9 * f0[i].abs(), "{law:?} {gamma}");
                    }
                    AdaptLaw::Gradient => {
                        // Explicit Euler: f1 = (1 - k) f0, with k > 2 here (divergent).
                        assert!(k > 2.0 && (f1[i] - (1.0 - k) * f0[i]).abs() < 1e-9 * f0[i].abs());
                    }
                }
            }
        }
    }

    /// Under a Lissajous dither like the navigator's exploration (amplitude 0.3), the
    /// normalised law with a large gain identifies a constant Jacobian within 20 % in 3 s; the
    /// paper's law at a gain it tolerates (30) is still far off.
    #[test]
    fn normalised_law_identifies_under_dither_where_the_gradient_law_is_slow() {
        let b = RbfBasis::new(9, 0.6, [-0.8; 2], [0.8; 2]);
        let truth = Matrix2x3::new(0.1, -3.7, 0.0, 3.4, 0.2, 0.0);
        let rel = |law: AdaptLaw, gamma: f64| {
            let g = AdaptGains {
                mu_e: 0.01,
                mu_y: 0.2,
                gamma_inv: gamma,
                leak: 0.0,
                bound: 100.0,
                law,
            };
            let mut net = ImageJacobianNet::new(b.clone(), None);
            let dt = 1.0 / 30.0;
            let mut q = [0.1, -0.05];
            for k in 0..90 {
                let t = k as f64 * dt;
                let ph = std::f64::consts::TAU * t / 2.0;
                let u = [0.3 * ph.sin(), 0.3 * (1.5 * ph).cos(), 0.0];
                let yd = truth * Vector3::from(u);
                let f = net.flow_error(q, u, [yd[0], yd[1]]);
                net.adapt(q, u, [0.0; 2], f, &g, dt);
                q[0] += u[0] * 1.5 * dt;
                q[1] += u[1] * 1.5 * dt;
            }
            let j = net.jacobian(q);
            let d = Matrix2::new(
                j[(0, 0)] - truth[(0, 0)],
                j[(0, 1)] - truth[(0, 1)],
                j[(1, 0)] - truth[(1, 0)],
                j[(1, 1)] - truth[(1, 1)],
            );
            d.norm() / truth.fixed_view::<2, 2>(0, 0).norm()
        };
        let slow = rel(AdaptLaw::Gradient, 30.0);
        let fast = rel(AdaptLaw::Normalised, 600.0);
        assert!(
            fast < 0.2 && slow > 0.5,
            "normalised {fast}, gradient {slow}"
        );
    }

    #[test]
    fn adaptation_reduces_flow_error_on_a_constant_jacobian() {
        let b = RbfBasis::new(9, 0.6, [-1.0; 2], [1.0; 2]);
        let mut net = ImageJacobianNet::new(b, None);
        let truth = Matrix2x3::new(0.0, 1.0, 0.2, 1.0, 0.0, -0.1);
        let g = AdaptGains {
            mu_e: 0.0,
            mu_y: 1.0,
            gamma_inv: 1.0,
            leak: 0.0,
            bound: f64::INFINITY,
            law: AdaptLaw::Gradient,
        };
        let q = [0.1, 0.2];
        let err0 = {
            let u = [1.0, 0.0, 0.0];
            let yd = truth * Vector3::from(u);
            let f = net.flow_error(q, u, [yd[0], yd[1]]);
            f[0].hypot(f[1])
        };
        for k in 0..4000 {
            let t = k as f64 * 0.01;
            let u = [t.sin(), (1.3 * t).cos(), 0.5 + 0.5 * (0.7 * t).sin()];
            let yd = truth * Vector3::from(u);
            let f = net.flow_error(q, u, [yd[0], yd[1]]);
            net.adapt(q, u, [0.0; 2], f, &g, 0.05);
        }
        let u = [1.0, 0.0, 0.0];
        let yd = truth * Vector3::from(u);
        let f = net.flow_error(q, u, [yd[0], yd[1]]);
        assert!(f[0].hypot(f[1]) < 0.02 * err0, "{f:?} vs {err0}");
    }
}
