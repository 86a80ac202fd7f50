//! Loop reduction: a supervisor of the insertion axis that pulls the shaft back when it loops
//! (beyond the paper; opt-in, [`ReductionParams::enabled`] is off by default).
//!
//! Pushed into a mobile colon, a flexible shaft whose tip stalls puts the inserted length into a
//! loop of the sigmoid or the transverse colon instead of advancing the tip (loops in about 91 %
//! of colonoscopies, an N-sigmoid loop in 79 %; Shah et al., Gastrointest. Endosc. 52:1, 2000).
//! An endoscopist reduces the loop by withdrawing the shaft while holding the tip in the lumen:
//! the extra shaft comes out of the loop first, the mobile colon falls back onto its mesentery,
//! and the tip often *advances* while the shaft is pulled back (the "paradoxical advance" of the
//! sigmoid reduction manoeuvre, standard colonoscopy practice). The paper's MPCs cannot do this:
//! eq. visOpti bounds q3dot to [0, q3dot_max].
//!
//! [`LoopReduction`] watches the robot's own stall detector,
//! [`crate::loops::FollowTheLeader`], on the FBG shape the navigator receives and the insertion
//! encoder q3 (nothing the robot lacks: no lumen model, no ground truth). With
//! `eta_ftl = 1 - r / dq` (r: the largest displacement of the passive, inserted shaft from where
//! it lay `window_m` of insertion ago; dq: the insertion over that window; the active section is
//! left out), the shaft counts as looping while `eta_ftl < low_efficiency`. The low stretch starts
//! one window before the first low reading (as `metrics.json`'s
//! `max_low_ftl_efficiency_fbg_insertion_mm`); once it spans `trigger_insertion_m` of insertion
//! the supervisor takes over q3 and withdraws at `withdraw_speed_m_s` by `withdraw_m` while the
//! navigator's image servo keeps steering q1, q2 (the lumen stays centred), then hands q3 back to
//! the law and re-arms the detector (its history is cleared, so a new stall needs a whole new
//! window of insertion to be seen).
//!
//! States ([`ReductionPhase`]):
//!
//! ```text
//!  Following --(eta_ftl < low over trigger_insertion_m)--> Withdrawing{start_q3_m}
//!  Withdrawing --(start_q3_m - q3 >= withdraw_m, or q3 at its lower limit)-->
//!      Exhausted                    if max_count withdrawals are spent,
//!      Cooldown{from_q3_m}          if cooldown_insertion_m > 0,
//!      Following                    otherwise
//!  Cooldown --(q3 - from_q3_m >= cooldown_insertion_m; detector cleared)--> Following
//! ```
//!
//! Pure and deterministic: every input is passed in each step, the state is plain data (serde),
//! and no clock is read. A non-finite encoder reading changes nothing; a non-finite shape is
//! ignored by the detector.

use serde::{Deserialize, Serialize};

use crate::loops::FollowTheLeader;
use crate::shape::ShapeEstimate;

/// Parameters of the loop reduction (`controller.reduction` in a scenario). Off by default:
/// the paper's controllers run as published unless a scenario or an experiment's named
/// controller (`planning+reduce`, `visual-mpc+reduce`) turns it on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReductionParams {
    /// Whether the supervisor runs (default `false`).
    pub enabled: bool,
    /// Follow-the-leader efficiency below which the shaft counts as looping (dimensionless;
    /// 0.3, the issue's loop criterion on the insertion efficiency).
    pub low_efficiency: f64,
    /// Insertion over which the efficiency must have stayed low before a withdrawal starts, m
    /// (0.075: the 50 mm detector window plus 25 mm of confirmation).
    pub trigger_insertion_m: f64,
    /// Shaft withdrawn per reduction, m (0.2: about the shaft the FBG detector lets into the
    /// loop before it fires, 150-230 mm in the blind push of docs/tissue.md).
    pub withdraw_m: f64,
    /// Withdrawal speed, m/s (0.01: the MPC's insertion bound q3dot_max, a slow manual pull).
    pub withdraw_speed_m_s: f64,
    /// Insertion after a withdrawal before the detector is re-armed, m (0.05: the shaft
    /// re-advances one window before a new stall can be called).
    pub cooldown_insertion_m: f64,
    /// Most withdrawals per run (8); then the supervisor only watches.
    pub max_count: u32,
    /// Insertion window of the follow-the-leader detector, m (0.05, as the metrics').
    pub window_m: f64,
    /// Arc-length step at which the detector compares shapes, m (0.01, as the metrics').
    pub step_m: f64,
}

