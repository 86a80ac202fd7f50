//! The held-tip guard (beyond the paper, opt-in): the tendons are not pulled further while the
//! FBG shows that the bending section does not follow them.
//!
//! A free bending section takes the curvature its tendons set, |kappa| = g |q| (g in 1/(m rad)
//! from the tendon drive's calibration: pulley radius / (tendon offset x active length) for a
//! constant-curvature section). Where the wall holds it straight (in the anal canal, or with
//! most of the section still in the guide), pulling the tendons does not bend the tip; it
//! presses the tip link into the wall, and the force grows with the deflection command. The
//! paper's controller has no such guard: its image Jacobian sees a held tip only as a small
//! Jacobian, and the velocity law's pseudo-inverse answers a small Jacobian with a larger
//! deflection. The guard compares the FBG-sensed curvature of the active section with the
//! calibrated curvature of the motor position and, once the tip has lagged for `confirm_s`,
//! zeroes each deflection command that would increase |q_i| (easing off stays allowed), until
//! the tip follows again. Insertion is left to the law. The navigator does not run it during
//! an exploration of the image Jacobian (the dither is the identification's excitation).

use serde::{Deserialize, Serialize};

use crate::shape::ShapeEstimate;

/// Parameters of the held-tip guard (`controller.held_tip` in a scenario). Off by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeldTipParams {
    /// Whether the guard runs (default `false`: the paper's controllers as published).
    pub enabled: bool,
    /// Curvature of the free active section per radian of deflection motor, in 1/(m rad):
    /// the tendon drive's calibration (0 = not given; required when enabled). For the twin's
    /// default scope, 0.01 m pulley / (0.005 m offset x 0.12 m section) = 16.7.
    pub curvature_per_rad: f64,
    /// Deflection |q| (rad, both axes together) under which the guard never acts (0.3: ten
    /// times the tendons' 0.03 rad dead band, so slack alone never reads as a held tip).
    pub min_deflection_rad: f64,
    /// The tip counts as held while its sensed curvature is below this fraction of the
    /// calibrated one (0.5: half the bend the tendons ask for).
    pub follow_ratio: f64,
    /// How long the tip must lag before the guard acts, in s (0.3: a few FBG-filter time
    /// constants, so a moment's lag while the section bends does not trigger it).
    pub confirm_s: f64,
}

impl Default for HeldTipParams {
    fn default() -> Self {
        Self {
            enabled: false,
            curvature_per_rad: 0.0,
            min_deflection_rad: 0.3,
            follow_ratio: 0.5,
            confirm_s: 0.3,
        }
    }
}

impl HeldTipParams {
    /// Checks the values (when enabled), naming the field.
    pub fn validate(&self) -> Result<(), String> {
        if !self.enabled {
            return Ok(());
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.curvature_per_rad) {
            return Err(format!(
                "controller.held_tip.curvature_per_rad must be the tendon drive's calibration \
                 (> 0, 1/(m rad)) when the guard is enabled, got {}",
                self.curvature_per_rad
            ));
        }
        if !(self.min_deflection_rad.is_finite() && self.min_deflection_rad >= 0.0) {
            return Err(format!(
                "controller.held_tip.min_deflection_rad must be >= 0, got {}",
                self.min_deflection_rad
            ));
        }
        if !(self.follow_ratio > 0.0 && self.follow_ratio < 1.0) {
            return Err(format!(
                "controller.held_tip.follow_ratio must be in (0, 1), got {}",
                self.follow_ratio
            ));
        }
        if !(self.confirm_s.is_finite() && self.confirm_s >= 0.0) {
            return Err(format!(
                "controller.held_tip.confirm_s must be >= 0, got {}",
                self.confirm_s
            ));
        }
        Ok(())
    }
}

/// The guard's state (plain data, part of the navigator's state).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct HeldTipGuard {
    /// When the tip began to lag (s of the step clock), while it lags.
    pub lagging_since_s: Option<f64>,
    /// Whether the guard holds the deflection after the last update.
    pub held: bool,
}

