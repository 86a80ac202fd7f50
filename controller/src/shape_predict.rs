//! Shape and elastic-energy prediction for the shape planner (paper section III).
//!
//! ## The shape vector
//!
//! A [`ShapeEstimate`] (FBG reconstruction, arc length s from the proximal end) is resampled
//! onto a uniform grid of cells of length `ds` indexed **from the tip**: cell n covers the body
//! distance d in [n ds, (n + 1) ds) from the tip and carries c_n = [kappa_1, kappa_2, tau]
//! (1/m, 1/m, rad/m) at its centre. The first `n_active` cells are the active part s_a
//! (m_a = 3 n_active components), the rest the passive part.
//!
//! ## Predictions over the horizon (k = 0 .. Phi)
//!
//! * Active part, eq. fbgCons1: s_a(t+k+1) = s_a(t+k) + J_s(q'(t+k)) u'(t+k) dt, with J_s in
//!   R^{m_a x 2} given by m_a adaptive RBF networks ([`ShapeJacobianNet`], one per component,
//!   xi neurons each, the basis of [`crate::rbf`]), u' = q'dot / q'dot_max normalised.
//! * Follow-the-leader, eq. fbgCons2: after an insertion L(t+k) = sum of q3dot dt, the body
//!   cell at distance d from the tip takes the shape the body had at d - L. The passive cells
//!   with d - L inside the active part form s_f (m_f = L / ds cells, m_i = the cells inserted
//!   per step, m_o = m_a - m_i): they copy the proximal end of the (predicted) active part,
//!   exactly the shift matrix of eq. fbgCons2 for integer m_i, linearly interpolated for
//!   fractional ones.
//! * Passive part s_p: the state prediction of a per-cell Kalman filter ([`PassiveKalman`])
//!   whose transition is the same follow-the-leader shift by the measured insertion, with
//!   process noise for the tissue's deformation; over the horizon its prediction is the
//!   filtered shape shifted by L(t+k).
//! * Energy, eq. fbgCons3: E = sum over cells of 1/2 (EI(d) |kappa|^2 + GJ tau^2) ds, with EI of
//!   the cell's own body position (active or shaft) from the [`ElasticModel`].
//!
//! [`EnergyModel::energy`] returns E with its exact gradient with respect to s_a (through the
//! active cells and the follow-the-leader copies) and to L, which the MPC uses to linearise.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::adaptive::AdaptGains;
use crate::rbf::RbfBasis;
use crate::shape::{ElasticModel, ShapeEstimate};

/// The shape on the tip-indexed uniform grid, with the per-cell energy coefficients.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeProfile {
    /// Cell length ds, in metres.
    pub ds_m: f64,
    /// Number of active cells (the tip's `active_length / ds`).
    pub n_active: usize,
    /// [kappa_1 1/m, kappa_2 1/m, tau rad/m] per cell, cell 0 at the tip.
    pub cells: Vec<[f64; 3]>,
    /// 1/2 EI ds per cell, in J m (multiplies |kappa|^2).
    pub bend_coef: Vec<f64>,
    /// 1/2 GJ ds, in J m (multiplies tau^2).
    pub twist_coef: f64,
}

impl ShapeProfile {
    /// Resamples an estimate onto cells of length `ds_m` (linear interpolation of kappa and tau
    /// in s). `None` if the estimate has fewer than 2 nodes, non-increasing s, or is shorter
    /// than two cells. Non-finite values are read as 0.
    pub fn from_estimate(est: &ShapeEstimate, elastic: &ElasticModel, ds_m: f64) -> Option<Self> {
        let n = est.s_m.len();
        if n < 2 || est.kappa.len() != n || est.tau.len() != n || ds_m.is_nan() || ds_m <= 0.0 {
            return None;
        }
        if est.s_m.windows(2).any(|w| w[1] <= w[0]) || !est.s_m.iter().all(|s| s.is_finite()) {
            return None;
        }
        let s0 = est.s_m[0];
        let tip = est.s_m[n - 1];
        let len = tip - s0;
        let cells = (len / ds_m).floor() as usize;
        if cells < 2 {
            return None;
        }
        let active_s = est.s_m[est.active_start.min(n - 1)];
        let n_active = (((tip - active_s) / ds_m).round() as usize).clamp(1, cells - 1);
        let fin = |v: f64| if v.is_finite() { v } else { 0.0 };
        let mut out = Vec::with_capacity(cells);
        let mut bend = Vec::with_capacity(cells);
        let mut seg = n - 2;
        for c in 0..cells {
            let s = tip - (c as f64 + 0.5) * ds_m;
            while seg > 0 && est.s_m[seg] > s {
                seg -= 1;
            }
            let (sa, sb) = (est.s_m[seg], est.s_m[seg + 1]);
            let w = ((s - sa) / (sb - sa)).clamp(0.0, 1.0);
            let lerp = |a: f64, b: f64| fin(a) * (1.0 - w) + fin(b) * w;
            out.push([
                lerp(est.kappa[seg][0], est.kappa[seg + 1][0]),
                lerp(est.kappa[seg][1], est.kappa[seg + 1][1]),
                lerp(est.tau[seg], est.tau[seg + 1]),
            ]);
            // Stiffness of the body position: the active section is the distal n_active cells.
            let ei = if c < n_active {
                elastic.active_bending_stiffness_nm2
            } else {
                elastic.shaft_bending_stiffness_nm2
            };
            bend.push(0.5 * fin(ei) * ds_m);
        }
        Some(Self {
            ds_m,
            n_active,
            cells: out,
            bend_coef: bend,
            twist_coef: 0.5 * fin(elastic.torsional_stiffness_nm2) * ds_m,
        })
    }