impl Default for ReductionParams {
    fn default() -> Self {
        Self {
            enabled: false,
            low_efficiency: 0.3,
            trigger_insertion_m: 0.075,
            withdraw_m: 0.2,
            withdraw_speed_m_s: 0.01,
            cooldown_insertion_m: 0.05,
            max_count: 8,
            window_m: 0.05,
            step_m: 0.01,
        }
    }
}

impl ReductionParams {
    /// Checks ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!(
                    "controller.reduction.{name} must be positive and finite, got {v}"
                ))
            }
        };
        pos("trigger_insertion_m", self.trigger_insertion_m)?;
        pos("withdraw_m", self.withdraw_m)?;
        pos("withdraw_speed_m_s", self.withdraw_speed_m_s)?;
        pos("window_m", self.window_m)?;
        pos("step_m", self.step_m)?;
        if !(self.low_efficiency.is_finite() && (0.0..=1.0).contains(&self.low_efficiency)) {
            return Err(format!(
                "controller.reduction.low_efficiency must be in [0, 1], got {}",
                self.low_efficiency
            ));
        }
        if !(self.cooldown_insertion_m.is_finite() && self.cooldown_insertion_m >= 0.0) {
            return Err(format!(
                "controller.reduction.cooldown_insertion_m must be non-negative and finite, got {}",
                self.cooldown_insertion_m
            ));
        }
        if self.max_count == 0 {
            return Err("controller.reduction.max_count must be at least 1".into());
        }
        Ok(())
    }
}

/// Where the loop reduction stands.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case", tag = "phase")]
pub enum ReductionPhase {
    /// The law owns q3; the detector watches the shaft.
    #[default]
    Following,
    /// The supervisor owns q3 and withdraws; `start_q3_m` is the encoder insertion when the
    /// withdrawal began, m.
    Withdrawing {
        /// Encoder insertion q3 when the withdrawal began, m.
        start_q3_m: f64,
    },
    /// The law owns q3 again; the detector is re-armed once the shaft has re-advanced
    /// `cooldown_insertion_m` past `from_q3_m` (the insertion at hand-back, m).
    Cooldown {
        /// Encoder insertion q3 at hand-back, m.
        from_q3_m: f64,
    },
    /// Every allowed withdrawal has been made; the law owns q3 for the rest of the run.
    Exhausted,
}

impl ReductionPhase {
    /// The name used in traces: `following`, `withdrawing`, `cooldown`, `exhausted`.
    pub fn name(&self) -> &'static str {
        match self {
            ReductionPhase::Following => "following",
            ReductionPhase::Withdrawing { .. } => "withdrawing",
            ReductionPhase::Cooldown { .. } => "cooldown",
            ReductionPhase::Exhausted => "exhausted",
        }
    }
}

/// What the supervisor asks of the insertion axis this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReductionCommand {
    /// The law decides q3dot (in [0, q3dot_max]).
    Follow,
    /// Withdraw: q3dot = -`speed_m_s` (m/s), whatever the law would insert; q1, q2 stay the law's.
    Withdraw {
        /// Withdrawal speed, m/s (positive).
        speed_m_s: f64,
    },
}

/// The supervisor's state in a step's telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReductionTelemetry {
    /// The phase after this step.
    pub phase: ReductionPhase,
    /// Withdrawals started so far.
    pub count: u32,
    /// Whether a withdrawal started this step.
    pub triggered: bool,
    /// The detector's follow-the-leader efficiency, when it has a whole window.
    pub efficiency: Option<f64>,
    /// Insertion over which the efficiency has been below `low_efficiency`, m (0 when it is not).
    pub low_insertion_m: f64,
    /// Shaft withdrawn by completed reductions so far, m.
    pub withdrawn_m: f64,
}

/// The loop-reduction supervisor's state (plain data; see the module docs).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopReduction {
    /// The current phase.
    pub phase: ReductionPhase,
    /// Withdrawals started.
    pub count: u32,
    /// Shaft withdrawn by completed reductions, m.
    pub withdrawn_m: f64,
    /// The follow-the-leader detector (built on the first shape: it leaves out the shape's
    /// active part).
    ftl: Option<FollowTheLeader>,
    /// Encoder insertion where the current low-efficiency stretch began, m.
    low_since_m: Option<f64>,
    /// The last efficiency the detector gave (cleared when it is re-armed).
    efficiency: Option<f64>,
    /// Whether the last step started a withdrawal.
    triggered: bool,
    /// The last encoder insertion seen, m.
    last_q3_m: Option<f64>,
}

impl LoopReduction {
    /// A supervisor in [`ReductionPhase::Following`] with an empty detector.
    pub fn new() -> Self {
        Self::default()
    }

