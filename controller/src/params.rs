//! Controller parameters, with the paper's defaults (section IV.A).

use serde::{Deserialize, Serialize};

/// Which navigation controller runs. Every output names it ([`ControlMethod::as_str`]).
///
/// The paper's two rows of Table I are `planning` (the combined MPC of section III.C) and its
/// "without planning" row, here `visual-mpc` (eq. visOpti, the same MPC with lambda_k = 0).
/// `velocity-law` is section II.C's adaptive law qdot = -mu_c J^+ e, which the paper presents
/// first as its vision-only controller. `blind` and `centroid` are the floor and the
/// classical reference of a benchmark (neither is in the paper). Each law is documented with
/// its equation in [`crate::laws`].
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, Default,
)]
#[serde(rename_all = "kebab-case")]
pub enum ControlMethod {
    /// Insertion only, tip held straight; no image in the loop.
    Blind,
    /// Classical lumen centring: steer toward the centroid of the darkest image region with a
    /// proportional gain; no depth network, no adaptation.
    Centroid,
    /// The paper's adaptive velocity law qdot = -mu_c J^+ e on all three axes (section II.C).
    VelocityLaw,
    /// The visual MPC of eq. visOpti (the paper's "without planning").
    #[serde(alias = "no-planning")]
    VisualMpc,
    /// The combined MPC with energy-motivated shape planning (section III.C).
    #[default]
    Planning,
}

/// The name the first two-method code used; `Method::NoPlanning` is [`ControlMethod::VisualMpc`].
pub type Method = ControlMethod;

#[allow(non_upper_case_globals)]
impl ControlMethod {
    /// Every method, in benchmark order (floor first).
    pub const ALL: [ControlMethod; 5] = [
        ControlMethod::Blind,
        ControlMethod::Centroid,
        ControlMethod::VelocityLaw,
        ControlMethod::VisualMpc,
        ControlMethod::Planning,
    ];

    /// The paper's "without planning" row: the visual MPC (the name `no-planning` is its alias).
    pub const NoPlanning: ControlMethod = ControlMethod::VisualMpc;

    /// The name used on the command line, in scenarios and in every output.
    pub const fn as_str(self) -> &'static str {
        match self {
            ControlMethod::Blind => "blind",
            ControlMethod::Centroid => "centroid",
            ControlMethod::VelocityLaw => "velocity-law",
            ControlMethod::VisualMpc => "visual-mpc",
            ControlMethod::Planning => "planning",
        }
    }

    /// Same as [`ControlMethod::as_str`].
    pub fn name(self) -> &'static str {
        self.as_str()
    }

    /// Whether the law is one of the paper's MPCs (eq. visOpti or the combined problem).
    pub fn is_mpc(self) -> bool {
        matches!(self, ControlMethod::VisualMpc | ControlMethod::Planning)
    }

    /// Whether the law uses the adaptive image Jacobian (and so explores while it is unusable).
    pub fn is_adaptive(self) -> bool {
        matches!(
            self,
            ControlMethod::VelocityLaw | ControlMethod::VisualMpc | ControlMethod::Planning
        )
    }
}

impl std::fmt::Display for ControlMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for ControlMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "no-planning" {
            return Ok(ControlMethod::VisualMpc);
        }
        ControlMethod::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = ControlMethod::ALL.iter().map(|m| m.as_str()).collect();
                format!(
                    "unknown method `{s}`, expected one of {} (or `no-planning` = `visual-mpc`)",
                    names.join(", ")
                )
            })
    }
}

