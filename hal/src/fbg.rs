//! Fibre Bragg grating (FBG) samples and the calibration of a multi-core shape-sensing fibre.
//!
//! A multi-core fibre carries a central core and `n - 1` outer cores at radius `r` from the
//! neutral axis. Each core is inscribed with gratings at the same arc lengths `s_j`. An
//! interrogator reports the Bragg wavelength of each grating of each core; the controller
//! turns these into strain, curvature, torsion, shape and elastic energy.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::Stamp;

/// Position of one core in the fibre's cross-section at arc length 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoreSpec {
    /// Distance from the fibre's neutral axis, in metres (0 for the central core).
    pub radius_m: f64,
    /// Angle of the core in the cross-section at s = 0, measured from the material frame's
    /// first director d1 towards d2, in radians.
    pub angle_rad: f64,
}

/// Calibration data of a multi-core FBG fibre, as a vendor or a calibration rig provides it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FbgCalibration {
    /// The cores; by convention index 0 is the central core used for temperature compensation.
    pub cores: Vec<CoreSpec>,
    /// Arc length of each grating from the fibre's proximal end (s = 0), in metres, increasing.
    pub grating_s_m: Vec<f64>,
    /// Unstrained Bragg wavelength at the reference temperature, per grating and core,
    /// grating-major: index `j * cores.len() + c`. In nanometres.
    pub base_wavelength_nm: Vec<f64>,
    /// Effective photo-elastic coefficient p_e (dimensionless, about 0.22 for silica):
    /// d(lambda)/lambda = (1 - p_e) strain + (alpha + xi) dT.
    pub photoelastic: f64,
    /// Thermal coefficient alpha + xi (thermal expansion plus thermo-optic), per kelvin.
    pub thermal_per_k: f64,
    /// Helical spin rate of the outer cores about the fibre axis, in rad/m (0 for a straight
    /// fibre). A spun fibre makes torsion observable: core angle at s is `angle_rad + spin * s`.
    pub spin_rad_per_m: f64,
    /// Total sensed length of the fibre, in metres.
    pub sensed_length_m: f64,
    /// Length of the distal active (bending) section at the tip, in metres.
    pub active_length_m: f64,
}

impl FbgCalibration {
    /// Number of cores.
    pub fn n_cores(&self) -> usize {
        self.cores.len()
    }

    /// Number of gratings per core.
    pub fn n_gratings(&self) -> usize {
        self.grating_s_m.len()
    }

    /// Checks the calibration's internal consistency; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.cores.len() < 4 {
            return Err(format!(
                "fbg calibration: cores: need a central core and at least 3 outer cores, got {}",
                self.cores.len()
            ));
        }
        if self.grating_s_m.len() < 2 {
            return Err("fbg calibration: grating_s_m: need at least 2 gratings".into());
        }
        if self.grating_s_m.windows(2).any(|w| w[1] <= w[0])
            || self.grating_s_m.iter().any(|s| !s.is_finite())
        {
            return Err(
                "fbg calibration: grating_s_m must be finite and strictly increasing".into(),
            );
        }
        let want = self.cores.len() * self.grating_s_m.len();
        if self.base_wavelength_nm.len() != want {
            return Err(format!(
                "fbg calibration: base_wavelength_nm: need {} values ({} gratings x {} cores), got {}",
                want,
                self.grating_s_m.len(),
                self.cores.len(),
                self.base_wavelength_nm.len()
            ));
        }
        if self
            .base_wavelength_nm
            .iter()
            .any(|w| !(w.is_finite() && *w > 0.0))
        {
            return Err("fbg calibration: base_wavelength_nm must be finite and positive".into());
        }
        if !(self.sensed_length_m > 0.0
            && self.active_length_m > 0.0
            && self.active_length_m <= self.sensed_length_m)
        {
            return Err("fbg calibration: need 0 < active_length_m <= sensed_length_m".into());
        }
        Ok(())
    }
}

