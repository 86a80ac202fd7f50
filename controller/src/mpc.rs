//! The learning-based MPC (paper eq. visOpti with eq. visCons1, and the combined problem of
//! section III.C with eqs. fbgCons1-3), solved with clarabel as a sequence of QPs.
//!
//! ## Problem
//!
//! Decision variables: the normalised motor speeds u_k = qdot(t+k) / qdot_max, k = 0 .. Phi
//! (Phi + 1 stages, as the paper's sums run over k in {0, .., Phi}). With the predictions
//!
//! * y_n(t+k+1) = y_n(t+k) + J_n(q(t+k)) u_k dt (eq. visCons1, normalised image units, so the
//!   desired feature is y_d = 0 in error coordinates),
//! * q(t+k+1) = q(t+k) + qdot_max * u_k dt,
//! * E(t+k) from eqs. fbgCons1-3 ([`crate::shape_predict::EnergyModel`]),
//!
//! minimise, every term in mm^2 (the image error in millimetres on the sensor, e_mm = h e_n
//! with h = `image_half_width_mm`; the energy in J through E_s = `energy_scale_j`, the energy
//! change per step that costs as much as 1 mm of image error),
//!
//! sum_k eta_k |h e_n(t+k+1)|^2 + lambda_k ((E(t+k+1) - E(t+k)) / E_s)^2
//!   + rho_p (u3_k - u3_ref)^2 + rho_u |u'_k|^2 + rho_d |u_k - u_{k-1}|^2
//!
//! subject to 0 <= u3_k <= u3_max (qdot_3 >= 0 as in eq. visOpti; u3_max = q3dot_max / the
//! drive's limit), |u_{1,2}| <= 1 (speed limits) and the position limits of every axis along
//! the horizon. The first two terms are the paper's (eq. visOpti and section III.C). The
//! paper's cost never rewards insertion, so it needs one progress term: rho_p
//! (`progress_weight_mm2`) pulls u3 toward u3_ref (= u3_max in the default `optimised`
//! insertion mode: a deficit of the whole drive speed costs rho_p mm^2 per stage). It is the
//! same in the visual and the combined MPC, so the two differ only by the energy term. rho_u
//! and rho_d are regularisers (1e-6 mm^2 by default) that only keep the QP strictly convex.
//! With lambda_k = 0 the problem is eq. visOpti plus the progress term and the regularisers;
//! with rho_p at regularisation level too, it is visOpti (the tests check both).
//!
//! ## Sequential QP
//!
//! The predictions are nonlinear in U (J_n and J_s depend on q; E is quadratic in s_a and
//! piecewise quadratic in the insertion). Each QP linearises them about a nominal trajectory
//! U_bar: the Jacobians are evaluated along q_bar(t+k), the energies are replaced by their
//! first-order expansion E_bar_k + G_k (U - U_bar) (Gauss-Newton on the energy-flow term). The
//! first nominal is the previous step's solution shifted by one stage (the warm start); each
//! solution becomes the next nominal, until the change is below `sqp_tol` or `sqp_iters` QPs
//! have run. The default `sqp_iters = 1` is the real-time iteration scheme: one QP per control
//! step, so the sequence of QPs runs across steps, each linearised about the previous step's
//! solution (2 QPs per step roughly double the solve time; see `benches/mpc.rs`). clarabel is
//! an interior-point solver and takes no primal warm start; the warm start is the
//! linearisation point. The navigator keeps the clarabel solver between steps and only
//! overwrites its data while the QP's sparsity pattern stays the same ([`MpcWorkspace`]).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::{DMatrix, Matrix2x3, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::adaptive::ImageJacobianNet;
use crate::shape_predict::{EnergyModel, ShapeJacobianNet};

/// Parameters of the MPC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MpcParams {
    /// Phi, the horizon; Phi + 1 stages are optimised. Paper: 20.
    pub horizon: usize,
    /// eta_k = eta_scale / 2^k. Paper: 1.
    pub eta_scale: f64,
    /// lambda_k = lambda_scale / 2^(k+1). Paper: 1.
    pub lambda_scale: f64,
    /// E_s, the energy change per step (J) that costs as much as 1 mm of image error on the
    /// sensor. Default 1 mJ: eta_k and lambda_k applied to the image error in mm and the
    /// energy in mJ, the units the paper reports them in (Table I, Fig. 7).
    pub energy_scale_j: f64,
    /// h, the sensor's half-width in mm: e_mm = h e_n (1.2 mm, a 1/6-inch endoscope CMOS
    /// sensor 2.4 mm wide; the same conversion as the run metrics).
    pub image_half_width_mm: f64,
    /// rho_p, weight of the progress term (u3_k - u3_ref)^2, in mm^2 (ours: the paper's cost has
    /// no term that rewards insertion). The same in both MPCs.
    pub progress_weight_mm2: f64,
    /// rho_u, weight of the deflection effort, in mm^2 (regulariser only).
    pub effort_weight: f64,
    /// rho_d, weight of the speed change between stages, in mm^2 (regulariser only).
    pub smooth_weight: f64,
    /// tau, the servo's closed-loop time constant in s, or `None`. When set, rho_u and rho_d
    /// keep the ratio of `effort_weight` to `smooth_weight` and are rescaled at every solve to
    /// the current image Jacobian, so that the MPC, applied to its own model of one image mode,
    /// brings the image error to 1/e in tau ([`damping_weights`]). A damping fixed in mm^2 sets
    /// a loop gain proportional to the learned Jacobian's size; this one does not.
    pub servo_time_constant_s: Option<f64>,
    /// Most QPs per step.
    pub sqp_iters: usize,
    /// Stop the QP sequence when the largest change of u is below this.
    pub sqp_tol: f64,
    /// Interior-point iteration limit of one QP.
    pub solver_max_iter: u32,
    /// clarabel's absolute and relative gap and feasibility tolerances.
    pub solver_tol: f64,
    /// Whether clarabel equilibrates (rescales) the problem data.
    pub solver_equilibrate: bool,
}

