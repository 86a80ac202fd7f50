//! The safety supervisor's scenario settings: `[safety]` limits and `[safety.supervisor]`
//! detection thresholds, turned into the controller's [`Supervisor`] (which deploys on the
//! robot as in the twin; see `endotwin_controller::supervisor`).

use endotwin_controller::supervisor::{SafetyLimits, Supervisor};
use endotwin_hal::MotorLimits;
use serde::{Deserialize, Serialize};

/// Limits the safety supervisor enforces; breaking one ends the run as a failure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// Largest admissible wall contact force on any link (twin only), in newtons, as sustained
    /// over `contact_force_window_s`.
    pub max_contact_force_n: f64,
    /// Window over which the contact force is averaged before the limit applies, in seconds
    /// (0: every control step's value). The twin's per-step force is one 2 ms solver step's
    /// impulse / dt: in steady contact it scatters by about +-0.7 N from frame to frame with
    /// isolated single-frame spikes of twice the mean and no change of penetration; a force-limited
    /// robot likewise acts on a filtered force signal.
    pub contact_force_window_s: f64,
    /// Largest admissible penetration into the wall (twin only), in metres.
    pub max_penetration_m: f64,
    /// Largest admissible total elastic energy, in joules.
    pub max_elastic_energy_j: f64,
    /// Seconds without a lumen after which the run stops safely.
    pub lost_lumen_timeout_s: f64,
    /// Largest insertion speed the supervisor sends, in m/s.
    pub max_insertion_speed_m_s: f64,
    /// Deflection range the supervisor keeps: |q1|, |q2| at most this, in radians.
    pub max_deflection_rad: f64,
    /// The supervisor's fault detection and responses.
    pub supervisor: endotwin_controller::SupervisorParams,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            max_contact_force_n: 5.0,
            contact_force_window_s: 0.1,
            max_penetration_m: 0.002,
            max_elastic_energy_j: 0.5,
            lost_lumen_timeout_s: 10.0,
            max_insertion_speed_m_s: 0.01,
            max_deflection_rad: 2.0,
            supervisor: endotwin_controller::SupervisorParams::default(),
        }
    }
}

impl SafetyConfig {
    /// The supervisor these settings ask for, on motors with these limits.
    pub fn supervisor(&self, motors: &MotorLimits) -> Supervisor {
        Supervisor::new(self.supervisor.clone(), self.limits(motors))
    }

    /// The limits the supervisor enforces, on motors with these limits.
    pub fn limits(&self, motors: &MotorLimits) -> SafetyLimits {
        SafetyLimits {
            max_insertion_speed_m_s: self.max_insertion_speed_m_s,
            max_deflection_rad: self.max_deflection_rad,
            max_elastic_energy_j: self.max_elastic_energy_j,
            motors: motors.clone(),
        }
    }
}