/// One interrogator sample: the Bragg wavelength of every grating of every core.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FbgSample {
    /// When the spectrum was acquired.
    pub stamp: Stamp,
    /// Number of cores (must equal the calibration's).
    pub n_cores: usize,
    /// Number of gratings per core (must equal the calibration's).
    pub n_gratings: usize,
    /// Measured peak wavelengths, grating-major (`j * n_cores + c`), in nanometres.
    pub wavelength_nm: Vec<f64>,
    /// Whether each peak was found by the interrogator (same layout). An invalid peak's
    /// wavelength is meaningless and must be ignored.
    pub valid: Vec<bool>,
}

/// Why an [`FbgSample`] does not fit its calibration.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum FbgSampleError {
    /// The channel layout differs from the calibration.
    #[error("fbg sample has {got_cores} cores x {got_gratings} gratings, calibration expects {want_cores} x {want_gratings}")]
    Layout {
        /// Cores in the sample.
        got_cores: usize,
        /// Gratings in the sample.
        got_gratings: usize,
        /// Cores in the calibration.
        want_cores: usize,
        /// Gratings in the calibration.
        want_gratings: usize,
    },
    /// The buffers do not have `n_cores * n_gratings` entries.
    #[error("fbg sample buffers have {wavelengths} wavelengths and {flags} validity flags, expected {expected}")]
    BufferLength {
        /// Entries in `wavelength_nm`.
        wavelengths: usize,
        /// Entries in `valid`.
        flags: usize,
        /// `n_cores * n_gratings`.
        expected: usize,
    },
}

impl FbgSample {
    /// Checks the sample against a calibration (layout and buffer lengths). Non-finite
    /// wavelengths are not an error here: callers treat them as invalid peaks.
    pub fn check(&self, cal: &FbgCalibration) -> Result<(), FbgSampleError> {
        if self.n_cores != cal.n_cores() || self.n_gratings != cal.n_gratings() {
            return Err(FbgSampleError::Layout {
                got_cores: self.n_cores,
                got_gratings: self.n_gratings,
                want_cores: cal.n_cores(),
                want_gratings: cal.n_gratings(),
            });
        }
        let expected = self.n_cores * self.n_gratings;
        if self.wavelength_nm.len() != expected || self.valid.len() != expected {
            return Err(FbgSampleError::BufferLength {
                wavelengths: self.wavelength_nm.len(),
                flags: self.valid.len(),
                expected,
            });
        }
        Ok(())
    }

    /// Whether the peak of core `c` at grating `j` is usable (flagged valid and finite).
    pub fn usable(&self, j: usize, c: usize) -> bool {
        let i = j * self.n_cores + c;
        self.valid.get(i).copied().unwrap_or(false)
            && self.wavelength_nm.get(i).is_some_and(|w| w.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cal() -> FbgCalibration {
        FbgCalibration {
            cores: (0..4)
                .map(|i| CoreSpec {
                    radius_m: if i == 0 { 0.0 } else { 35e-6 },
                    angle_rad: i as f64 * 2.0,
                })
                .collect(),
            grating_s_m: vec![0.1, 0.2, 0.3],
            base_wavelength_nm: vec![1550.0; 12],
            photoelastic: 0.22,
            thermal_per_k: 6.7e-6,
            spin_rad_per_m: 0.0,
            sensed_length_m: 1.0,
            active_length_m: 0.12,
        }
    }

    #[test]
    fn calibration_validates() {
        assert!(cal().validate().is_ok());
        let mut c = cal();
        c.base_wavelength_nm.pop();
        assert!(c.validate().unwrap_err().contains("base_wavelength_nm"));
    }

    #[test]
    fn sample_layout_checked() {
        let c = cal();
        let mut s = FbgSample {
            stamp: Stamp::default(),
            n_cores: 4,
            n_gratings: 3,
            wavelength_nm: vec![1550.0; 12],
            valid: vec![true; 12],
        };
        assert!(s.check(&c).is_ok());
        s.wavelength_nm[5] = f64::NAN;
        assert!(!s.usable(1, 1));
        assert!(s.usable(1, 2));
        s.n_cores = 7;
        assert!(matches!(s.check(&c), Err(FbgSampleError::Layout { .. })));
    }
}