    /// One control step: the shape estimate of this step (if any), the encoder insertion q3 and
    /// its lower limit, in metres. Returns what q3 should do. With `p.enabled` false it returns
    /// [`ReductionCommand::Follow`] and changes nothing.
    pub fn update(
        &mut self,
        p: &ReductionParams,
        shape: Option<&ShapeEstimate>,
        q3_m: f64,
        q3_min_m: f64,
    ) -> ReductionCommand {
        self.triggered = false;
        if !p.enabled || !q3_m.is_finite() {
            return ReductionCommand::Follow;
        }
        self.last_q3_m = Some(q3_m);
        match self.phase {
            ReductionPhase::Following => {
                if let Some(est) = shape {
                    let ftl = self.ftl.get_or_insert_with(|| {
                        FollowTheLeader::new(p.window_m, p.step_m, active_length_m(est))
                    });
                    ftl.push(&est.points_m, &est.s_m, q3_m);
                    self.efficiency = ftl.efficiency();
                    match self.efficiency {
                        Some(v) if v < p.low_efficiency => {
                            self.low_since_m.get_or_insert(q3_m - p.window_m);
                        }
                        Some(_) => self.low_since_m = None,
                        None => {}
                    }
                }
                if self.low_insertion_m() + 1e-12 >= p.trigger_insertion_m {
                    self.phase = ReductionPhase::Withdrawing { start_q3_m: q3_m };
                    self.count += 1;
                    self.triggered = true;
                    self.rearm();
                    return ReductionCommand::Withdraw {
                        speed_m_s: p.withdraw_speed_m_s,
                    };
                }
                ReductionCommand::Follow
            }
            ReductionPhase::Withdrawing { start_q3_m } => {
                if start_q3_m - q3_m + 1e-12 >= p.withdraw_m || q3_m <= q3_min_m + 1e-4 {
                    self.withdrawn_m += (start_q3_m - q3_m).max(0.0);
                    self.rearm();
                    self.phase = if self.count >= p.max_count {
                        ReductionPhase::Exhausted
                    } else if p.cooldown_insertion_m > 0.0 {
                        ReductionPhase::Cooldown { from_q3_m: q3_m }
                    } else {
                        ReductionPhase::Following
                    };
                    ReductionCommand::Follow
                } else {
                    ReductionCommand::Withdraw {
                        speed_m_s: p.withdraw_speed_m_s,
                    }
                }
            }
            ReductionPhase::Cooldown { from_q3_m } => {
                if q3_m - from_q3_m + 1e-12 >= p.cooldown_insertion_m {
                    self.rearm();
                    self.phase = ReductionPhase::Following;
                }
                ReductionCommand::Follow
            }
            ReductionPhase::Exhausted => ReductionCommand::Follow,
        }
    }

    /// Insertion over which the detector has read a low efficiency, m (0 when it does not).
    pub fn low_insertion_m(&self) -> f64 {
        match (self.low_since_m, self.last_q3_m) {
            (Some(s), Some(q)) => (q - s).max(0.0),
            _ => 0.0,
        }
    }

    /// The detector's last efficiency (`None` until it has a whole window, and after it is
    /// re-armed).
    pub fn efficiency(&self) -> Option<f64> {
        self.efficiency
    }

    /// The telemetry of the last step.
    pub fn telemetry(&self) -> ReductionTelemetry {
        ReductionTelemetry {
            phase: self.phase,
            count: self.count,
            triggered: self.triggered,
            efficiency: self.efficiency,
            low_insertion_m: self.low_insertion_m(),
            withdrawn_m: self.withdrawn_m,
        }
    }

    /// Clears the detector's history and the low stretch.
    fn rearm(&mut self) {
        if let Some(f) = self.ftl.as_mut() {
            f.clear();
        }
        self.low_since_m = None;
        self.efficiency = None;
    }
}

/// Length of the estimate's active (steered) section, m: left out of the follow-the-leader
/// comparison, since the controller moves it on purpose.
fn active_length_m(est: &ShapeEstimate) -> f64 {
    match (est.s_m.last(), est.s_m.get(est.active_start)) {
        (Some(&end), Some(&start)) if (end - start).is_finite() => (end - start).max(0.0),
        _ => 0.0,
    }
}

/// Synthetic shapes for the tests of this module and the navigator's.
#[cfg(test)]
pub(crate) mod test_shapes {
    use crate::shape::{ElasticEnergy, ShapeEstimate};
    use endotwin_hal::Stamp;

