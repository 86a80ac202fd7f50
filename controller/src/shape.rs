//! The endoscope's shape as the controller knows it: what the FBG reconstruction produces and
//! what the shape planner consumes.
//!
//! Arc length s runs from the fibre's proximal end (s = 0) to the tip (s = sensed length).
//! The active part s_a is the distal `active_length_m`; the rest is the passive part s_p
//! (paper section III.A).

use endotwin_hal::Stamp;
use serde::{Deserialize, Serialize};

/// Elastic properties of the endoscope, needed to turn curvature and torsion into energy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ElasticModel {
    /// Bending stiffness EI of the distal active section, in N m^2.
    pub active_bending_stiffness_nm2: f64,
    /// Bending stiffness EI of the passive shaft, in N m^2.
    pub shaft_bending_stiffness_nm2: f64,
    /// Torsional stiffness GJ, in N m^2.
    pub torsional_stiffness_nm2: f64,
    /// Length of the active section at the tip, in metres.
    pub active_length_m: f64,
    /// Total sensed length, in metres.
    pub sensed_length_m: f64,
}

impl ElasticModel {
    /// EI at arc length `s_m` (from the proximal end).
    pub fn bending_stiffness(&self, s_m: f64) -> f64 {
        if s_m >= self.sensed_length_m - self.active_length_m {
            self.active_bending_stiffness_nm2
        } else {
            self.shaft_bending_stiffness_nm2
        }
    }
}

/// Bending and torsion elastic energy, in joules.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ElasticEnergy {
    /// E_b = sum of 1/2 EI |kappa|^2 ds, in J.
    pub bending_j: f64,
    /// E_t = sum of 1/2 GJ tau^2 ds, in J.
    pub torsion_j: f64,
}

impl ElasticEnergy {
    /// E = E_b + E_t, in J.
    pub fn total(&self) -> f64 {
        self.bending_j + self.torsion_j
    }
}

/// A reconstructed (or predicted) shape of the whole sensed length.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeEstimate {
    /// Time of the FBG sample the estimate comes from.
    pub stamp: Stamp,
    /// Arc length of each node from the proximal end, in metres, increasing.
    pub s_m: Vec<f64>,
    /// Curvature vector (about the material directors d1, d2) at each node, in 1/m.
    pub kappa: Vec<[f64; 2]>,
    /// Torsion (twist rate about the tangent) at each node, in rad/m.
    pub tau: Vec<f64>,
    /// Node positions in the fibre's base frame, in metres.
    pub points_m: Vec<[f64; 3]>,
    /// Index of the first node of the active part.
    pub active_start: usize,
    /// Elastic energy of the estimate.
    pub energy: ElasticEnergy,
    /// Whether the estimate is degraded (dropped gratings bridged, outliers gated, NaNs).
    pub degraded: bool,
}