/// When the exploration dither of the adaptive laws ends (zero initial weights).
///
/// Exploration always lasts while sigma_min of the learned deflection block is below
/// `explore_sigma` (the pseudo-inverse is unusable there). The question is what else must hold
/// before the servo takes over, because once it has converged it moves the motors by about
/// 1 % of their speed limit per step and eq. adaptive, whose rate scales with u^2, learns
/// almost nothing more: what exploration leaves is the Jacobian the servo keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ExploreStop {
    /// The first rule: stop as soon as sigma_min >= `explore_sigma`. An absolute threshold
    /// says the estimate is invertible, not that it is right: on the twin (Task 1) it stopped
    /// at t = 0.57 s with Ĵ at a tenth of the plant's gain (tests/image_jacobian.rs, issue 19).
    #[default]
    Sigma,
    /// Stop once the estimate has converged, measured on whole dither patterns. The dither
    /// u' = a [sin(2 pi t / T), cos(3 pi t / T)] (T = `explore_period_s`) repeats after 2 T.
    /// An adaptation fast enough to learn within a pattern also follows the pattern's phase:
    /// on the twin (Task 1, normalised law at Gamma_W^-1 = 600) Ĵ swings by about ±25 % around
    /// the plant's Jacobian with the dither (the scope lags the motors and the tendons have
    /// backlash, which a local linear fit over a fraction of a cycle turns into a rotating
    /// estimate). So the weights are averaged over blocks of T / 2, and at each block end the
    /// mean over the last pattern (4 blocks) is compared with the mean over the pattern
    /// before: exploration ends when their deflection blocks of Ĵ at the current q differ by
    /// less than `explore_tolerance` of the latest one's norm (a relative criterion,
    /// independent of the plant's gain and of units) and sigma_min >= `explore_sigma`. The
    /// networks then take the last pattern's mean weights (iterate averaging, Polyak-Ruppert:
    /// a fast gain for the transient, the average for the estimate; the average over a whole
    /// period cancels the periodic part of the swing). Exploration ends after `explore_max_s`
    /// in any case, with the current weights (an estimate that never settles must not hold
    /// insertion forever). It lasts at least two patterns (4 T) after it starts.
    Converged,
}

impl ExploreStop {
    /// The name used in scenarios.
    pub fn as_str(self) -> &'static str {
        match self {
            ExploreStop::Sigma => "sigma",
            ExploreStop::Converged => "converged",
        }
    }
}

/// Who decides the insertion speed q3dot. Its name appears in every output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum InsertionMode {
    /// The paper's: q3dot is a decision variable of the MPC (eq. visOpti, q3dot >= 0), bounded
    /// by q3dot_max = `insertion.max_speed_m_s`, with the one progress term
    /// `mpc.progress_weight_mm2` that both MPCs share; the velocity law inserts at its own
    /// -mu_c (J^+ e)_3 (clamped at 0). `blind` and `centroid` insert at the policy's speed.
    #[default]
    Optimised,
    /// Every method inserts at (at most) the shared [`InsertionPolicy`]'s speed, which the MPC
    /// also tracks (`mpc.progress_weight_mm2` then weighs the tracking): the comparison as
    /// first built, not the paper's.
    SharedPolicy,
}

impl InsertionMode {
    /// The name used in scenarios and outputs.
    pub fn as_str(self) -> &'static str {
        match self {
            InsertionMode::Optimised => "optimised",
            InsertionMode::SharedPolicy => "shared-policy",
        }
    }
}

impl std::str::FromStr for InsertionMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "optimised" => Ok(InsertionMode::Optimised),
            "shared-policy" => Ok(InsertionMode::SharedPolicy),
            other => Err(format!(
                "unknown insertion mode `{other}`, expected `optimised` or `shared-policy`"
            )),
        }
    }
}

/// How fast q3 advances while the lumen is being centred (the paper leaves this open).
///
/// The insertion speed is `max_speed_m_s * g(|e|)` where `|e|` is the normalised image error
/// (fraction of the image half-width) and g falls linearly from 1 at `|e| <= centred_error` to
/// 0 at `|e| >= stop_error`. Insertion stops (speed 0) when the lumen is lost, and, with
/// `require_jacobian`, while the learned image Jacobian of the deflection axes is still
/// near-singular (the controller is exploring and cannot yet steer). The same policy is used
/// by both methods: the velocity law inserts at this speed; the MPC may insert slower (this
/// speed is its upper bound and the reference it tracks), never faster and never backwards.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InsertionPolicy {
    /// Insertion speed when the lumen is centred, in m/s.
    pub max_speed_m_s: f64,
    /// Normalised image error below which insertion runs at full speed.
    pub centred_error: f64,
    /// Normalised image error above which insertion stops.
    pub stop_error: f64,
    /// Hold insertion while the controller explores (sigma_min of the learned deflection
    /// Jacobian below `NavigatorParams::explore_sigma`, and with the `converged` rule until
    /// the estimate has settled; see [`ExploreStop`]).
    pub require_jacobian: bool,
}