impl Default for MpcParams {
    fn default() -> Self {
        Self {
            horizon: 20,
            eta_scale: 1.0,
            lambda_scale: 1.0,
            energy_scale_j: 1e-3,
            image_half_width_mm: 1.2,
            progress_weight_mm2: 1.0,
            effort_weight: 1e-6,
            smooth_weight: 1e-6,
            servo_time_constant_s: None,
            sqp_iters: 1,
            sqp_tol: 1e-3,
            solver_max_iter: 60,
            solver_tol: 1e-6,
            solver_equilibrate: true,
        }
    }
}

impl MpcParams {
    /// eta_k (paper section IV.A).
    pub fn eta(&self, k: usize) -> f64 {
        self.eta_scale / 2f64.powi(k as i32)
    }
    /// lambda_k (paper section IV.A).
    pub fn lambda(&self, k: usize) -> f64 {
        self.lambda_scale / 2f64.powi(k as i32 + 1)
    }
}

/// The shape side of the combined MPC.
#[derive(Debug, Clone, Copy)]
pub struct ShapeTerm<'a> {
    /// The shape Jacobian networks (eq. fbgCons1).
    pub net: &'a ShapeJacobianNet,
    /// The energy model (eqs. fbgCons2-3).
    pub energy: EnergyModel<'a>,
    /// The current active shape s_a(t) (length m_a).
    pub s_a: &'a [f64],
}

/// One MPC instance.
#[derive(Debug, Clone, Copy)]
pub struct MpcProblem<'a> {
    /// Prediction interval dt, in s.
    pub dt_s: f64,
    /// Current normalised error e_n(t).
    pub e_n: [f64; 2],
    /// Current motor position q(t).
    pub q: [f64; 3],
    /// Speed limits qdot_max (rad/s, rad/s, m/s), all positive.
    pub vmax: [f64; 3],
    /// Lower position limits.
    pub qmin: [f64; 3],
    /// Upper position limits.
    pub qmax: [f64; 3],
    /// u3_max in [0, 1]: the insertion bound as a fraction of qdot_max,3 (the drive's limit in
    /// the `optimised` mode, the policy's speed in the `shared-policy` mode).
    pub u3_max: f64,
    /// u3_ref in [0, u3_max]: the progress term's reference.
    pub u3_ref: f64,
    /// The previous command, normalised (for the smoothness term).
    pub u_prev: [f64; 3],
    /// The image Jacobian networks.
    pub image: &'a ImageJacobianNet,
    /// The energy term (planning); `None` or lambda_scale = 0 gives the visual MPC.
    pub shape: Option<ShapeTerm<'a>>,
}

/// What the MPC returns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MpcSolution {
    /// The optimal normalised speeds u_k, k = 0 .. Phi.
    pub u: Vec<[f64; 3]>,
    /// The paper's cost (image and energy-flow terms) at the solution, under the last
    /// linearisation.
    pub cost: f64,
    /// The image part of `cost`.
    pub image_cost: f64,
    /// The energy-flow part of `cost`.
    pub energy_cost: f64,
    /// Predicted e_n(t+k+1).
    pub predicted_e: Vec<[f64; 2]>,
    /// Predicted E(t+k), k = 0 .. Phi + 1, in J (the nonlinear prediction along the solution;
    /// empty without a shape term).
    pub predicted_energy_j: Vec<f64>,
    /// QPs solved.
    pub qps: usize,
    /// Interior-point iterations, all QPs together.
    pub iterations: u32,
}

impl MpcSolution {
    /// sum_k |E(t+k+1) - E(t+k)|, the predicted energy flow over the horizon, in J.
    pub fn energy_flow_j(&self) -> f64 {
        self.predicted_energy_j
            .windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .sum()
    }
}

