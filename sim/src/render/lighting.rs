//! Lighting as in a colonoscope: point lights at the tip beside the lens.
//!
//! Each light guide is a point source in the lens plane (camera z = 0) at `offset_m` from the
//! optical axis, evenly spaced in angle, emitting through a wide-angle light-guide lens
//! (radiant intensity `I0 (1 + cos(phi)) / 2`, phi from the camera's +z axis, so even the
//! wall beside the tip that the fisheye's corners see is lit). The irradiance on the wall
//! falls off with the inverse square of the distance, so the far lumen is the dark region:
//!
//! `E = I0 (1 + cos(phi)) / 2 * cos(incidence) / d^2`,
//!
//! and the pixel value (linear, before vignetting and gamma) is
//! `albedo * sum(E) + specular * sum(E * (n . h)^shininess)` (Lambert plus a Blinn-Phong lobe
//! for wet mucosa). `I0` is set so that with `intensity = 1` a wall facing the lens at
//! [`REFERENCE_DISTANCE_M`] has irradiance 1 (a well-exposed wall).

use crate::config::LightConfig;

use super::error::RenderError;

/// The most light guides the shader accepts.
pub const MAX_LIGHTS: usize = 8;

/// The distance at which `intensity = 1` exposes a facing wall to 1, in metres.
pub const REFERENCE_DISTANCE_M: f64 = 0.02;

/// Light positions (camera frame, metres) and the per-light radiant intensity `I0`.
#[derive(Debug, Clone, PartialEq)]
pub struct TipLights {
    /// Positions in the camera frame (OpenCV axes), metres.
    pub positions_m: Vec<[f64; 3]>,
    /// Radiant intensity of each light (irradiance units times m^2).
    pub i0: f64,
}

/// Checks a light configuration and places the lights.
pub fn tip_lights(lights: &LightConfig) -> Result<TipLights, RenderError> {
    let bad = |field: &'static str, reason: String| Err(RenderError::BadLights { field, reason });
    if lights.count == 0 || lights.count as usize > MAX_LIGHTS {
        return bad(
            "lights.count",
            format!("{} is not in 1..={MAX_LIGHTS}", lights.count),
        );
    }
    if !(lights.offset_m.is_finite() && (0.0..0.05).contains(&lights.offset_m)) {
        return bad(
            "lights.offset_m",
            format!("{} is not in [0, 0.05) m", lights.offset_m),
        );
    }
    if !(lights.intensity.is_finite() && lights.intensity >= 0.0) {
        return bad(
            "lights.intensity",
            format!("{} is not a finite value >= 0", lights.intensity),
        );
    }
    if !(lights.specular.is_finite() && lights.specular >= 0.0) {
        return bad(
            "lights.specular",
            format!("{} is not a finite value >= 0", lights.specular),
        );
    }
    if !(lights.shininess.is_finite() && lights.shininess >= 1.0) {
        return bad(
            "lights.shininess",
            format!("{} is not a finite value >= 1", lights.shininess),
        );
    }
    if !(lights.vignetting.is_finite() && (0.0..=1.0).contains(&lights.vignetting)) {
        return bad(
            "lights.vignetting",
            format!("{} is not in [0, 1]", lights.vignetting),
        );
    }
    let n = lights.count as usize;
    let positions_m = (0..n)
        .map(|i| {
            // Start on the +x axis (right of the lens) and go round.
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            [lights.offset_m * a.cos(), lights.offset_m * a.sin(), 0.0]
        })
        .collect();
    let i0 = lights.intensity * REFERENCE_DISTANCE_M * REFERENCE_DISTANCE_M / n as f64;
    Ok(TipLights { positions_m, i0 })
}

