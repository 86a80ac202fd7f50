//! The safety supervisor's scenario settings: `[safety]` limits and `[safety.supervisor]`
//! detection thresholds, turned into the controller's [`Supervisor`] (which deploys on the
//! robot as in the twin; see `endotwin_controller::supervisor`).

use endotwin_controller::supervisor::{SafetyLimits, Supervisor};

use crate::scenario::Scenario;

/// The supervisor a scenario asks for.
pub fn supervisor(s: &Scenario) -> Supervisor {
    Supervisor::new(s.safety.supervisor.clone(), limits(s))
}

/// The limits a scenario's supervisor enforces.
pub fn limits(s: &Scenario) -> SafetyLimits {
    SafetyLimits {
        max_insertion_speed_m_s: s.safety.max_insertion_speed_m_s,
        max_deflection_rad: s.safety.max_deflection_rad,
        max_elastic_energy_j: s.safety.max_elastic_energy_j,
        motors: s.twin.motors.clone(),
    }
}

/// Comments for `scenario defaults` of the `[safety.supervisor]` fields.
pub fn field_doc(path: &str) -> Option<&'static str> {
    Some(match path.strip_prefix("safety.supervisor")? {
        "" => "Supervisor fault detection and responses (see endotwin_controller::supervisor).",
        ".vision_hold_s" => "Seconds on the navigator's prediction without a usable frame before the motors are held.",
        ".degraded_insertion_scale" => "Insertion speed factor while degraded (dropped frames, glitches, lagging axis).",
        ".lost_retract_after_s" => "Seconds without a lumen (camera working) before retracting to re-search.",
        ".retract_speed_m_s" => "Retraction speed while re-searching, m/s.",
        ".retract_distance_m" => "Longest retraction per lost-lumen episode, m.",
        ".blackout_mean_grey" => "A frame darker than this mean grey level (0..255) is a blackout.",
        ".saturated_fraction" => "A frame with more saturated pixels than this fraction is glare.",
        ".frozen_motion" => "An identical frame after the motors moved more than this (rad or m) is frozen.",
        ".fbg_min_valid_fraction" => "FBG samples with fewer valid gratings than this fraction are dropped.",
        ".fbg_jump_pm" => "FBG samples whose median change from the sample before exceeds this (pm, plus the rate term) are dropped.",
        ".fbg_jump_rate_pm_s" => "Change per second of gap between FBG samples admitted by the jump test, pm/s.",
        ".fbg_drift_pm" => "Common-mode FBG shift (pm) reported as temperature drift.",
        ".stall_detect_s" => "An axis commanded but not moving this long has stalled: halt, s.",
        ".lag_detect_s" => "An axis lagging its command this long slows insertion (latency), s.",
        ".encoder_jump_factor" => "Position jumps above this multiple of (speed limit x period) + 1e-3 are glitches.",
        ".motor_timeout_s" => "Seconds without a plausible motor reading before halting.",
        ".energy_slow_fraction" => "Above this fraction of the energy limit, insertion stops.",
        _ => return None,
    })
}