    /// m_a = 3 n_active.
    pub fn m_a(&self) -> usize {
        3 * self.n_active
    }

    /// The active part s_a as a flat vector [kappa_1, kappa_2, tau] per cell, tip first.
    pub fn active_vec(&self) -> Vec<f64> {
        self.cells[..self.n_active]
            .iter()
            .flat_map(|c| c.iter().copied())
            .collect()
    }

    /// The elastic energy of the profile as it is (eq. fbgCons3 at k = 0), in J.
    pub fn energy(&self) -> f64 {
        self.cells
            .iter()
            .zip(&self.bend_coef)
            .map(|(c, b)| b * (c[0] * c[0] + c[1] * c[1]) + self.twist_coef * c[2] * c[2])
            .sum()
    }

    /// Whether another profile has the same grid (cell count, size and active cells).
    pub fn same_grid(&self, other: &ShapeProfile) -> bool {
        self.cells.len() == other.cells.len()
            && self.n_active == other.n_active
            && (self.ds_m - other.ds_m).abs() < 1e-12
    }
}

/// The block sizes of eq. fbgCons2 at one prediction step, in cells (fractional: the shift
/// is interpolated between cells).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FollowSizes {
    /// m_i: cells inserted during this step (q3dot dt / ds).
    pub m_i: f64,
    /// m_o = m_a - m_i, in cells of the active part (the distal cells that stay active).
    pub m_o: f64,
    /// m_f: cells of the follow-the-leader part s_f after this step (total insertion since t,
    /// capped by the passive length).
    pub m_f: f64,
}

impl FollowSizes {
    /// Sizes for a step inserting `step_m` after a total insertion `before_m` since time t, on
    /// a grid of `ds_m` cells with `n_active` active and `n_passive` passive cells.
    pub fn new(step_m: f64, before_m: f64, ds_m: f64, n_active: usize, n_passive: usize) -> Self {
        let m_i = (step_m.max(0.0) / ds_m).min(n_active as f64);
        let m_f = ((before_m.max(0.0) + step_m.max(0.0)) / ds_m).min(n_passive as f64);
        Self {
            m_i,
            m_o: n_active as f64 - m_i,
            m_f,
        }
    }
}

/// Shifts a tip-indexed profile by an insertion of `shift_m` (follow-the-leader, eq.
/// fbgCons2): cell n takes the value at cell position n - shift / ds (linear interpolation;
/// positions before the tip take the tip's value).
fn shifted_value(
    src: impl Fn(usize) -> [f64; 3],
    n: usize,
    shift_cells: f64,
    len: usize,
) -> ([f64; 3], usize, f64) {
    let f = n as f64 - shift_cells;
    if f <= 0.0 {
        return (src(0), 0, 0.0);
    }
    let i0 = (f.floor() as usize).min(len - 1);
    let w = f - i0 as f64;
    if i0 + 1 >= len {
        return (src(i0), i0, 0.0);
    }
    let (a, b) = (src(i0), src(i0 + 1));
    (
        [
            a[0] + w * (b[0] - a[0]),
            a[1] + w * (b[1] - a[1]),
            a[2] + w * (b[2] - a[2]),
        ],
        i0,
        w,
    )
}

/// The m_a adaptive networks of the shape Jacobian J_s(q') (eq. fbgCons1). Row r of J_s is
/// (W_r theta(q'))^T with W_r in R^{2 x xi}.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeJacobianNet {
    /// The basis theta(q').
    pub basis: RbfBasis,
    /// m_a, the number of networks (rows).
    pub m_a: usize,
    /// Weights, `w[(r * 2 + a) * xi + j]`: row r, deflection axis a, neuron j.
    pub weights: Vec<f64>,
}

impl ShapeJacobianNet {
    /// m_a networks starting at zero (the shape Jacobian is learned online, as in the paper).
    pub fn new(basis: RbfBasis, m_a: usize) -> Self {
        let xi = basis.len();
        Self {
            basis,
            m_a,
            weights: vec![0.0; m_a * 2 * xi],
        }
    }

    /// J_s(q') in R^{m_a x 2}, in shape units (1/m, rad/m) per second per unit of u'.
    pub fn jacobian(&self, q: [f64; 2]) -> DMatrix<f64> {
        let theta = self.basis.eval(q);
        let xi = theta.len();
        DMatrix::from_fn(self.m_a, 2, |r, a| {
            let w = &self.weights[(r * 2 + a) * xi..(r * 2 + a + 1) * xi];
            w.iter().zip(&theta).map(|(w, t)| w * t).sum()
        })
    }