impl Default for InsertionPolicy {
    fn default() -> Self {
        Self {
            max_speed_m_s: 0.01,
            centred_error: 0.15,
            stop_error: 0.5,
            require_jacobian: true,
        }
    }
}

/// All controller parameters. Defaults are the paper's (section IV.A) where it gives them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NavigatorParams {
    /// The controller (see [`ControlMethod`]).
    pub method: ControlMethod,
    /// Who decides the insertion speed (see [`InsertionMode`]).
    pub insertion_mode: InsertionMode,
    /// mu_e: weight of the tracking error in the adaptation law (eq. adaptive). Paper: 0.01.
    pub mu_e: f64,
    /// mu_y: weight of the image flow error in the adaptation law (eq. adaptive). Paper: 0.2.
    pub mu_y: f64,
    /// Diagonal of Gamma_W^-1, the adaptation gain (eq. adaptive). Paper: identity (1.0).
    pub gamma_w_inv: f64,
    /// The form of eq. adaptive's update (see [`crate::adaptive::AdaptLaw`]): the paper's
    /// `gradient` (the default) or `normalised` (stable at any gain; with `explore_stop =
    /// "converged"` it identifies the twin's Jacobian within 20 %, tests/image_jacobian.rs, but
    /// the MPCs' damping was set against the old, small estimate and the closed loop chatters
    /// with it: opt-in until that is re-derived, docs/paper-map.md).
    pub adapt_law: crate::adaptive::AdaptLaw,
    /// Diagonal of Gamma_W^-1 while the servo runs (no exploration under way), `None` =
    /// `gamma_w_inv` throughout. Exploration identifies the Jacobian at `gamma_w_inv`; the
    /// servo then only needs to follow its slow change along the colon. A servo at rest moves
    /// its motors within the tendons' dead band (backlash 0.03 rad of motor angle on the
    /// twin, steps of about 0.001 rad): the feature does not follow, the flow error is -Ĵ u,
    /// and a fast law shrinks Ĵ toward zero. On the twin (Task 1) the normalised law at 600
    /// lost q1 -> v from 146 to 11 px/rad within 3.5 s of servoing (tests/image_jacobian.rs).
    pub gamma_w_inv_servo: Option<f64>,
    /// Gamma^-1 of the shape predictor's J_s networks (section III.B), `None` = `gamma_w_inv`
    /// (as before this field existed). The paper's Gamma_W is the image networks' gain; a
    /// scenario that raises `gamma_w_inv` for the normalised law keeps the shape gain here.
    pub shape_gamma_inv: Option<f64>,
    /// xi: RBF neurons per network. Paper: 9.
    pub neurons: usize,
    /// mu_c: gain of the velocity law qdot = -mu_c J_c^+ e.
    pub mu_c: f64,
    /// The insertion policy: its `max_speed_m_s` is q3dot_max, the MPC's bound on insertion
    /// in every mode; its error ramp sets the speed of `blind`/`centroid` and, in the
    /// `shared-policy` mode, of every method.
    pub insertion: InsertionPolicy,
    /// k_p, the proportional gain of the `centroid` law, in normalised deflection speed per
    /// normalised image error (1/s at unit speed limit).
    pub centroid_gain: f64,
    /// The fixed image Jacobian the `centroid` law inverts (deflection columns only, rows
    /// image u, v; normalised units as `initial_jacobian`): the classical calibration of the
    /// tendon planes against the camera axes.
    pub centroid_jacobian: [[f64; 2]; 2],
    /// k_s, the gain that holds the tip straight in the `blind` law (1/s): u' = -k_s q' / q'dot_max.
    pub blind_straighten_gain: f64,
    /// Initial image Jacobian estimate in normalised units (rows: image u, v; columns: q1, q2,
    /// q3): image half-widths per second at full motor speed, i.e. J_n with
    /// ydot / (W/2) = J_n (qdot / qdot_max). `None` = zero weights (the paper's "no a-priori
    /// identification"); the controller then explores (see `explore_amplitude`) until the
    /// learned deflection Jacobian is usable. The physical Jacobian J_c (px/rad, px/m) relates
    /// as J_c = (W/2) J_n / qdot_max per column.
    pub initial_jacobian: Option<[[f64; 3]; 2]>,
    /// Width sigma of the Gaussian RBFs in normalised motor coordinates (centres on the 3 x 3
    /// grid {-1, 0, 1}^2 over the box +-`rbf_half_range_rad`; see `rbf.rs`).
    pub rbf_width: f64,
    /// Half-width of the q1, q2 box the RBF centres span, in rad (clamped to the motor
    /// limits). The basis covers the range the tip uses, not the pulleys' whole range: on the
    /// README's Task 1-3 runs q1, q2 stayed within +-0.5 rad (issue 19), where a 3 x 3 grid
    /// over +-2.5 rad leaves the centre neuron alone and J(q) nearly constant.
    pub rbf_half_range_rad: f64,
    /// Leakage (1/s) of the adaptation law towards the initial weights (0 = the paper's law).
    pub weight_leak: f64,
    /// Bound on the Frobenius norm of each network set's weights (projection; robustness).
    pub weight_bound: f64,
    /// Singular-value floor of the guarded pseudo-inverse (normalised units, 1/s): below it the
    /// inverse is damped (damped least squares).
    pub pinv_sigma_min: f64,
    /// sigma_min of the learned deflection Jacobian below which the controller explores.
    pub explore_sigma: f64,
    /// Exploration amplitude, as a fraction of the deflection speed limits.
    pub explore_amplitude: f64,
    /// Exploration period (a deterministic Lissajous dither of q1, q2), in s.
    pub explore_period_s: f64,
    /// When exploration ends (see [`ExploreStop`]).
    pub explore_stop: ExploreStop,
    /// `converged`: the largest relative change between the learned deflection Jacobian
    /// averaged over the last dither pattern (2 `explore_period_s`) and over the pattern
    /// before at which exploration ends (dimensionless). 0.1: half the 20 % accuracy the
    /// twin's Jacobian test asks of the estimate.
    pub explore_tolerance: f64,
    /// `converged`: exploration ends after this long even if the estimate still changes
    /// (provided sigma_min >= `explore_sigma`), in s.
    pub explore_max_s: f64,
    /// Explore again when the learned estimate collapses (sigma_min under `explore_sigma`)
    /// after an exploration has ended or the initial Jacobian was found invertible. Off by
    /// default: a re-exploration holds insertion and dithers the deflection, and an estimate
    /// that collapses once learned mostly means a tip held by the wall (a narrow anal canal,
    /// a fold), whose true image Jacobian is small. The dither then presses the tip into the
    /// wall; on the benchmark's anatomies that caused most of the stops at the anorectal
    /// junction (docs/benchmark.md). Without it the guarded pseudo-inverse
    /// (`pinv_sigma_min`) damps the near-singular estimate and the adaptation goes on from
    /// the servo's own motion.
    pub explore_again: bool,
    /// Prediction interval dt of the MPC when the step period is unknown (first step), in s.
    pub default_dt_s: f64,
    /// Shape grid cell length for the shape predictor, in m. 2 mm: finer than the insertion
    /// of a few control steps (10 mm/s at 30 Hz is 0.33 mm a step, 7 mm over the horizon), so
    /// the follow-the-leader bands of eq. fbgCons2 resolve the horizon's insertion.
    pub shape_cell_m: f64,
    /// Kalman process variance per shape prediction, in (1/m)^2.
    pub shape_process_var: f64,
    /// Kalman measurement variance of the FBG curvature, in (1/m)^2.
    pub shape_measurement_var: f64,
    /// The MPC (horizon Phi, weights eta_k and lambda_k, our regularisers, solver settings).
    pub mpc: crate::mpc::MpcParams,
    /// Region-of-interest extraction.
    pub roi: crate::roi::RoiParams,
    /// Loop reduction (beyond the paper; off by default): withdraw the shaft when the FBG
    /// follow-the-leader detector sees it loop ([`crate::reduction`]).
    pub reduction: crate::reduction::ReductionParams,
    /// The held-tip guard (beyond the paper; off by default): no deeper deflection while the
    /// FBG shows the bending section not following its tendons ([`crate::held_tip`]).
    pub held_tip: crate::held_tip::HeldTipParams,
}