/// Why the MPC failed (the navigator then falls back to the velocity law).
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum MpcError {
    /// Bad input (non-finite state, zero limits, empty horizon).
    #[error("mpc input: {0}")]
    Input(String),
    /// clarabel refused the problem data.
    #[error("mpc: clarabel setup failed: {0}")]
    Setup(String),
    /// clarabel ended without a solution.
    #[error("mpc: clarabel status {0}")]
    Status(String),
    /// The solution contains a NaN or infinity.
    #[error("mpc: non-finite solution")]
    NonFinite,
}

/// The nonlinear rollout of U: q(t+k), the Jacobians along it, e_n(t+k+1), s_a(t+k) and
/// E(t+k) with its gradients.
struct Rollout {
    jn: Vec<Matrix2x3<f64>>,
    e: Vec<[f64; 2]>,
    /// J_s(q'(t+k)) per stage (m_a x 2).
    js: Vec<DMatrix<f64>>,
    /// E(t+k), k = 0 .. N.
    energy: Vec<f64>,
    /// dE(t+k)/ds_a(t+i), i = 0 .. k, for k = 0 .. N (eq. fbgCons2 stacks the history).
    grad_hist: Vec<Vec<Vec<f64>>>,
    /// dE(t+k)/du3_j, j = 0 .. k-1, for k = 0 .. N (right derivative, by a difference).
    grad_u3: Vec<Vec<f64>>,
}

fn rollout(p: &MpcProblem, u: &[[f64; 3]], with_grad: bool) -> Rollout {
    let n = u.len();
    let mut q = p.q;
    let mut e = p.e_n;
    let mut out = Rollout {
        jn: Vec::with_capacity(n),
        e: Vec::with_capacity(n),
        js: Vec::new(),
        energy: Vec::new(),
        grad_hist: Vec::new(),
        grad_u3: Vec::new(),
    };
    let mut hist: Vec<Vec<f64>> = Vec::new();
    let mut bands: Vec<f64> = Vec::new();
    // The passive profile's energy at every whole shift the horizon's insertion can reach (one
    // pass over the profile each, instead of one per evaluation below).
    let table = p.shape.map(|sh| {
        let cells = n as f64 * p.vmax[2].abs() * p.dt_s / sh.energy.profile.ds_m;
        let reach = if cells.is_finite() {
            cells.ceil() as usize
        } else {
            0
        };
        sh.energy
            .passive_table((reach + 2).min(sh.energy.profile.cells.len()))
    });
    let table = table.as_ref();
    // E(t+k) from the stacked history, with its gradients when asked.
    let energy_at = |hist: &[Vec<f64>], bands: &[f64], model: &EnergyModel, out: &mut Rollout| {
        let refs: Vec<&[f64]> = hist.iter().map(|v| v.as_slice()).collect();
        if with_grad {
            let mut g = vec![vec![0.0; hist[0].len()]; hist.len()];
            let ek = model.energy_stacked_with(&refs, bands, Some(&mut g[..]), table);
            let h = 1e-7;
            let mut b = bands.to_vec();
            let du3: Vec<f64> = (0..bands.len())
                .map(|j| {
                    let keep = b[j];
                    b[j] = keep + h;
                    let ep = model.energy_stacked_with(&refs, &b, None, table);
                    b[j] = keep;
                    (ep - ek) / h * p.vmax[2] * p.dt_s
                })
                .collect();
            out.energy.push(ek);
            out.grad_hist.push(g);
            out.grad_u3.push(du3);
        } else {
            out.energy
                .push(model.energy_stacked_with(&refs, bands, None, table));
        }
    };
    if let Some(sh) = p.shape {
        hist.push(sh.s_a.to_vec());
        energy_at(&hist, &bands, &sh.energy, &mut out);
    }
    for uk in u {
        let j = p.image.jacobian([q[0], q[1]]);
        let dy = j * Vector3::from(*uk) * p.dt_s;
        e = [e[0] + dy[0], e[1] + dy[1]];
        out.jn.push(j);
        out.e.push(e);
        if let Some(sh) = p.shape {
            let js = sh.net.jacobian([q[0], q[1]]);
            let mut s_a = hist.last().cloned().unwrap_or_default();
            for (r, v) in s_a.iter_mut().enumerate() {
                *v += (js[(r, 0)] * uk[0] + js[(r, 1)] * uk[1]) * p.dt_s;
            }
            hist.push(s_a);
            bands.push(p.vmax[2] * uk[2].max(0.0) * p.dt_s);
            energy_at(&hist, &bands, &sh.energy, &mut out);
            out.js.push(js);
        }
        for a in 0..3 {
            q[a] += p.vmax[a] * uk[a] * p.dt_s;
        }
    }
    out
}

/// Solves the MPC. `warm` is the nominal trajectory to linearise about first (the previous
/// solution shifted by one stage; any length, padded with its last entry or with `fallback`).
/// Each QP gets a fresh clarabel solver (see [`solve_with`] to reuse one across calls).
pub fn solve(
    p: &MpcProblem,
    params: &MpcParams,
    warm: Option<&[[f64; 3]]>,
    fallback: [f64; 3],
) -> Result<MpcSolution, MpcError> {
    solve_with(&mut MpcWorkspace::fresh(), p, params, warm, fallback)
}