    /// The shape flow prediction error sdot~_a = sdot_a - J_s(q') u' (the paper's Fig. 6
    /// quantity).
    pub fn flow_error(&self, q: [f64; 2], u: [f64; 2], sdot: &[f64]) -> Vec<f64> {
        let j = self.jacobian(q);
        (0..self.m_a)
            .map(|r| sdot.get(r).copied().unwrap_or(0.0) - j[(r, 0)] * u[0] - j[(r, 1)] * u[1])
            .collect()
    }

    /// One Euler step of the adaptation law, the shape analogue of eq. adaptive (no tracking
    /// term: the shape has no set-point): W_r += dt Gamma^-1 mu_y sdot~_r u' theta^T, then the
    /// leakage (towards 0) and norm projection of [`AdaptGains`].
    pub fn adapt(&mut self, q: [f64; 2], u: [f64; 2], flow_err: &[f64], g: &AdaptGains, dt: f64) {
        if !(dt > 0.0 && dt.is_finite())
            || flow_err.len() != self.m_a
            || !flow_err.iter().chain(u.iter()).all(|v| v.is_finite())
        {
            return;
        }
        let theta = self.basis.eval(q);
        let xi = theta.len();
        for (r, fe) in flow_err.iter().enumerate() {
            let s = g.gamma_inv * g.mu_y * fe * dt;
            for (a, &ua) in u.iter().enumerate() {
                for (j, t) in theta.iter().enumerate() {
                    let k = (r * 2 + a) * xi + j;
                    self.weights[k] += s * ua * t - g.leak * dt * self.weights[k];
                }
            }
        }
        let norm = self.weights.iter().map(|x| x * x).sum::<f64>().sqrt();
        if g.bound.is_finite() && g.bound > 0.0 && norm > g.bound {
            let k = g.bound / norm;
            self.weights.iter_mut().for_each(|x| *x *= k);
        }
    }
}

/// A per-cell Kalman filter of the whole profile with the follow-the-leader shift as its
/// transition (the "state prediction in the Kalman filter" of section III.B).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PassiveKalman {
    /// Filtered cells (tip first).
    pub x: Vec<[f64; 3]>,
    /// Variance per cell (same for the three components), in (1/m)^2.
    pub p: Vec<f64>,
    /// Process noise added per prediction, in (1/m)^2.
    pub process_var: f64,
    /// Measurement noise variance, in (1/m)^2.
    pub measurement_var: f64,
}

impl PassiveKalman {
    /// A filter initialised on a measured profile.
    pub fn new(profile: &ShapeProfile, process_var: f64, measurement_var: f64) -> Self {
        Self {
            x: profile.cells.clone(),
            p: vec![measurement_var; profile.cells.len()],
            process_var,
            measurement_var,
        }
    }

    /// The prediction step: shift by the insertion `shift_m` since the last update (eq.
    /// fbgCons2 as the transition) and add process noise.
    pub fn predict(&mut self, shift_m: f64, ds_m: f64) {
        let len = self.x.len();
        if len == 0 || !shift_m.is_finite() {
            return;
        }
        let sc = shift_m / ds_m;
        let old = self.x.clone();
        let oldp = self.p.clone();
        let src = |i: usize| old[i];
        for n in 0..len {
            let (v, i0, _) = shifted_value(src, n, sc, len);
            self.x[n] = v;
            self.p[n] = oldp[i0] + self.process_var;
        }
    }

    /// The update step with a measured profile (same grid).
    pub fn update(&mut self, z: &ShapeProfile) {
        for ((x, p), c) in self.x.iter_mut().zip(self.p.iter_mut()).zip(&z.cells) {
            let k = *p / (*p + self.measurement_var);
            for i in 0..3 {
                x[i] += k * (c[i] - x[i]);
            }
            *p *= 1.0 - k;
        }
    }
}

/// The energy predictor of eq. fbgCons3 over a filtered profile.
#[derive(Debug, Clone, Copy)]
pub struct EnergyModel<'a> {
    /// The current profile (energy coefficients, active size).
    pub profile: &'a ShapeProfile,
    /// The passive cells' Kalman estimate (tip first, whole profile).
    pub passive: &'a [[f64; 3]],
}