/// Vignetting factor at image radius `rho` (pixels from the principal point) for an image
/// whose corner is at `rho_corner`: `1 - v (rho / rho_corner)^2`.
pub fn vignetting(v: f64, rho: f64, rho_corner: f64) -> f64 {
    1.0 - v * (rho / rho_corner).powi(2)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Irradiance at wall point `p` with normal `n` (towards the lens) from the lights, by the
    /// module's law evaluated on the lights' actual positions.
    fn irradiance(l: &TipLights, p: [f64; 3], n: [f64; 3]) -> f64 {
        l.positions_m
            .iter()
            .map(|q| {
                let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
                let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let cos_phi = d[2] / r;
                let cos_inc = (-(d[0] * n[0] + d[1] * n[1] + d[2] * n[2]) / r).max(0.0);
                l.i0 * 0.5 * (1.0 + cos_phi) * cos_inc / (r * r)
            })
            .sum()
    }

    #[test]
    fn lights_sit_evenly_on_the_lens_ring() {
        let cfg = LightConfig {
            count: 3,
            offset_m: 0.004,
            ..LightConfig::default()
        };
        let l = tip_lights(&cfg).unwrap();
        assert_eq!(l.positions_m.len(), 3);
        for (i, p) in l.positions_m.iter().enumerate() {
            assert_eq!(p[2], 0.0, "light {i} is in the lens plane");
            assert!(
                (p[0].hypot(p[1]) - 0.004).abs() < 1e-15,
                "light {i} at the offset: {p:?}"
            );
            let q = l.positions_m[(i + 1) % 3];
            let chord = (p[0] - q[0]).hypot(p[1] - q[1]);
            assert!(
                (chord - 0.004 * 3f64.sqrt()).abs() < 1e-12,
                "120 degrees apart: {chord}"
            );
        }
        assert!(
            (l.positions_m[0][0] - 0.004).abs() < 1e-15 && l.positions_m[0][1] == 0.0,
            "the first on +x"
        );
    }

    #[test]
    fn exposure_is_set_by_intensity_and_falls_off_with_the_square_of_distance() {
        let facing = [0.0, 0.0, -1.0];
        let at = |d: f64| [0.0, 0.0, d];
        for count in [1, 2, 5] {
            // Lights on the axis: the facing wall at the reference distance gets `intensity`,
            // whatever the number of lights.
            let l = tip_lights(&LightConfig {
                count,
                offset_m: 0.0,
                intensity: 1.7,
                ..LightConfig::default()
            })
            .unwrap();
            assert!(
                (irradiance(&l, at(REFERENCE_DISTANCE_M), facing) - 1.7).abs() < 1e-12,
                "{count} lights"
            );
            assert!(
                (irradiance(&l, at(2.0 * REFERENCE_DISTANCE_M), facing) - 1.7 / 4.0).abs() < 1e-12
            );
            // On a ring of radius a every light is r = sqrt(D^2 + a^2) from the axis point at D,
            // seen at cos = D / r both from the light's axis and from the wall's normal.
            let a = LightConfig::default().offset_m;
            let l = tip_lights(&LightConfig {
                count,
                intensity: 1.0,
                ..LightConfig::default()
            })
            .unwrap();
            let (d, r) = (REFERENCE_DISTANCE_M, REFERENCE_DISTANCE_M.hypot(a));
            let want = d * d / (r * r) * 0.5 * (1.0 + d / r) * (d / r);
            let e = irradiance(&l, at(d), facing);
            assert!(
                (e - want).abs() < 1e-12 && e < 1.0,
                "{count} lights at the default offset: {e} vs {want}"
            );
        }
        // The wall beside the tip (phi = 90 degrees) still gets half the on-axis intensity.
        let l = tip_lights(&LightConfig {
            count: 1,
            offset_m: 0.0,
            intensity: 1.0,
            ..LightConfig::default()
        })
        .unwrap();
        let e = irradiance(&l, [REFERENCE_DISTANCE_M, 0.0, 0.0], [-1.0, 0.0, 0.0]);
        assert!((e - 0.5).abs() < 1e-12, "{e}");
        // Intensity 0 is darkness.
        let l = tip_lights(&LightConfig {
            intensity: 0.0,
            ..LightConfig::default()
        })
        .unwrap();
        assert_eq!(irradiance(&l, at(REFERENCE_DISTANCE_M), facing), 0.0);
    }

    #[test]
    fn vignetting_darkens_towards_the_corner() {
        assert_eq!(vignetting(0.3, 0.0, 90.0), 1.0);
        assert!((vignetting(0.3, 90.0, 90.0) - 0.7).abs() < 1e-15);
        assert!((vignetting(0.3, 45.0, 90.0) - (1.0 - 0.3 * 0.25)).abs() < 1e-15);
        assert_eq!(vignetting(0.0, 90.0, 90.0), 1.0);
    }

    #[test]
    fn bad_light_fields_are_named() {
        let e = tip_lights(&LightConfig {
            count: 0,
            ..LightConfig::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("lights.count"));
        let e = tip_lights(&LightConfig {
            vignetting: 2.0,
            ..LightConfig::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("lights.vignetting"));
    }
}