/// The clarabel solver kept between MPC solves ([`solve_with`]).
///
/// Building a solver costs as much as a fifth of its solve (problem checks, equilibration, the
/// AMD ordering and symbolic factorisation of the KKT matrix). The QPs of consecutive control
/// steps share their sparsity pattern as long as the same constraints are active in the
/// formulation (the energy term present or not, the same position limits in reach), so a
/// workspace keeps the last solver and overwrites its data (`update_data`) when the pattern
/// of P and A and the settings match; otherwise it builds a new one. The reused solver keeps
/// the equilibration (scaling) computed from the data it was built with, so its iterates, and
/// the solution within the solver tolerance, differ from a fresh solver's.
pub struct MpcWorkspace {
    reuse: bool,
    cached: Option<CachedSolver>,
    /// The last [`ScalarServo::multiplier`], with the tau and the loop it was computed for.
    damping: Option<(f64, ScalarServo, f64)>,
    /// Solvers built so far.
    pub builds: u64,
    /// QPs solved on a reused solver.
    pub reuses: u64,
}

struct CachedSolver {
    solver: DefaultSolver<f64>,
    p_colptr: Vec<usize>,
    p_rowval: Vec<usize>,
    a_colptr: Vec<usize>,
    a_rowval: Vec<usize>,
    a_rows: usize,
    settings_key: (u32, u64, bool),
}

impl Default for MpcWorkspace {
    /// A workspace that reuses its solver.
    fn default() -> Self {
        Self {
            reuse: true,
            cached: None,
            damping: None,
            builds: 0,
            reuses: 0,
        }
    }
}

impl std::fmt::Debug for MpcWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MpcWorkspace")
            .field("reuse", &self.reuse)
            .field("cached", &self.cached.is_some())
            .field("builds", &self.builds)
            .field("reuses", &self.reuses)
            .finish()
    }
}

impl MpcWorkspace {
    /// A workspace that never reuses a solver (every QP builds its own, as [`solve`] does).
    pub fn fresh() -> Self {
        Self {
            reuse: false,
            ..Self::default()
        }
    }

    /// Drops the kept solver (the next QP builds a new one, with a new equilibration).
    pub fn clear(&mut self) {
        self.cached = None;
    }
}

/// [`solve`] with the clarabel solver kept in `ws` between calls (see [`MpcWorkspace`]).
pub fn solve_with(
    ws: &mut MpcWorkspace,
    p: &MpcProblem,
    params: &MpcParams,
    warm: Option<&[[f64; 3]]>,
    fallback: [f64; 3],
) -> Result<MpcSolution, MpcError> {
    let n = params.horizon + 1;
    if params.horizon == 0 {
        return Err(MpcError::Input("horizon must be at least 1".into()));
    }
    let finite = p
        .e_n
        .iter()
        .chain(p.q.iter())
        .chain(p.u_prev.iter())
        .all(|v| v.is_finite())
        && p.dt_s.is_finite()
        && p.u3_ref.is_finite()
        && p.u3_max.is_finite();
    if !finite || p.dt_s <= 0.0 {
        return Err(MpcError::Input(
            "non-finite state or non-positive dt".into(),
        ));
    }
    if !p.vmax.iter().all(|v| v.is_finite() && *v > 0.0) {
        return Err(MpcError::Input(
            "speed limits must be positive and finite".into(),
        ));
    }
    let u3_max = p.u3_max.clamp(0.0, 1.0);
    let sanitize = |u: [f64; 3]| {
        [
            u[0].clamp(-1.0, 1.0),
            u[1].clamp(-1.0, 1.0),
            u[2].clamp(0.0, u3_max),
        ]
    };
    let mut nominal: Vec<[f64; 3]> = (0..n)
        .map(|k| {
            let w = warm
                .and_then(|w| w.get(k).or(w.last()))
                .copied()
                .unwrap_or(fallback);
            let w = if w.iter().all(|v| v.is_finite()) {
                w
            } else {
                fallback
            };
            sanitize(w)
        })
        .collect();
    let damped;
    let params = match params.servo_time_constant_s {
        Some(_) => {
            let j = p.image.jacobian([p.q[0], p.q[1]]);
            let (effort_weight, smooth_weight) = damping_weights(ws, params, p.dt_s, &j)?;
            damped = MpcParams {
                effort_weight,
                smooth_weight,
                ..params.clone()
            };
            &damped
        }
        None => params,
    };
    let shape = p.shape.filter(|_| params.lambda_scale > 0.0);
    let pp = MpcProblem { shape, ..*p };
    let mut iterations = 0u32;
    let mut qps = 0;
    for _ in 0..params.sqp_iters.max(1) {
        let (sol, it) = solve_qp(ws, &pp, params, &nominal, u3_max)?;
        iterations += it;
        qps += 1;
        let change = sol
            .iter()
            .zip(&nominal)
            .flat_map(|(a, b)| (0..3).map(move |i| (a[i] - b[i]).abs()))
            .fold(0.0, f64::max);
        nominal = sol;
        if change < params.sqp_tol {
            break;
        }
    }
    // Evaluate the paper's cost on the nonlinear rollout of the solution.
    let ro = rollout(&pp, &nominal, false);
    let h2 = params.image_half_width_mm * params.image_half_width_mm;
    let image_cost: f64 =
        ro.e.iter()
            .enumerate()
            .map(|(k, e)| params.eta(k) * h2 * (e[0] * e[0] + e[1] * e[1]))
            .sum();
    let energy_cost: f64 = ro
        .energy
        .windows(2)
        .enumerate()
        .map(|(k, w)| params.lambda(k) * ((w[1] - w[0]) / params.energy_scale_j).powi(2))
        .sum();
    let predicted_energy_j = if p.shape.is_some() && shape.is_none() {
        rollout(p, &nominal, false).energy
    } else {
        ro.energy.clone()
    };
    Ok(MpcSolution {
        u: nominal,
        cost: image_cost + energy_cost,
        image_cost,
        energy_cost,
        predicted_e: ro.e,
        predicted_energy_j,
        qps,
        iterations,
    })
}