impl EnergyModel<'_> {
    /// E(s_a, L): the energy with active part `s_a` (length m_a) after an insertion L =
    /// `shift_m` during which the active shape stayed `s_a` (one band of eq. fbgCons2, see
    /// [`EnergyModel::energy_stacked`]), in J. If `grad_sa` is given (length m_a) it receives
    /// dE/ds_a; the second value returned is dE/dL (J/m, the right derivative).
    pub fn energy(&self, s_a: &[f64], shift_m: f64, grad_sa: Option<&mut [f64]>) -> (f64, f64) {
        let l = if shift_m.is_finite() {
            shift_m.max(0.0)
        } else {
            0.0
        };
        let hist = [s_a, s_a];
        let mut g = grad_sa.as_ref().map(|g| vec![vec![0.0; g.len()]; 2]);
        let e = self.energy_stacked(&hist, &[l], g.as_deref_mut());
        if let (Some(out), Some(g)) = (grad_sa, g) {
            for (r, v) in out.iter_mut().enumerate() {
                *v = g[0].get(r).copied().unwrap_or(0.0) + g[1].get(r).copied().unwrap_or(0.0);
            }
        }
        let h = 1e-7;
        let de_dl = (self.energy_stacked(&hist, &[l + h], None) - e) / h;
        (e, de_dl)
    }

    /// E(t+k+1) of eq. fbgCons3 from the whole predicted shape of eqs. fbgCons1-2, in J.
    ///
    /// `s_a_hist[i]` is the predicted active shape s_a(t+i), i = 0 .. k+1 (each of length m_a,
    /// tip first), and `inserted_m[i]` the insertion q3dot(t+i) dt during step i, i = 0 .. k.
    /// The passive body is the stack of eq. fbgCons2: proximal of the active part lies the
    /// band inserted during step k, holding the proximal `inserted_m[k]` of s_a(t+k), then the
    /// band of step k-1 holding the proximal `inserted_m[k-1]` of s_a(t+k-1), and so on (s_f);
    /// beyond them the Kalman estimate s_p(t) shifted by the total insertion. The curvature is
    /// piecewise constant per grid cell, and each energy cell sums the exact length of every
    /// piece it overlaps, so E is continuous and piecewise linear in each insertion (the
    /// first millimetres pushed into a bend cost energy at once, as they do).
    ///
    /// With `grad` (one vector of length m_a per entry of `s_a_hist`), `grad[i]` receives
    /// dE/ds_a(t+i).
    pub fn energy_stacked(
        &self,
        s_a_hist: &[&[f64]],
        inserted_m: &[f64],
        grad: Option<&mut [Vec<f64>]>,
    ) -> f64 {
        self.energy_stacked_with(s_a_hist, inserted_m, grad, None)
    }

    /// The energy of s_p, the Kalman estimate laid `shift` cells proximal of the active part
    /// (the last part of [`EnergyModel::energy_stacked`]), at every whole shift 0 ..=
    /// `max_shift_cells`, in J.
    ///
    /// Between two whole shifts this energy is exactly linear in the shift (each cell of s_p
    /// overlaps the same two grid cells, by lengths linear in the shift), so the table and a
    /// linear interpolation give it at any shift for the cost of one lookup instead of a pass
    /// over the whole profile. The MPC's rollout evaluates the stacked energy once per stage and
    /// once more per insertion band for its difference quotient, so without the table most of
    /// the controller's time went into re-laying the same passive profile.
    pub fn passive_table(&self, max_shift_cells: usize) -> PassiveTable {
        PassiveTable {
            energy_j: (0..=max_shift_cells)
                .map(|m| {
                    let mut e = 0.0;
                    self.add_passive_energy(m as f64, &mut e);
                    e
                })
                .collect(),
        }
    }

    /// Adds the energy of s_p laid `shift` cells proximal of the active part to `e`, in J
    /// (see [`EnergyModel::passive_table`]).
    fn add_passive_energy(&self, shift: f64, e: &mut f64) {
        let pr = self.profile;
        let na = pr.n_active;
        let len = pr.cells.len().min(self.passive.len());
        let mut s0 = na as f64;
        while s0 + shift < len as f64 && (s0 as usize) < len {
            let cell = s0.floor() as usize;
            let s1 = cell as f64 + 1.0;
            self.lay(
                s0 + shift,
                s1 + shift,
                self.passive[cell],
                None,
                e,
                &mut None,
            );
            s0 = s1;
        }
    }

    /// Lays the piece [d0, d1) (cell units from the tip) with value v over the energy cells,
    /// adding its energy to `e` and, with `src` = (history entry, active cell) and `grad`, its
    /// gradient.
    fn lay(
        &self,
        d0: f64,
        d1: f64,
        v: [f64; 3],
        src: Option<(usize, usize)>,
        e: &mut f64,
        grad: &mut Option<&mut [Vec<f64>]>,
    ) {
        let pr = self.profile;
        let len = pr.cells.len().min(self.passive.len());
        let mut a = d0;
        while a < d1 && (a as usize) < len {
            let n = a.floor() as usize;
            let b = d1.min(n as f64 + 1.0);
            let w = b - a;
            let c = [pr.bend_coef[n], pr.bend_coef[n], pr.twist_coef];
            *e += w * (c[0] * v[0] * v[0] + c[1] * v[1] * v[1] + c[2] * v[2] * v[2]);
            if let (Some((i, cell)), Some(g)) = (src, grad.as_deref_mut()) {
                for j in 0..3 {
                    g[i][3 * cell + j] += 2.0 * w * c[j] * v[j];
                }
            }
            a = b;
        }
    }

    /// [`EnergyModel::energy_stacked`], with the energy of s_p read from `passive` (made by
    /// [`EnergyModel::passive_table`] from this model) where the shift lies within it.
    pub fn energy_stacked_with(
        &self,
        s_a_hist: &[&[f64]],
        inserted_m: &[f64],
        mut grad: Option<&mut [Vec<f64>]>,
        passive: Option<&PassiveTable>,
    ) -> f64 {
        let pr = self.profile;
        let na = pr.n_active;
        let len = pr.cells.len().min(self.passive.len());
        if let Some(g) = grad.as_deref_mut() {
            g.iter_mut()
                .for_each(|v| v.iter_mut().for_each(|x| *x = 0.0));
        }
        let Some(last) = s_a_hist.last() else {
            return 0.0;
        };
        let k_last = s_a_hist.len() - 1;
        let active = |s: &[f64], c: usize| -> [f64; 3] {
            let c = c.min(na.saturating_sub(1));
            [
                s.get(3 * c).copied().unwrap_or(0.0),
                s.get(3 * c + 1).copied().unwrap_or(0.0),
                s.get(3 * c + 2).copied().unwrap_or(0.0),
            ]
        };
        let coef = |n: usize| [pr.bend_coef[n], pr.bend_coef[n], pr.twist_coef];
        let mut e = 0.0;
        for n in 0..na.min(len) {
            let v = active(last, n);
            let c = coef(n);
            e += c[0] * v[0] * v[0] + c[1] * v[1] * v[1] + c[2] * v[2] * v[2];
            if let Some(g) = grad.as_deref_mut() {
                for i in 0..3 {
                    g[k_last][3 * n + i] += 2.0 * c[i] * v[i];
                }
            }
        }
        // s_f: the bands, the most recent next to the active part.
        let mut pos = na as f64;
        for i in (0..inserted_m.len().min(s_a_hist.len())).rev() {
            let b = if inserted_m[i].is_finite() {
                inserted_m[i].max(0.0) / pr.ds_m
            } else {
                0.0
            };
            if b <= 0.0 {
                continue;
            }
            // Source [na - b, na) of s_a(t+i), split at its cell boundaries (a band longer than
            // the active part repeats the tip's cell beyond the tip).
            let start = na as f64 - b;
            let mut s0 = start;
            while s0 < na as f64 {
                let cell = if s0 < 0.0 { 0 } else { s0.floor() as usize };
                let s1 = if s0 < 0.0 {
                    0f64.min(na as f64)
                } else {
                    (cell as f64 + 1.0).min(na as f64)
                };
                let s1 = if s1 <= s0 { na as f64 } else { s1 };
                self.lay(
                    pos + (s0 - start),
                    pos + (s1 - start),
                    active(s_a_hist[i], cell),
                    Some((i, cell.min(na.saturating_sub(1)))),
                    &mut e,
                    &mut grad,
                );
                s0 = s1;
            }
            pos += b;
        }
        // s_p: the Kalman estimate, shifted by the total insertion.
        let shift = pos - na as f64;
        let m = shift.floor();
        match passive {
            Some(t) if m >= 0.0 && (m as usize) + 1 < t.energy_j.len() => {
                let (lo, hi) = (t.energy_j[m as usize], t.energy_j[m as usize + 1]);
                e += lo + (shift - m) * (hi - lo);
            }
            _ => self.add_passive_energy(shift, &mut e),
        }
        e
    }
}

