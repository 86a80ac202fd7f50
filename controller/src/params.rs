//! Controller parameters, with the paper's defaults (section IV.A).

use serde::{Deserialize, Serialize};

/// Which navigation method runs (the two rows of each task in the paper's Table I).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Vision guidance only: adaptive visual servoing, no shape planning.
    NoPlanning,
    /// The full learning-based MPC with energy-motivated shape planning.
    #[default]
    Planning,
}

impl Method {
    /// The name used on the command line and in outputs.
    pub fn name(self) -> &'static str {
        match self {
            Method::NoPlanning => "no-planning",
            Method::Planning => "planning",
        }
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "planning" => Ok(Method::Planning),
            "no-planning" => Ok(Method::NoPlanning),
            other => Err(format!("unknown method `{other}`, expected `planning` or `no-planning`")),
        }
    }
}

/// How fast q3 advances while the lumen is being centred (the paper leaves this open).
///
/// The insertion speed is `max_speed_m_s * g(|e|)` where `|e|` is the normalised image error
/// (fraction of the image half-width) and g falls linearly from 1 at `|e| <= centred_error` to
/// 0 at `|e| >= stop_error`. When the lumen is lost the insertion stops. The same policy is used
/// by both methods.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InsertionPolicy {
    /// Insertion speed when the lumen is centred, in m/s.
    pub max_speed_m_s: f64,
    /// Normalised image error below which insertion runs at full speed.
    pub centred_error: f64,
    /// Normalised image error above which insertion stops.
    pub stop_error: f64,
}

impl Default for InsertionPolicy {
    fn default() -> Self {
        Self { max_speed_m_s: 0.01, centred_error: 0.15, stop_error: 0.5 }
    }
}

/// All controller parameters. Defaults are the paper's (section IV.A) where it gives them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NavigatorParams {
    /// `planning` (full MPC) or `no-planning` (vision only).
    pub method: Method,
    /// mu_e: weight of the tracking error in the adaptation law (eq. adaptive). Paper: 0.01.
    pub mu_e: f64,
    /// mu_y: weight of the image flow error in the adaptation law (eq. adaptive). Paper: 0.2.
    pub mu_y: f64,
    /// Diagonal of Gamma_W^-1, the adaptation gain (eq. adaptive). Paper: identity (1.0).
    pub gamma_w_inv: f64,
    /// xi: RBF neurons per network. Paper: 9.
    pub neurons: usize,
    /// mu_c: gain of the velocity law qdot = -mu_c J_c^+ e.
    pub mu_c: f64,
    /// Phi: MPC horizon. Paper: 20.
    pub horizon: usize,
    /// eta_k = eta_scale / 2^k: weights of the image term. Paper: eta_scale = 1.
    pub eta_scale: f64,
    /// lambda_k = lambda_scale / 2^(k+1): weights of the energy-flow term. Paper: 1.
    pub lambda_scale: f64,
    /// The insertion policy (shared by both methods).
    pub insertion: InsertionPolicy,
    /// Region-of-interest extraction.
    pub roi: crate::roi::RoiParams,
}

impl Default for NavigatorParams {
    fn default() -> Self {
        Self {
            method: Method::Planning,
            mu_e: 0.01,
            mu_y: 0.2,
            gamma_w_inv: 1.0,
            neurons: 9,
            mu_c: 1.0,
            horizon: 20,
            eta_scale: 1.0,
            lambda_scale: 1.0,
            insertion: InsertionPolicy::default(),
            roi: crate::roi::RoiParams::default(),
        }
    }
}

impl NavigatorParams {
    /// eta_k = eta_scale / 2^k (paper section IV.A).
    pub fn eta(&self, k: usize) -> f64 {
        self.eta_scale / 2f64.powi(k as i32)
    }

    /// lambda_k = lambda_scale / 2^(k+1) (paper section IV.A).
    pub fn lambda(&self, k: usize) -> f64 {
        self.lambda_scale / 2f64.powi(k as i32 + 1)
    }

    /// Checks ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let pos = |name: &str, v: f64| if v.is_finite() && v > 0.0 { Ok(()) } else { Err(format!("controller.{name} must be positive and finite, got {v}")) };
        pos("mu_e", self.mu_e)?;
        pos("mu_y", self.mu_y)?;
        pos("gamma_w_inv", self.gamma_w_inv)?;
        pos("mu_c", self.mu_c)?;
        if self.neurons == 0 {
            return Err("controller.neurons must be at least 1".into());
        }
        if self.horizon == 0 {
            return Err("controller.horizon must be at least 1".into());
        }
        if !(self.eta_scale >= 0.0 && self.lambda_scale >= 0.0) {
            return Err("controller.eta_scale and controller.lambda_scale must be non-negative".into());
        }
        let p = &self.insertion;
        if !(p.max_speed_m_s >= 0.0 && p.max_speed_m_s.is_finite()) {
            return Err("controller.insertion.max_speed_m_s must be non-negative and finite".into());
        }
        if !(p.centred_error >= 0.0 && p.stop_error > p.centred_error) {
            return Err("controller.insertion: need 0 <= centred_error < stop_error".into());
        }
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
        assert_eq!(p.horizon, 20);
        assert_eq!(p.neurons, 9);
        assert!(p.validate().is_ok());
    }
}