/// One image mode of the MPC as a scalar loop: everything its closed loop depends on besides
/// the damping's scale (see [`damping_weights`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScalarServo {
    /// The prediction interval, s.
    pub dt_s: f64,
    /// Phi, the horizon.
    pub horizon: usize,
    /// eta_k = eta_scale / 2^k.
    pub eta_scale: f64,
    /// rho_u before scaling, mm^2 (only its ratio to `smooth_weight` matters).
    pub effort_weight: f64,
    /// rho_d before scaling, mm^2.
    pub smooth_weight: f64,
}

impl ScalarServo {
    /// The scalar loop of `params` at the prediction interval `dt_s`.
    pub fn of(params: &MpcParams, dt_s: f64) -> Self {
        Self {
            dt_s,
            horizon: params.horizon,
            eta_scale: params.eta_scale,
            effort_weight: params.effort_weight,
            smooth_weight: params.smooth_weight,
        }
    }

    /// The first move of the MPC with weights (x rho_u, x rho_d) and b = h = 1 on its own
    /// model: v_0 = -k_e e + k_u v_prev from the unconstrained optimum over the Phi + 1
    /// stages; returns (k_e, k_u), or `None` if the cost is not strictly convex.
    pub fn gains(&self, x: f64) -> Option<(f64, f64)> {
        let n = self.horizon + 1;
        let (ru, rd) = (x * self.effort_weight, x * self.smooth_weight);
        let mut hm = DMatrix::<f64>::zeros(n, n);
        let mut ge = nalgebra::DVector::<f64>::zeros(n);
        // e(k+1) = e0 + sum_{j<=k} v_j: d e(k+1) / d v_j = 1 for j <= k.
        for k in 0..n {
            let w = self.eta_scale / 2f64.powi(k as i32);
            for i in 0..=k {
                ge[i] += 2.0 * w;
                for j in 0..=k {
                    hm[(i, j)] += 2.0 * w;
                }
            }
        }
        for k in 0..n {
            hm[(k, k)] += 2.0 * ru + 2.0 * rd * if k + 1 < n { 2.0 } else { 1.0 };
            if k > 0 {
                hm[(k, k - 1)] -= 2.0 * rd;
                hm[(k - 1, k)] -= 2.0 * rd;
            }
        }
        let mut gu = nalgebra::DVector::<f64>::zeros(n);
        gu[0] = -2.0 * rd;
        let ch = hm.cholesky()?;
        Some((ch.solve(&ge)[0], -ch.solve(&gu)[0]))
    }

    /// The time constant (s) of the loop under the MPC with weights (x rho_u, x rho_d) and
    /// b = h = 1: e' = e + v_0 with v_0 from [`ScalarServo::gains`]; tau = -dt / ln
    /// |lambda|_max of that two-state loop.
    pub fn time_constant(&self, x: f64) -> f64 {
        let Some((k_e, k_u)) = self.gains(x) else {
            return f64::NAN;
        };
        // The loop on (e, v_prev): [[1 - k_e, k_u], [-k_e, k_u]], determinant k_u.
        let tr = 1.0 - k_e + k_u;
        let det = k_u;
        let disc = tr * tr - 4.0 * det;
        let r = if disc >= 0.0 {
            (tr.abs() + disc.sqrt()) / 2.0
        } else {
            det.abs().sqrt()
        };
        if r <= 0.0 {
            0.0
        } else if r >= 1.0 {
            f64::INFINITY
        } else {
            -self.dt_s / r.ln()
        }
    }