/// The energy of the passive profile s_p at whole shifts (see [`EnergyModel::passive_table`]).
#[derive(Debug, Clone, PartialEq)]
pub struct PassiveTable {
    /// E_p at shifts of 0, 1, 2, ... cells, in J.
    pub energy_j: Vec<f64>,
}

/// Everything the shape side of the controller keeps between steps (plain data).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapePredictor {
    /// The latest measured profile.
    pub profile: ShapeProfile,
    /// The shape Jacobian networks.
    pub net: ShapeJacobianNet,
    /// The Kalman filter of the whole profile.
    pub kalman: PassiveKalman,
    /// Motor position [q1, q2, q3] at the latest shape.
    pub q_at: [f64; 3],
    /// Time of the latest shape, in nanoseconds.
    pub t_ns: u64,
}

/// What one shape observation produced (telemetry).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ShapeObservation {
    /// |sdot~_a|, the 2-norm of the shape flow prediction error (1/m/s), if a flow could be
    /// measured (two consecutive estimates on the same grid).
    pub flow_error_norm: Option<f64>,
    /// The measured energy of the profile (eq. fbgCons3 at k = 0), in J.
    pub energy_j: f64,
}

impl ShapePredictor {
    /// Starts on a first profile.
    pub fn new(
        profile: ShapeProfile,
        basis: RbfBasis,
        q: [f64; 3],
        t_ns: u64,
        process_var: f64,
        measurement_var: f64,
    ) -> Self {
        let net = ShapeJacobianNet::new(basis, profile.m_a());
        let kalman = PassiveKalman::new(&profile, process_var, measurement_var);
        Self {
            profile,
            net,
            kalman,
            q_at: q,
            t_ns,
        }
    }