impl Default for NavigatorParams {
    fn default() -> Self {
        Self {
            method: ControlMethod::Planning,
            insertion_mode: InsertionMode::Optimised,
            mu_e: 0.01,
            mu_y: 0.2,
            gamma_w_inv: 1.0,
            adapt_law: crate::adaptive::AdaptLaw::Gradient,
            shape_gamma_inv: None,
            gamma_w_inv_servo: None,
            neurons: 9,
            mu_c: 1.0,
            insertion: InsertionPolicy::default(),
            centroid_gain: 1.0,
            // The twin's calibration (Task 1, tests/image_jacobian.rs: finite differences of the
            // ROI centroid, mean of 5 states): du/dq2 = -156 px/rad, dv/dq1 = +147 px/rad, the
            // cross terms under 8 %; normalised by q'max / (W/2) = 1.5 / 64. The former
            // [[0, 1], [1, 0]] had u's sign wrong (positive feedback on u: the tip went to the
            // wall within 1.1 s). A robot calibrates its own the same way.
            centroid_jacobian: [[0.0, -3.7], [3.4, 0.0]],
            blind_straighten_gain: 2.0,
            initial_jacobian: None,
            rbf_width: 0.6,
            rbf_half_range_rad: 0.8,
            weight_leak: 0.0,
            weight_bound: 100.0,
            pinv_sigma_min: 0.05,
            explore_sigma: 0.15,
            explore_amplitude: 0.3,
            explore_period_s: 2.0,
            explore_stop: ExploreStop::Sigma,
            explore_tolerance: 0.1,
            explore_max_s: 20.0,
            explore_again: false,
            default_dt_s: 1.0 / 30.0,
            shape_cell_m: 0.002,
            shape_process_var: 1e-2,
            shape_measurement_var: 0.25,
            mpc: crate::mpc::MpcParams::default(),
            roi: crate::roi::RoiParams::default(),
            reduction: crate::reduction::ReductionParams::default(),
            held_tip: crate::held_tip::HeldTipParams::default(),
        }
    }
}