    /// x such that [`ScalarServo::time_constant`] is `tau_s` (bisection in log x; the time
    /// constant grows with the damping), or `None` if tau, dt or eta are not positive and
    /// finite or the weights are both zero.
    pub fn multiplier(&self, tau_s: f64) -> Option<f64> {
        let positive = |v: f64| v > 0.0 && v.is_finite();
        let weights_ok = self.effort_weight >= 0.0
            && self.smooth_weight >= 0.0
            && self.effort_weight + self.smooth_weight > 0.0;
        if !positive(tau_s) || !positive(self.dt_s) || !positive(self.eta_scale) || !weights_ok {
            return None;
        }
        let tau = |lx: f64| self.time_constant(lx.exp());
        let (mut lo, mut hi) = ((1e-9f64).ln(), (1e12f64).ln());
        if !(tau(lo) <= tau_s && tau(hi) >= tau_s) {
            return None;
        }
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if tau(mid) < tau_s {
                lo = mid;
            } else {
                hi = mid;
            }
            if hi - lo < 1e-12 {
                break;
            }
        }
        Some((0.5 * (lo + hi)).exp())
    }
}

/// The smallest weights rho_u, rho_d can take under `servo_time_constant_s`: regularisation,
/// so the QP stays strictly convex while the learned Jacobian is still zero.
const DAMPING_FLOOR_MM2: f64 = 1e-6;

/// rho_u and rho_d (mm^2) for `params.servo_time_constant_s` at the learned Jacobian `jn`
/// (normalised units, [`ImageJacobianNet::jacobian`]).
///
/// One image mode of the MPC is the scalar problem e(k+1) = e(k) + b u_k with b = sigma dt,
/// sigma the root mean square of the singular values of the deflection block (||J'||_F /
/// sqrt 2). Its cost sum eta_k h^2 e(k+1)^2 + rho_u u_k^2 + rho_d (u_k - u_{k-1})^2 is, in
/// v = b u, h^2 times the same problem with b = 1 and weights rho / (h^2 b^2): its closed loop
/// depends on rho / (h^2 sigma^2 dt^2) alone. So rho = x h^2 sigma^2 dt^2 (rho_u, rho_d) with
/// x from [`ScalarServo::multiplier`] (kept in `ws` while its inputs stay the same), floored at
/// regularisation level.
pub fn damping_weights(
    ws: &mut MpcWorkspace,
    params: &MpcParams,
    dt_s: f64,
    jn: &Matrix2x3<f64>,
) -> Result<(f64, f64), MpcError> {
    let Some(tau_s) = params.servo_time_constant_s else {
        return Ok((params.effort_weight, params.smooth_weight));
    };
    let servo = ScalarServo::of(params, dt_s);
    let x = match ws.damping {
        Some((t, sv, x)) if t == tau_s && sv == servo => x,
        _ => {
            let x = servo.multiplier(tau_s).ok_or_else(|| {
                MpcError::Input(format!(
                    "servo_time_constant_s = {tau_s} s cannot be met with dt = {dt_s} s and \
                     effort_weight = {}, smooth_weight = {} (tau must be positive and finite, \
                     and the weights nonnegative and not both zero)",
                    params.effort_weight, params.smooth_weight
                ))
            })?;
            ws.damping = Some((tau_s, servo, x));
            x
        }
    };
    let defl = jn.fixed_columns::<2>(0);
    let sigma2 = defl.norm_squared() / 2.0;
    let h2 = params.image_half_width_mm * params.image_half_width_mm;
    let m = x * h2 * sigma2 * dt_s * dt_s;
    Ok((
        (m * params.effort_weight).max(DAMPING_FLOOR_MM2),
        (m * params.smooth_weight).max(DAMPING_FLOOR_MM2),
    ))
}