    /// Takes a new measured profile at motor position `q` and time `t_ns`: measures the active
    /// shape flow, adapts J_s, runs the Kalman predict (shift by the measured insertion) and
    /// update. `vmax` converts q'dot to u'. A profile on another grid restarts the predictor
    /// (the networks too).
    pub fn observe(
        &mut self,
        profile: ShapeProfile,
        q: [f64; 3],
        t_ns: u64,
        vmax: [f64; 3],
        gains: &AdaptGains,
    ) -> ShapeObservation {
        let energy_j = profile.energy();
        if !profile.same_grid(&self.profile) {
            let basis = self.net.basis.clone();
            *self = Self::new(
                profile,
                basis,
                q,
                t_ns,
                self.kalman.process_var,
                self.kalman.measurement_var,
            );
            return ShapeObservation {
                flow_error_norm: None,
                energy_j,
            };
        }
        let mut flow_error_norm = None;
        if t_ns > self.t_ns {
            let dt = (t_ns - self.t_ns) as f64 * 1e-9;
            let old = self.profile.active_vec();
            let new = profile.active_vec();
            let sdot: Vec<f64> = new.iter().zip(&old).map(|(a, b)| (a - b) / dt).collect();
            let u = [
                (q[0] - self.q_at[0]) / dt / vmax[0].max(1e-12),
                (q[1] - self.q_at[1]) / dt / vmax[1].max(1e-12),
            ];
            let qm = [self.q_at[0], self.q_at[1]];
            let err = self.net.flow_error(qm, u, &sdot);
            flow_error_norm = Some(err.iter().map(|x| x * x).sum::<f64>().sqrt());
            self.net.adapt(qm, u, &err, gains, dt);
            self.kalman.predict(q[2] - self.q_at[2], profile.ds_m);
        }
        self.kalman.update(&profile);
        self.profile = profile;
        self.q_at = q;
        self.t_ns = t_ns;
        ShapeObservation {
            flow_error_norm,
            energy_j,
        }
    }