    /// The lumen's path from the entry: 0.3 m straight, a quarter circle of 0.1 m, straight.
    fn path(s: f64) -> [f64; 3] {
        let r = 0.1;
        let arc = std::f64::consts::FRAC_PI_2 * r;
        if s <= 0.3 {
            [0.0, 0.0, s]
        } else if s <= 0.3 + arc {
            let a = (s - 0.3) / r;
            [r - r * a.cos(), 0.0, 0.3 + r * a.sin()]
        } else {
            [r + (s - 0.3 - arc), 0.0, 0.3 + r]
        }
    }

    /// A 1.5 m fibre with `inserted` m past the entry: the inserted part spans the path up to
    /// `tip_s` (compressed along it when the tip lags) plus a sideways bow of `bow` m, zero at
    /// the entry and the tip; the rest lies straight outside on the insertion axis. The distal
    /// 0.1 m is the active part.
    pub(crate) fn shape(inserted: f64, tip_s: f64, bow: f64) -> ShapeEstimate {
        let len = 1.5;
        let s_m: Vec<f64> = (0..=300).map(|k| len * k as f64 / 300.0).collect();
        let points_m = s_m
            .iter()
            .map(|&si| {
                let sigma = si - (len - inserted);
                if sigma <= 0.0 {
                    [0.0, 0.0, sigma]
                } else {
                    let mut p = path(sigma * tip_s / inserted);
                    p[1] += bow * (std::f64::consts::PI * sigma / inserted).sin();
                    p
                }
            })
            .collect();
        let n = s_m.len();
        ShapeEstimate {
            stamp: Stamp::new(0, 0),
            kappa: vec![[0.0; 2]; n],
            tau: vec![0.0; n],
            active_start: s_m.partition_point(|&s| s < len - 0.1),
            s_m,
            points_m,
            energy: ElasticEnergy::default(),
            degraded: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::test_shapes::shape;
    use super::*;

    fn on() -> ReductionParams {
        ReductionParams {
            enabled: true,
            ..Default::default()
        }
    }

    #[test]
    fn defaults_are_off_and_valid() {
        let p = ReductionParams::default();
        assert!(!p.enabled);
        assert!(p.validate().is_ok());
        assert!(on().validate().is_ok());
        let bad = ReductionParams {
            withdraw_m: f64::NAN,
            ..on()
        };
        assert!(bad.validate().unwrap_err().contains("withdraw_m"));
        let bad = ReductionParams {
            max_count: 0,
            ..on()
        };
        assert!(bad.validate().unwrap_err().contains("max_count"));
        // Off: never withdraws, whatever the shaft does.
        let mut r = LoopReduction::new();
        for k in 0..=200 {
            let q = 0.4 + 0.002 * k as f64;
            let cmd = r.update(&p, Some(&shape(q, 0.4, q - 0.4)), q, 0.0);
            assert_eq!(cmd, ReductionCommand::Follow);
        }
        assert_eq!(r.phase, ReductionPhase::Following);
        assert_eq!(r.count, 0);
    }

    #[test]
    fn a_shaft_following_its_path_never_triggers() {
        let p = on();
        let mut r = LoopReduction::new();
        for k in 0..=300 {
            let q = 0.2 + 0.002 * k as f64;
            let cmd = r.update(&p, Some(&shape(q, q, 0.0)), q, 0.0);
            assert_eq!(cmd, ReductionCommand::Follow, "at q3 = {q}");
        }
        assert_eq!(r.phase, ReductionPhase::Following);
        assert_eq!(r.count, 0);
        assert!(r.efficiency().unwrap() > 0.95);
        assert_eq!(r.telemetry().low_insertion_m, 0.0);
    }

    /// Drives a stalled tip (at 0.4 m along the path) while the shaft is pushed in 2 mm a step
    /// and bows out by the excess; returns the encoder insertion at the trigger.
    fn push_until_trigger(r: &mut LoopReduction, p: &ReductionParams, q0: f64) -> f64 {
        for k in 0..=500 {
            let q = q0 + 0.002 * k as f64;
            let est = shape(q, 0.4, q - 0.4);
            if let ReductionCommand::Withdraw { speed_m_s } = r.update(p, Some(&est), q, 0.0) {
                assert_eq!(speed_m_s, p.withdraw_speed_m_s);
                assert!(r.telemetry().triggered);
                return q;
            }
        }
        panic!("a stalled tip bowing the shaft must trigger: {r:?}");
    }

    #[test]
    fn a_stalled_tip_bowing_the_shaft_triggers_then_the_withdrawal_ends_after_its_length() {
        let p = on();
        let mut r = LoopReduction::new();
        let q_trig = push_until_trigger(&mut r, &p, 0.4);
        // A whole window to see the stall, then the trigger's insertion of low efficiency.
        assert!(q_trig >= 0.4 + p.trigger_insertion_m, "{q_trig}");
        assert!(q_trig < 0.4 + p.trigger_insertion_m + 0.06, "{q_trig}");
        assert_eq!(r.count, 1);
        assert!(
            matches!(r.phase, ReductionPhase::Withdrawing { start_q3_m } if start_q3_m == q_trig)
        );
        // The detector was re-armed.
        assert_eq!(r.efficiency(), None);
        // Withdraw 1 mm a step: the supervisor asks to withdraw until 0.2 m have come out.
        let mut q = q_trig;
        let mut steps = 0;
        loop {
            q -= 0.001;
            steps += 1;
            match r.update(&p, Some(&shape(q, 0.4, 0.0)), q, 0.0) {
                ReductionCommand::Withdraw { .. } => assert!(steps < 1000),
                ReductionCommand::Follow => break,
            }
        }
        assert!(
            (q_trig - q - p.withdraw_m).abs() < 0.0015,
            "withdrew {}",
            q_trig - q
        );
        assert!(matches!(r.phase, ReductionPhase::Cooldown { .. }));
        assert!((r.withdrawn_m - (q_trig - q)).abs() < 1e-12);
        // Re-advancing: the detector re-arms after the cooldown's insertion and a shaft that
        // now follows its path does not trigger again.
        let q_back = q;
        for k in 1..=200 {
            let qi = q_back + 0.002 * k as f64;
            let cmd = r.update(&p, Some(&shape(qi, qi, 0.0)), qi, 0.0);
            assert_eq!(cmd, ReductionCommand::Follow);
            if qi - q_back < p.cooldown_insertion_m - 1e-9 {
                assert!(matches!(r.phase, ReductionPhase::Cooldown { .. }), "{qi}");
            }
        }
        assert_eq!(r.phase, ReductionPhase::Following);
        assert_eq!(r.count, 1);
    }

    #[test]
    fn the_count_is_bounded_and_the_lower_limit_ends_a_withdrawal() {
        let p = ReductionParams {
            max_count: 2,
            cooldown_insertion_m: 0.0,
            ..on()
        };
        let mut r = LoopReduction::new();
        for n in 1..=2 {
            let q = push_until_trigger(&mut r, &p, 0.4);
            assert_eq!(r.count, n);
            // The encoder is already at its lower limit: the withdrawal ends at once.
            let cmd = r.update(&p, None, 0.1, 0.1);
            assert_eq!(cmd, ReductionCommand::Follow, "after the trigger at {q}");
        }
        assert_eq!(r.phase, ReductionPhase::Exhausted);
        for k in 0..=300 {
            let q = 0.4 + 0.002 * k as f64;
            let cmd = r.update(&p, Some(&shape(q, 0.4, q - 0.4)), q, 0.0);
            assert_eq!(cmd, ReductionCommand::Follow);
        }
        assert_eq!(r.count, 2);
    }

    #[test]
    fn non_finite_inputs_do_not_panic_or_trigger() {
        let p = on();
        let mut r = LoopReduction::new();
        let mut est = shape(0.5, 0.5, 0.0);
        est.points_m[250] = [f64::NAN, 0.0, f64::INFINITY];
        est.s_m[3] = f64::NAN;
        for k in 0..=100 {
            let q = 0.5 + 0.002 * k as f64;
            assert_eq!(r.update(&p, Some(&est), q, 0.0), ReductionCommand::Follow);
            assert_eq!(
                r.update(&p, Some(&est), f64::NAN, 0.0),
                ReductionCommand::Follow
            );
        }
        let empty = ShapeEstimate {
            s_m: Vec::new(),
            points_m: Vec::new(),
            kappa: Vec::new(),
            tau: Vec::new(),
            active_start: 7,
            ..shape(0.5, 0.5, 0.0)
        };
        assert_eq!(
            r.update(&p, Some(&empty), 0.7, 0.0),
            ReductionCommand::Follow
        );
        assert_eq!(r.count, 0);
        let t = r.telemetry();
        assert!(t.low_insertion_m.is_finite() && t.withdrawn_m == 0.0);
    }

    #[test]
    fn state_serialises() {
        let p = on();
        let mut r = LoopReduction::new();
        push_until_trigger(&mut r, &p, 0.4);
        let json = serde_json::to_string(&r).unwrap();
        let back: LoopReduction = serde_json::from_str(&json).unwrap();
        assert_eq!(back, r);
    }
}