/// One QP about `nominal`; returns the new U and the interior-point iterations.
fn solve_qp(
    ws: &mut MpcWorkspace,
    p: &MpcProblem,
    params: &MpcParams,
    nominal: &[[f64; 3]],
    u3_max: f64,
) -> Result<(Vec<[f64; 3]>, u32), MpcError> {
    let u3_ref = p.u3_ref.clamp(0.0, u3_max);
    let h2 = params.image_half_width_mm * params.image_half_width_mm;
    let n = nominal.len();
    let nv = 3 * n;
    let ro = rollout(p, nominal, true);
    let dt = p.dt_s;
    let mut hp = DMatrix::<f64>::zeros(nv, nv);
    let mut qv = vec![0.0; nv];

    // Image term: y_{k+1} = e0 + sum_{j<=k} B_j u_j, B_j = J_n(q_bar_j) dt.
    // Block (i, j) of P = 2 S_max(i,j) B_i^T B_j with S_m = sum_{k>=m} eta_k.
    let mut suffix = vec![0.0; n + 1];
    for k in (0..n).rev() {
        suffix[k] = suffix[k + 1] + params.eta(k) * h2;
    }
    let b: Vec<Matrix2x3<f64>> = ro.jn.iter().map(|j| j * dt).collect();
    for i in 0..n {
        for j in i..n {
            let blk = b[i].transpose() * b[j] * (2.0 * suffix[j]);
            for r in 0..3 {
                for c in 0..3 {
                    hp[(3 * i + r, 3 * j + c)] += blk[(r, c)];
                    if i != j {
                        hp[(3 * j + c, 3 * i + r)] += blk[(r, c)];
                    }
                }
            }
        }
        let g = b[i].transpose() * nalgebra::Vector2::from(p.e_n) * (2.0 * suffix[i]);
        for r in 0..3 {
            qv[3 * i + r] += g[r];
        }
    }

    // Energy-flow term, linearised: E_k = E_bar_k + G_k (U - U_bar).
    if p.shape.is_some() {
        // G_k[j] = dE(t+k+1)/du_j for j <= k: through every s_a(t+i), i > j, that eq.
        // fbgCons2 stacks into the shape (d s_a(t+i) / d u'_j = J_s(q_bar_j) dt), and through
        // the insertion bands (grad_u3).
        let mut gprev = vec![0.0; nv];
        for k in 0..n {
            let mut gk = vec![0.0; nv];
            let gh = &ro.grad_hist[k + 1];
            let m_a = gh.first().map_or(0, |g| g.len());
            let mut suffix = vec![0.0; m_a];
            for j in (0..=k).rev() {
                for (sv, g) in suffix.iter_mut().zip(&gh[j + 1]) {
                    *sv += g;
                }
                let js = &ro.js[j];
                let mut a0 = 0.0;
                let mut a1 = 0.0;
                for (r, g) in suffix.iter().enumerate() {
                    a0 += g * js[(r, 0)];
                    a1 += g * js[(r, 1)];
                }
                gk[3 * j] = a0 * dt;
                gk[3 * j + 1] = a1 * dt;
                gk[3 * j + 2] = ro.grad_u3[k + 1][j];
            }
            let w = params.lambda(k) / (params.energy_scale_j * params.energy_scale_j);
            let a: Vec<f64> = gk.iter().zip(&gprev).map(|(x, y)| x - y).collect();
            let d_bar = ro.energy[k + 1] - ro.energy[k];
            let au: f64 = a
                .iter()
                .zip(nominal.iter().flat_map(|u| u.iter()))
                .map(|(x, y)| x * y)
                .sum();
            let c = d_bar - au;
            for r in 0..nv {
                if a[r] == 0.0 {
                    continue;
                }
                qv[r] += 2.0 * w * c * a[r];
                for s in 0..nv {
                    hp[(r, s)] += 2.0 * w * a[r] * a[s];
                }
            }
            gprev = gk;
        }
    }

    // Progress, effort and smoothness.
    for k in 0..n {
        hp[(3 * k + 2, 3 * k + 2)] += 2.0 * params.progress_weight_mm2;
        qv[3 * k + 2] -= 2.0 * params.progress_weight_mm2 * u3_ref;
        for a in 0..2 {
            hp[(3 * k + a, 3 * k + a)] += 2.0 * params.effort_weight;
        }
        for a in 0..3 {
            let i = 3 * k + a;
            hp[(i, i)] += 2.0 * params.smooth_weight * if k + 1 < n { 2.0 } else { 1.0 };
            if k == 0 {
                qv[i] -= 2.0 * params.smooth_weight * p.u_prev[a];
            } else {
                hp[(i, i - 3)] -= 2.0 * params.smooth_weight;
                hp[(i - 3, i)] -= 2.0 * params.smooth_weight;
            }
        }
    }

    // Constraints A x + s = b, s >= 0.
    let mut ri = Vec::new();
    let mut ci = Vec::new();
    let mut vals = Vec::new();
    let mut bv = Vec::new();
    let mut row = 0usize;
    let mut push = |entries: &[(usize, f64)],
                    rhs: f64,
                    ri: &mut Vec<usize>,
                    ci: &mut Vec<usize>,
                    vals: &mut Vec<f64>,
                    bv: &mut Vec<f64>| {
        for &(c, v) in entries {
            ri.push(row);
            ci.push(c);
            vals.push(v);
        }
        bv.push(rhs);
        row += 1;
    };
    for k in 0..n {
        for a in 0..2 {
            push(
                &[(3 * k + a, 1.0)],
                1.0,
                &mut ri,
                &mut ci,
                &mut vals,
                &mut bv,
            );
            push(
                &[(3 * k + a, -1.0)],
                1.0,
                &mut ri,
                &mut ci,
                &mut vals,
                &mut bv,
            );
        }
        push(
            &[(3 * k + 2, 1.0)],
            u3_max,
            &mut ri,
            &mut ci,
            &mut vals,
            &mut bv,
        );
        push(
            &[(3 * k + 2, -1.0)],
            0.0,
            &mut ri,
            &mut ci,
            &mut vals,
            &mut bv,
        );
    }
    // Position limits, only on axes that can reach a limit within the horizon.
    for a in 0..3 {
        let step = p.vmax[a] * dt;
        let reach = step * n as f64;
        let up = (p.qmax[a] - p.q[a]).max(0.0);
        let lo = (p.qmin[a] - p.q[a]).min(0.0);
        if up < reach {
            for k in 0..n {
                let e: Vec<(usize, f64)> = (0..=k).map(|j| (3 * j + a, step)).collect();
                push(&e, up, &mut ri, &mut ci, &mut vals, &mut bv);
            }
        }
        if -lo < reach && a != 2 {
            for k in 0..n {
                let e: Vec<(usize, f64)> = (0..=k).map(|j| (3 * j + a, -step)).collect();
                push(&e, -lo, &mut ri, &mut ci, &mut vals, &mut bv);
            }
        }
    }
    let m = bv.len();
    let amat = CscMatrix::new_from_triplets(m, nv, ri, ci, vals);
    // Upper triangle of P.
    let mut pr = Vec::new();
    let mut pc = Vec::new();
    let mut pvals = Vec::new();
    for c in 0..nv {
        for r in 0..=c {
            let v = hp[(r, c)];
            if v != 0.0 || r == c {
                pr.push(r);
                pc.push(c);
                pvals.push(if v.is_finite() { v } else { f64::NAN });
            }
        }
    }
    if pvals.iter().any(|v| !v.is_finite())
        || qv.iter().any(|v| !v.is_finite())
        || bv.iter().any(|v| !v.is_finite())
    {
        return Err(MpcError::NonFinite);
    }
    let pmat = CscMatrix::new_from_triplets(nv, nv, pr, pc, pvals);
    let tol = if params.solver_tol.is_finite() && params.solver_tol > 0.0 {
        params.solver_tol
    } else {
        1e-7
    };
    let settings = DefaultSettings::<f64> {
        verbose: false,
        max_iter: params.solver_max_iter,
        presolve_enable: false,
        equilibrate_enable: params.solver_equilibrate,
        tol_gap_abs: tol,
        tol_gap_rel: tol,
        tol_feas: tol,
        tol_ktratio: tol.sqrt().min(1e-6),
        // No iterative refinement of the KKT solves: the QP is small, dense and well scaled,
        // so the regularised factorisation's directions are accurate enough; the termination
        // test still uses the true residuals. On the inputs of `benches/mpc.rs` the
        // interior-point iterations per step are unchanged, the solutions move by < 1.1e-6
        // and the solve takes about a third less time.
        iterative_refinement_enable: false,
        ..DefaultSettings::default()
    };
    let settings_key = (
        settings.max_iter,
        tol.to_bits(),
        settings.equilibrate_enable,
    );
    let same = |c: &CachedSolver| {
        c.settings_key == settings_key
            && c.a_rows == m
            && c.p_colptr == pmat.colptr
            && c.p_rowval == pmat.rowval
            && c.a_colptr == amat.colptr
            && c.a_rowval == amat.rowval
    };
    let mut cached = ws.cached.take().filter(|c| ws.reuse && same(c));
    let updated = match cached.as_mut() {
        Some(c) => c.solver.update_data(&pmat, &qv, &amat, &bv).is_ok(),
        None => false,
    };
    let mut c = if updated {
        ws.reuses += 1;
        cached.expect("updated implies cached")
    } else {
        let cones = [SupportedConeT::NonnegativeConeT(m)];
        let solver = DefaultSolver::new(&pmat, &qv, &amat, &bv, &cones, settings)
            .map_err(|e| MpcError::Setup(e.to_string()))?;
        ws.builds += 1;
        CachedSolver {
            solver,
            p_colptr: pmat.colptr.clone(),
            p_rowval: pmat.rowval.clone(),
            a_colptr: amat.colptr.clone(),
            a_rowval: amat.rowval.clone(),
            a_rows: m,
            settings_key,
        }
    };
    c.solver.solve();
    let st = c.solver.solution.status;
    if !matches!(st, SolverStatus::Solved | SolverStatus::AlmostSolved) {
        // A failed solve is retried on a fresh solver next time.
        return Err(MpcError::Status(format!("{st:?}")));
    }
    let x = &c.solver.solution.x;
    if x.len() != nv || x.iter().any(|v| !v.is_finite()) {
        return Err(MpcError::NonFinite);
    }
    // Interior-point solutions sit within tolerance of the bounds; snap them inside.
    let u: Vec<[f64; 3]> = (0..n)
        .map(|k| {
            [
                x[3 * k].clamp(-1.0, 1.0),
                x[3 * k + 1].clamp(-1.0, 1.0),
                x[3 * k + 2].clamp(0.0, u3_max),
            ]
        })
        .collect();
    let iterations = c.solver.solution.iterations;
    if ws.reuse {
        ws.cached = Some(c);
    }
    Ok((u, iterations))
}