    /// The energy model for the MPC.
    pub fn model(&self) -> EnergyModel<'_> {
        EnergyModel {
            profile: &self.profile,
            passive: &self.kalman.x,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use endotwin_hal::Stamp;

    fn elastic() -> ElasticModel {
        ElasticModel {
            active_bending_stiffness_nm2: 0.01,
            shaft_bending_stiffness_nm2: 0.05,
            torsional_stiffness_nm2: 0.02,
            active_length_m: 0.1,
            sensed_length_m: 1.0,
        }
    }

    /// An estimate with nodes every 1 cm, constant curvature in the shaft, a bend in the active part.
    fn estimate(kshaft: f64, kact: f64) -> ShapeEstimate {
        let s: Vec<f64> = (0..=100).map(|i| i as f64 * 0.01).collect();
        let kappa = s
            .iter()
            .map(|&s| if s >= 0.9 { [kact, 0.0] } else { [kshaft, 0.0] })
            .collect();
        ShapeEstimate {
            stamp: Stamp::default(),
            s_m: s.clone(),
            kappa,
            tau: vec![0.0; s.len()],
            points_m: vec![[0.0; 3]; s.len()],
            active_start: 90,
            energy: Default::default(),
            degraded: false,
        }
    }

    #[test]
    fn profile_energy_matches_analytic() {
        let p = ShapeProfile::from_estimate(&estimate(2.0, 10.0), &elastic(), 0.01).unwrap();
        assert_eq!(p.cells.len(), 100);
        assert_eq!(p.n_active, 10);
        // 1/2 EI k^2 L: active 0.5*0.01*100*0.1 = 0.05, shaft 0.5*0.05*4*0.9 = 0.09 (the
        // cell straddling the boundary interpolates).
        let e = p.energy();
        assert!((e - 0.14).abs() < 0.015, "{e}");
    }

    #[test]
    fn follow_the_leader_moves_the_active_bend_into_the_shaft() {
        let p = ShapeProfile::from_estimate(&estimate(0.0, 10.0), &elastic(), 0.01).unwrap();
        let m = EnergyModel {
            profile: &p,
            passive: &p.cells,
        };
        let sa = p.active_vec();
        let (e0, _) = m.energy(&sa, 0.0, None);
        // Insert 5 cm: five passive cells copy the active bend kappa = 10 (shaft EI 0.05):
        // extra energy 0.5*0.05*100*0.05 = 0.125 J.
        let mut g = vec![0.0; sa.len()];
        let (e1, dl) = m.energy(&sa, 0.05, Some(&mut g));
        assert!((e1 - e0 - 0.125).abs() < 0.01, "{e0} {e1}");
        assert!(dl.is_finite());
        // Gradient check against finite differences.
        for r in [0usize, 3 * 9, 3 * 9 + 1] {
            let mut sp = sa.clone();
            sp[r] += 1e-6;
            let (ep, _) = m.energy(&sp, 0.05, None);
            assert!(
                ((ep - e1) / 1e-6 - g[r]).abs() < 1e-3,
                "row {r}: {} vs {}",
                (ep - e1) / 1e-6,
                g[r]
            );
        }
        // dE/dL against a central difference inside one interpolation segment.
        let (_, dl) = m.energy(&sa, 0.0525, None);
        let (ea, _) = m.energy(&sa, 0.0526, None);
        let (eb, _) = m.energy(&sa, 0.0524, None);
        let fd = (ea - eb) / 0.0002;
        assert!(
            (fd - dl).abs() < 1e-6 * fd.abs().max(1.0) + 1e-6,
            "{fd} vs {dl}"
        );
        assert!(
            dl > 0.0,
            "inserting into the bend region raises the energy: {dl}"
        );
    }

    /// eq. fbgCons2 by hand on a small grid: 8 cells of 1 cm, 3 active, kappa_1 only.
    #[test]
    fn stacked_follow_the_leader_matches_the_recursion_by_hand() {
        let (ca, cs) = (0.5 * 0.01 * 0.01, 0.5 * 0.05 * 0.01);
        let p = [0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        let prof = ShapeProfile {
            ds_m: 0.01,
            n_active: 3,
            cells: p.iter().map(|&v| [v, 0.0, 0.0]).collect(),
            bend_coef: vec![ca, ca, ca, cs, cs, cs, cs, cs],
            twist_coef: 0.0,
        };
        let passive: Vec<[f64; 3]> = prof.cells.clone();
        let m = EnergyModel {
            profile: &prof,
            passive: &passive,
        };
        let flat = |v: [f64; 3]| vec![v[0], 0.0, 0.0, v[1], 0.0, 0.0, v[2], 0.0, 0.0];
        let (a, b, c) = ([7.0, 8.0, 9.0], [10.0, 11.0, 12.0], [13.0, 14.0, 15.0]);
        let hist = [flat(a), flat(b), flat(c)];
        let refs: Vec<&[f64]> = hist.iter().map(|v| v.as_slice()).collect();
        // Step 0 inserts m_i = 1 cell, step 1 m_i = 2 cells. By the recursion:
        // s_f(t+1) = [a_2]; s_f(t+2) = [b_1, b_2, a_2] (cells 3, 4, 5), then s_p shifted by 3
        // cells (cells 6, 7 = p_3, p_4), the active part c.
        let mut g = vec![vec![0.0; 9]; 3];
        let e = m.energy_stacked(&refs, &[0.01, 0.02], Some(&mut g[..]));
        let want = ca * (c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
            + cs * (b[1] * b[1] + b[2] * b[2] + a[2] * a[2] + p[3] * p[3] + p[4] * p[4]);
        assert!((e - want).abs() < 1e-12, "{e} vs {want}");
        assert!(
            (g[1][3] - 2.0 * cs * b[1]).abs() < 1e-12
                && (g[0][6] - 2.0 * cs * a[2]).abs() < 1e-12
                && g[0][3] == 0.0
        );
        assert!((g[2][0] - 2.0 * ca * c[0]).abs() < 1e-12);
        // Half a cell: the band and every shifted passive cell count by their overlap.
        let e = m.energy_stacked(&refs[..2], &[0.005], None);
        let want = ca * (b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
            + cs * (0.5 * a[2] * a[2]
                + p[3] * p[3]
                + p[4] * p[4]
                + p[5] * p[5]
                + p[6] * p[6]
                + 0.5 * p[7] * p[7]);
        assert!((e - want).abs() < 1e-12, "{e} vs {want}");
    }

    #[test]
    fn the_passive_table_gives_the_stacked_energy_at_any_shift() {
        // A profile whose coefficients change from cell to cell (so a shift moves energy
        // between coefficients): with the table, E and its gradient equal the direct pass, at
        // fractional and whole shifts, and past the table's reach (the direct pass again).
        let n = 40;
        let coef: Vec<f64> = (0..n)
            .map(|i| 1e-4 * (1.0 + (i as f64 * 0.7).sin().abs()))
            .collect();
        let prof = ShapeProfile {
            ds_m: 0.002,
            n_active: 6,
            cells: (0..n)
                .map(|i| [(i as f64 * 0.3).cos(), (i as f64 * 0.2).sin(), 0.1])
                .collect(),
            bend_coef: coef,
            twist_coef: 3e-5,
        };
        let passive: Vec<[f64; 3]> = prof
            .cells
            .iter()
            .map(|c| [c[0] + 0.2, c[1], c[2]])
            .collect();
        let m = EnergyModel {
            profile: &prof,
            passive: &passive,
        };
        let table = m.passive_table(5);
        let hist: Vec<Vec<f64>> = (0..4)
            .map(|k| (0..18).map(|i| ((i + k) as f64 * 0.37).sin()).collect())
            .collect();
        let refs: Vec<&[f64]> = hist.iter().map(|v| v.as_slice()).collect();
        for bands in [
            vec![0.0, 0.0, 0.0],
            vec![0.0013, 0.0007, 0.0021],
            vec![0.002, 0.004, 0.002],
            vec![0.0031, 0.0, 0.00005],
            vec![0.004, 0.003, 0.005],
        ] {
            let mut g0 = vec![vec![0.0; 18]; 4];
            let mut g1 = g0.clone();
            let e0 = m.energy_stacked(&refs, &bands, Some(&mut g0[..]));
            let e1 = m.energy_stacked_with(&refs, &bands, Some(&mut g1[..]), Some(&table));
            assert!(
                (e0 - e1).abs() <= 1e-12 * e0.abs(),
                "{bands:?}: {e0} vs {e1}"
            );
            assert_eq!(g0, g1, "the gradient does not depend on the passive part");
        }
    }

    #[test]
    fn the_passive_energy_is_the_tables_at_whole_shifts_and_exactly_linear_between() {
        // A profile of the controller's size (500 cells of 2 mm, 60 active), coefficients and
        // passive values that change from cell to cell. Reference, written out independently of
        // `lay`: at shift k + f, passive cell c (c >= n_active) covers grid cell c + k by 1 - f
        // and c + k + 1 by f, and what falls beyond the profile is dropped. The direct pass
        // (`energy_stacked`) and the table (`energy_stacked_with`) must both give it, at whole
        // shifts and between, up to the profile's end and past it.
        let (n, na) = (500usize, 60usize);
        let prof = ShapeProfile {
            ds_m: 0.002,
            n_active: na,
            cells: vec![[0.0; 3]; n],
            bend_coef: (0..n)
                .map(|i| 1e-4 * (1.0 + 0.5 * (i as f64 * 0.13).sin()))
                .collect(),
            twist_coef: 3e-5,
        };
        let passive: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let x = i as f64;
                [
                    (x * 0.05).cos() * 3.0,
                    (x * 0.021).sin() * 2.0,
                    0.3 + 0.1 * (x * 0.4).cos(),
                ]
            })
            .collect();
        let m = EnergyModel {
            profile: &prof,
            passive: &passive,
        };
        let reference = |shift: f64| -> f64 {
            let k = shift.floor() as usize;
            let f = shift - k as f64;
            let mut e = 0.0;
            for (c, v) in passive.iter().enumerate().skip(na) {
                for (g, w) in [(c + k, 1.0 - f), (c + k + 1, f)] {
                    if g < n {
                        let cf = [prof.bend_coef[g], prof.bend_coef[g], prof.twist_coef];
                        e += w * (cf[0] * v[0] * v[0] + cf[1] * v[1] * v[1] + cf[2] * v[2] * v[2]);
                    }
                }
            }
            e
        };
        let max_shift = n - na + 3;
        let table = m.passive_table(max_shift);
        let e0 = reference(0.0);
        assert!(e0 > 0.0);
        // The active part and the bands carry zeros: only s_p has energy.
        let hist = [vec![0.0; 3 * na]];
        let refs: Vec<&[f64]> = hist.iter().map(|v| v.as_slice()).collect();
        let mut worst: f64 = 0.0;
        for k in 0..max_shift {
            // The table's entry at a whole shift is the reference there.
            let want = reference(k as f64);
            assert!(
                (table.energy_j[k] - want).abs() <= 1e-12 * e0,
                "shift {k}: table {} vs {want}",
                table.energy_j[k]
            );
            for f in [0.0, 1e-9, 0.03125, 0.25, 0.5, 0.618, 0.999, 1.0 - 1e-9] {
                let band = [(k as f64 + f) * prof.ds_m];
                let shift = band[0] / prof.ds_m;
                let want = reference(shift);
                let direct = m.energy_stacked(&refs, &band, None);
                let tabled = m.energy_stacked_with(&refs, &band, None, Some(&table));
                // The straight line between the table's two whole shifts.
                let lo = shift.floor() as usize;
                let line = if lo + 1 < table.energy_j.len() {
                    let t = shift - lo as f64;
                    table.energy_j[lo] + t * (table.energy_j[lo + 1] - table.energy_j[lo])
                } else {
                    want
                };
                for (what, v) in [("direct", direct), ("table", tabled), ("line", line)] {
                    let d = (v - want).abs() / e0;
                    worst = worst.max(d);
                    assert!(d <= 1e-12, "shift {shift}: {what} {v} vs {want}");
                }
            }
        }
        eprintln!("largest difference from the reference, relative to E(0): {worst:.1e}");
    }

    #[test]
    fn follow_sizes_of_eq_fbgcons2() {
        let f = FollowSizes::new(0.02, 0.03, 0.01, 12, 88);
        assert!(
            (f.m_i - 2.0).abs() < 1e-12
                && (f.m_o - 10.0).abs() < 1e-12
                && (f.m_f - 5.0).abs() < 1e-12
        );
        let f = FollowSizes::new(-1.0, 2.0, 0.01, 12, 88);
        assert_eq!((f.m_i, f.m_f), (0.0, 88.0));
    }

    #[test]
    fn kalman_prediction_follows_the_leader() {
        let p = ShapeProfile::from_estimate(&estimate(0.0, 10.0), &elastic(), 0.01).unwrap();
        let mut k = PassiveKalman::new(&p, 1e-4, 1e-2);
        k.predict(0.03, 0.01);
        // Cells 10..12 (just proximal of the active part) now carry the bend.
        assert!(
            (k.x[11][0] - 10.0).abs() < 1e-9 && k.x[14][0].abs() < 1e-9,
            "{:?}",
            &k.x[8..15]
        );
    }
}
