//! The safety supervisor's scenario settings: `[safety]` limits and `[safety.supervisor]`
//! detection thresholds, turned into the controller's [`Supervisor`] (which deploys on the
//! robot as in the twin; see `endotwin_controller::supervisor`).

use endotwin_controller::supervisor::{SafetyLimits, Supervisor};
use endotwin_hal::MotorLimits;
use serde::{Deserialize, Serialize};

#[doc = doc_of!("safety")]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    #[doc = doc_of!("safety.max_contact_force_n")]
    pub max_contact_force_n: f64,
    #[doc = doc_of!("safety.contact_force_window_s")]
    // Why a window: the twin's per-step force is one 2 ms solver step's impulse / dt; in
    // steady contact it scatters by about +-0.7 N from frame to frame with isolated
    // single-frame spikes of twice the mean and no change of penetration, and a force-limited
    // robot likewise acts on a filtered force signal.
    pub contact_force_window_s: f64,
    #[doc = doc_of!("safety.max_penetration_m")]
    pub max_penetration_m: f64,
    #[doc = doc_of!("safety.max_elastic_energy_j")]
    pub max_elastic_energy_j: f64,
    #[doc = doc_of!("safety.lost_lumen_timeout_s")]
    pub lost_lumen_timeout_s: f64,
    #[doc = doc_of!("safety.lost_lumen_stop_insertion_s")]
    pub lost_lumen_stop_insertion_s: f64,
    #[doc = doc_of!("safety.max_insertion_speed_m_s")]
    pub max_insertion_speed_m_s: f64,
    #[doc = doc_of!("safety.max_deflection_rad")]
    pub max_deflection_rad: f64,
    #[doc = doc_of!("safety.supervisor")]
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
            lost_lumen_stop_insertion_s: 2.0,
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