impl NavigatorParams {
    /// The MPC's parameters.
    pub fn mpc(&self) -> crate::mpc::MpcParams {
        self.mpc.clone()
    }

    /// The adaptation gains (eq. adaptive).
    pub fn gains(&self) -> crate::adaptive::AdaptGains {
        crate::adaptive::AdaptGains {
            mu_e: self.mu_e,
            mu_y: self.mu_y,
            gamma_inv: self.gamma_w_inv,
            leak: self.weight_leak,
            bound: self.weight_bound,
            law: self.adapt_law,
        }
    }

    /// The image networks' gains while the servo runs: [`NavigatorParams::gains`] with
    /// `gamma_w_inv_servo` (if set).
    pub fn servo_gains(&self) -> crate::adaptive::AdaptGains {
        crate::adaptive::AdaptGains {
            gamma_inv: self.gamma_w_inv_servo.unwrap_or(self.gamma_w_inv),
            ..self.gains()
        }
    }

    /// The gains of the shape predictor's J_s adaptation: those of [`NavigatorParams::gains`]
    /// with `shape_gamma_inv` (if set) and the plain gradient law.
    pub fn shape_gains(&self) -> crate::adaptive::AdaptGains {
        crate::adaptive::AdaptGains {
            gamma_inv: self.shape_gamma_inv.unwrap_or(self.gamma_w_inv),
            law: crate::adaptive::AdaptLaw::Gradient,
            ..self.gains()
        }
    }

    /// eta_k = eta_scale / 2^k (paper section IV.A).
    pub fn eta(&self, k: usize) -> f64 {
        self.mpc.eta(k)
    }

    /// lambda_k = lambda_scale / 2^(k+1) (paper section IV.A).
    pub fn lambda(&self, k: usize) -> f64 {
        self.mpc.lambda(k)
    }

