//! Wavelengths to strain, and the linear strain model of a (possibly helically spun)
//! multi-core fibre.
//!
//! # Conventions (shared with `endotwin_sim::fibre`)
//!
//! * Arc length s runs from the fibre's proximal end (s = 0) to the tip.
//! * The material frame (d1, d2, d3) has d3 along the tangent towards the tip. Its rotation
//!   rate per unit arc length is `u = kappa1 d1 + kappa2 d2 + tau d3` (Cosserat / Kirchhoff
//!   rod, `d_i' = u x d_i`), the same curvature vector and torsion as `endotwin_sim::truth::RodStrain`.
//!   A positive `kappa1` turns the tangent towards `-d2`; a positive `kappa2` turns it towards `+d1`.
//! * Core c sits at radius `r_c` and angle `theta_c(s) = angle_rad + spin * s` in the cross-section,
//!   measured from d1 towards d2 (position `r_c (cos theta, sin theta)` in (d1, d2)). The cores
//!   are fixed in the material frame, so the fibre twists with the rod.
//!
//! # Strain of a core (derivation)
//!
//! A core point is `X(s) = r(s) + x d1 + y d2` with `x = r cos theta(s)`, `y = r sin theta(s)`.
//! Differentiating with `d_i' = u x d_i`:
//!
//! `X' = (1 + eps_a + y kappa1 - x kappa2) d3 + r (spin + tau) (-sin theta d1 + cos theta d2)`,
//!
//! and in the unstrained straight fibre `|X0'|^2 = 1 + r^2 spin^2`. The core's strain is
//! `|X'| / |X0'| - 1`, which to first order in the strains is
//!
//! `eps_c = g (r (kappa1 sin theta - kappa2 cos theta) + r^2 spin tau) + eps_a`,  `g = 1 / (1 + r^2 spin^2)`
//!
//! (the axial term's own factor `g` differs from 1 by `r^2 spin^2`, about 1e-4, and is
//! neglected). The twist term `r^2 spin tau` is the axial component of the Saint-Venant
//! torsional shear strain `r tau` along a helix of pitch angle `atan(r spin)`; it is the
//! mechanism of twist sensing in spun multi-core fibres (J. P. Moore and M. D. Rogge,
//! "Shape sensing using multi-core fiber optic cable and parametric curve solutions",
//! Opt. Express 20(3), 2012; Froggatt et al., US 8,773,650). It is common to all outer
//! cores and absent in the central core, so the central core separates it from axial strain
//! and temperature.
//!
//! # Bragg shift
//!
//! `d(lambda) / lambda0 = (1 - p_e) eps + (alpha + xi) dT`. Dividing the measured relative
//! shift by `(1 - p_e)` gives `y_c = eps_c + (alpha + xi) dT / (1 - p_e)`: temperature and
//! axial strain are one common unknown `c`, solved together with the curvature and torsion
//! (this is the temperature compensation with the central core).

use endotwin_hal::FbgCalibration;

/// Coefficients of one core's normalised Bragg shift `y = a . [kappa1, kappa2, tau, c]`
/// at arc length `s_m` (see the module docs for the derivation).
pub fn core_coefficients(radius_m: f64, angle_rad: f64, spin_rad_per_m: f64, s_m: f64) -> [f64; 4] {
    let theta = angle_rad + spin_rad_per_m * s_m;
    let (sin_t, cos_t) = theta.sin_cos();
    let g = 1.0 / (1.0 + radius_m * radius_m * spin_rad_per_m * spin_rad_per_m);
    [
        g * radius_m * sin_t,
        -g * radius_m * cos_t,
        g * radius_m * radius_m * spin_rad_per_m,
        1.0,
    ]
}

/// Torsion from the value `tau_lin` that the linear model's least squares returns, keeping
/// the second-order geometric term: the exact core length gives `r^2 (spin tau + tau^2 / 2)`
/// (from `|X'|^2`, see the module docs) where the linear model has `r^2 spin tau`, so
/// `tau_lin = tau + tau^2 / (2 spin)` and `tau = -spin + sign(spin) sqrt(spin^2 + 2 spin tau_lin)`.
/// At 3 rad/m and 50 turns/m the correction is 0.014 rad/m, enough to matter once integrated
/// over a metre of fibre. Returns `tau_lin` unchanged for a straight fibre or out of range.
pub fn torsion_from_linear(tau_lin: f64, spin_rad_per_m: f64) -> f64 {
    let w = spin_rad_per_m;
    let rad = w * w + 2.0 * w * tau_lin;
    if w == 0.0 || !rad.is_finite() || rad <= 0.0 {
        return tau_lin;
    }
    -w + w.signum() * rad.sqrt()
}

/// The normalised shift `y = (lambda / lambda0 - 1) / (1 - p_e)` (strain plus the temperature
/// term), from a measured and a base wavelength in nanometres.
pub fn normalised_shift(wavelength_nm: f64, base_wavelength_nm: f64, photoelastic: f64) -> f64 {
    (wavelength_nm / base_wavelength_nm - 1.0) / (1.0 - photoelastic)
}

/// Standard deviation of `y` for a wavelength noise `noise_pm` (picometres) at base wavelength
/// `base_wavelength_nm`.
pub fn shift_sigma(noise_pm: f64, base_wavelength_nm: f64, photoelastic: f64) -> f64 {
    noise_pm * 1e-3 / (base_wavelength_nm * (1.0 - photoelastic))
}

/// Wavelength change (picometres) that one rad/m of torsion gives on outer core `c` of the
/// calibration at its base wavelength of grating 0: the torsion sensitivity of the fibre.
pub fn torsion_sensitivity_pm_per_rad_per_m(cal: &FbgCalibration, c: usize) -> f64 {
    let Some(core) = cal.cores.get(c) else {
        return 0.0;
    };
    let lambda0 = cal.base_wavelength_nm.get(c).copied().unwrap_or(0.0);
    let a = core_coefficients(core.radius_m, core.angle_rad, cal.spin_rad_per_m, 0.0);
    a[2] * (1.0 - cal.photoelastic) * lambda0 * 1e3
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bending_sign_matches_geometry() {
        // kappa1 > 0 turns the tangent towards -d2: the core on +d2 (theta = 90 deg) is outside
        // the bend and stretched.
        let a = core_coefficients(35e-6, std::f64::consts::FRAC_PI_2, 0.0, 0.0);
        assert!((a[0] - 35e-6).abs() < 1e-15 && a[1].abs() < 1e-15 && a[2] == 0.0);
        // kappa2 > 0 turns the tangent towards +d1: the core on +d1 is inside and compressed.
        let b = core_coefficients(35e-6, 0.0, 0.0, 0.0);
        assert!((b[1] + 35e-6).abs() < 1e-15);
    }

    #[test]
    fn shift_round_trip() {
        let y = normalised_shift(1550.0 * (1.0 + 0.78 * 1e-4), 1550.0, 0.22);
        assert!((y - 1e-4).abs() < 1e-15);
        assert!((shift_sigma(1.0, 1530.0, 0.22) - 8.38e-7).abs() < 1e-9);
    }

    #[test]
    fn second_order_torsion_inverts() {
        for w in [314.159, -314.159] {
            let tau = 3.0;
            let lin = tau + tau * tau / (2.0 * w);
            assert!((torsion_from_linear(lin, w) - tau).abs() < 1e-12);
        }
        assert_eq!(torsion_from_linear(2.0, 0.0), 2.0);
    }
}