/// The mean |kappa| of a shape's active section, in 1/m (None without active nodes).
pub fn active_curvature(shape: &ShapeEstimate) -> Option<f64> {
    let k = shape.kappa.get(shape.active_start..)?;
    let (sum, n) = k
        .iter()
        .map(|v| v[0].hypot(v[1]))
        .filter(|v| v.is_finite())
        .fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

impl HeldTipGuard {
    /// Updates the guard from the deflection motors' position `q` (rad) and the latest shape
    /// at time `t_s`; returns whether it holds the deflection. Without a shape (no FBG, or a
    /// degraded estimate) it does not act: it cannot tell a held tip from a free one.
    pub fn update(
        &mut self,
        p: &HeldTipParams,
        q: [f64; 2],
        shape: Option<&ShapeEstimate>,
        t_s: f64,
    ) -> bool {
        let deflection = q[0].hypot(q[1]);
        let sensed = shape.filter(|s| !s.degraded).and_then(active_curvature);
        let lagging = match sensed {
            Some(k) if p.enabled && deflection >= p.min_deflection_rad => {
                k < p.follow_ratio * p.curvature_per_rad * deflection
            }
            _ => false,
        };
        if lagging {
            let since = *self.lagging_since_s.get_or_insert(t_s);
            self.held = t_s - since >= p.confirm_s;
        } else {
            self.lagging_since_s = None;
            self.held = false;
        }
        self.held
    }
}

/// Zeroes each deflection command (`u[0]`, `u[1]`) that would increase |q_i|; insertion
/// (`u[2]`) and commands that ease the deflection off are kept.
pub fn hold_deflection(q: [f64; 2], u: &mut [f64; 3]) {
    for i in 0..2 {
        if u[i] * q[i] > 0.0 {
            u[i] = 0.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use endotwin_hal::Stamp;

    fn shape(kappa_active: f64) -> ShapeEstimate {
        ShapeEstimate {
            stamp: Stamp::default(),
            s_m: vec![0.0, 0.5, 1.0, 1.1],
            kappa: vec![
                [0.0, 0.0],
                [0.0, 0.0],
                [kappa_active, 0.0],
                [0.0, kappa_active],
            ],
            tau: vec![0.0; 4],
            points_m: vec![[0.0; 3]; 4],
            active_start: 2,
            energy: Default::default(),
            degraded: false,
        }
    }

    fn on() -> HeldTipParams {
        HeldTipParams {
            enabled: true,
            curvature_per_rad: 16.7,
            ..Default::default()
        }
    }

    #[test]
    fn a_tip_that_does_not_follow_its_tendons_is_held_after_the_confirmation_time() {
        let p = on();
        let mut g = HeldTipGuard::default();
        // q = 1 rad asks for 16.7 1/m; the tip shows 2 1/m (held straight by the wall).
        assert!(!g.update(&p, [-1.0, 0.0], Some(&shape(2.0)), 10.0));
        assert!(!g.update(&p, [-1.0, 0.0], Some(&shape(2.0)), 10.2));
        assert!(g.update(&p, [-1.0, 0.0], Some(&shape(2.0)), 10.31));
        // Deeper deflection is refused, easing off and insertion pass.
        let mut u = [-0.8, 0.3, 0.5];
        hold_deflection([-1.0, 0.2], &mut u);
        assert_eq!(u, [0.0, 0.0, 0.5]);
        let mut u = [0.4, -0.3, 0.5];
        hold_deflection([-1.0, 0.2], &mut u);
        assert_eq!(u, [0.4, -0.3, 0.5]);
        // The tip bends again (out of the canal): released at once.
        assert!(!g.update(&p, [-1.0, 0.0], Some(&shape(12.0)), 10.4));
        assert_eq!(g.lagging_since_s, None);
    }

    #[test]
    fn a_free_tip_small_deflections_a_missing_shape_or_the_default_never_hold() {
        let p = on();
        let mut degraded = shape(0.0);
        degraded.degraded = true;
        let (free, straight) = (shape(15.0), shape(0.0));
        let cases: [(&HeldTipParams, [f64; 2], Option<&ShapeEstimate>, &str); 5] = [
            (
                &p,
                [0.0, 0.9],
                Some(&free),
                "following (15 of 15.0 1/m asked)",
            ),
            (&p, [0.2, 0.0], Some(&straight), "under the dead-band floor"),
            (&p, [1.0, 0.0], None, "no shape"),
            (&p, [1.0, 0.0], Some(&degraded), "a degraded shape"),
            (
                &HeldTipParams::default(),
                [1.0, 0.0],
                Some(&straight),
                "the default (off)",
            ),
        ];
        for (params, q, s, what) in cases {
            let mut g = HeldTipGuard::default();
            for k in 0..20 {
                assert!(!g.update(params, q, s, k as f64 * 0.1), "{what}");
            }
        }
        assert!(HeldTipParams::default().validate().is_ok());
        let e = HeldTipParams {
            enabled: true,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.contains("curvature_per_rad"), "{e}");
    }
}