    /// Checks ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!(
                    "controller.{name} must be positive and finite, got {v}"
                ))
            }
        };
        pos("mu_e", self.mu_e)?;
        pos("mu_y", self.mu_y)?;
        pos("gamma_w_inv", self.gamma_w_inv)?;
        pos("mu_c", self.mu_c)?;
        pos("rbf_width", self.rbf_width)?;
        pos("rbf_half_range_rad", self.rbf_half_range_rad)?;
        pos("weight_bound", self.weight_bound)?;
        pos("pinv_sigma_min", self.pinv_sigma_min)?;
        pos("explore_period_s", self.explore_period_s)?;
        pos("explore_tolerance", self.explore_tolerance)?;
        pos("explore_max_s", self.explore_max_s)?;
        if let Some(g) = self.shape_gamma_inv {
            pos("shape_gamma_inv", g)?;
        }
        if let Some(g) = self.gamma_w_inv_servo {
            pos("gamma_w_inv_servo", g)?;
        }
        pos("default_dt_s", self.default_dt_s)?;
        pos("mpc.energy_scale_j", self.mpc.energy_scale_j)?;
        pos("shape_cell_m", self.shape_cell_m)?;
        pos("mpc.solver_tol", self.mpc.solver_tol)?;
        pos("shape_process_var", self.shape_process_var)?;
        pos("shape_measurement_var", self.shape_measurement_var)?;
        let nonneg = |name: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!(
                    "controller.{name} must be non-negative and finite, got {v}"
                ))
            }
        };
        nonneg("weight_leak", self.weight_leak)?;
        nonneg("explore_sigma", self.explore_sigma)?;
        nonneg("explore_amplitude", self.explore_amplitude)?;
        nonneg("mpc.progress_weight_mm2", self.mpc.progress_weight_mm2)?;
        pos("mpc.image_half_width_mm", self.mpc.image_half_width_mm)?;
        nonneg("centroid_gain", self.centroid_gain)?;
        nonneg("blind_straighten_gain", self.blind_straighten_gain)?;
        if !self
            .centroid_jacobian
            .iter()
            .flatten()
            .all(|v| v.is_finite())
        {
            return Err("controller.centroid_jacobian must be finite".into());
        }
        nonneg("mpc.effort_weight", self.mpc.effort_weight)?;
        nonneg("mpc.smooth_weight", self.mpc.smooth_weight)?;
        if let Some(tau) = self.mpc.servo_time_constant_s {
            if !(tau > 0.0 && tau.is_finite()) {
                return Err(format!(
                    "controller.mpc.servo_time_constant_s must be positive and finite, got {tau}"
                ));
            }
            if self.mpc.effort_weight + self.mpc.smooth_weight <= 0.0 {
                return Err(
                    "controller.mpc.servo_time_constant_s needs effort_weight or \
                            smooth_weight above zero (their ratio is the damping's shape)"
                        .into(),
                );
            }
        }
        nonneg("mpc.sqp_tol", self.mpc.sqp_tol)?;
        if self.mpc.sqp_iters == 0 || self.mpc.solver_max_iter == 0 {
            return Err(
                "controller.mpc.sqp_iters and controller.mpc.solver_max_iter must be at least 1"
                    .into(),
            );
        }
        if let Some(j) = &self.initial_jacobian {
            if !j.iter().flatten().all(|v| v.is_finite()) {
                return Err("controller.initial_jacobian must be finite".into());
            }
        }
        if self.neurons == 0 {
            return Err("controller.neurons must be at least 1".into());
        }
        if self.mpc.horizon == 0 {
            return Err("controller.mpc.horizon must be at least 1".into());
        }
        if !(self.mpc.eta_scale >= 0.0 && self.mpc.lambda_scale >= 0.0) {
            return Err(
                "controller.mpc.eta_scale and controller.mpc.lambda_scale must be non-negative"
                    .into(),
            );
        }
        let p = &self.insertion;
        if !(p.max_speed_m_s >= 0.0 && p.max_speed_m_s.is_finite()) {
            return Err(
                "controller.insertion.max_speed_m_s must be non-negative and finite".into(),
            );
        }
        if !(p.centred_error >= 0.0 && p.stop_error > p.centred_error) {
            return Err("controller.insertion: need 0 <= centred_error < stop_error".into());
        }
        self.reduction.validate()?;
        self.held_tip.validate()?;
        self.roi.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_weights() {
        let p = NavigatorParams::default();
        assert_eq!(p.eta(0), 1.0);
        assert_eq!(p.eta(3), 0.125);
        assert_eq!(p.lambda(0), 0.5);
        assert_eq!(p.lambda(2), 0.125);
        assert_eq!(p.mpc.horizon, 20);
        assert_eq!(p.neurons, 9);
        assert!(p.validate().is_ok());
    }
}
