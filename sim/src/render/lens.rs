//! The camera's lens: the equidistant fisheye the renderer rasterises with, and the
//! [`CameraIntrinsics`] that describe it to the controller.
//!
//! The model is OpenCV's `cv::fisheye` (Kannala-Brandt, see [`endotwin_hal::LensModel`]):
//! theta is the angle between a ray and the optical axis, the image radius is
//! `f * theta_d` with `theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)`.
//! The focal length is chosen so that the image width spans `fov_deg` (with k = 0); the corners
//! then see about 99 degrees off axis for a square 140-degree image.

use endotwin_hal::{CameraIntrinsics, LensModel};

use crate::config::CameraConfig;

use super::error::RenderError;

/// Largest image side accepted, in pixels.
pub const MAX_SIDE_PX: u32 = 4096;

/// Checks a camera configuration and returns the intrinsics it describes.
pub fn intrinsics_from_config(camera: &CameraConfig) -> Result<CameraIntrinsics, RenderError> {
    if camera.width == 0 || camera.width > MAX_SIDE_PX {
        return Err(RenderError::BadCamera {
            field: "camera.width",
            reason: format!("{} is not in 1..={MAX_SIDE_PX}", camera.width),
        });
    }
    if camera.height == 0 || camera.height > MAX_SIDE_PX {
        return Err(RenderError::BadCamera {
            field: "camera.height",
            reason: format!("{} is not in 1..={MAX_SIDE_PX}", camera.height),
        });
    }
    if !(camera.fov_deg.is_finite() && camera.fov_deg > 1.0 && camera.fov_deg <= 200.0) {
        return Err(RenderError::BadCamera {
            field: "camera.fov_deg",
            reason: format!("{} is not in (1, 200] degrees", camera.fov_deg),
        });
    }
    if camera.distortion.iter().any(|k| !k.is_finite()) {
        return Err(RenderError::BadCamera {
            field: "camera.distortion",
            reason: format!("{:?} has a non-finite coefficient", camera.distortion),
        });
    }
    if !(camera.noise_std.is_finite() && camera.noise_std >= 0.0) {
        return Err(RenderError::BadCamera {
            field: "camera.noise_std",
            reason: format!("{} is not a finite value >= 0", camera.noise_std),
        });
    }
    if let Some(f) = camera.fov_mask_radius_frac {
        endotwin_hal::camera::validate_fov_mask(f).map_err(|reason| RenderError::BadCamera {
            field: "camera.fov_mask_radius_frac",
            reason,
        })?;
    }
    let mut k =
        CameraIntrinsics::equidistant(camera.width, camera.height, camera.fov_deg.to_radians());
    k.lens = LensModel::EquidistantFisheye {
        k: camera.distortion,
    };
    // theta_d(theta) must increase from 0 until it reaches the image corner (before
    // theta = pi), or some pixels would have no ray or two rays would share a pixel.
    let corner = corner_theta_d(&k);
    let kk = camera.distortion;
    let steps = 4000;
    let mut reached = false;
    for i in 0..=steps {
        let t = std::f64::consts::PI * i as f64 / steps as f64;
        let t2 = t * t;
        let d =
            1.0 + t2 * (3.0 * kk[0] + t2 * (5.0 * kk[1] + t2 * (7.0 * kk[2] + t2 * 9.0 * kk[3])));
        if d <= 0.0 {
            return Err(RenderError::BadCamera {
                field: "camera.distortion",
                reason: format!("theta_d(theta) stops increasing at theta = {t:.3} rad, before the image corner (theta_d = {corner:.3}), with k = {kk:?}"),
            });
        }
        let td = t * (1.0 + t2 * (kk[0] + t2 * (kk[1] + t2 * (kk[2] + t2 * kk[3]))));
        if td >= corner {
            reached = true;
            break;
        }
    }
    if !reached {
        return Err(RenderError::BadCamera {
            field: "camera.fov_deg",
            reason: format!("the image corner (theta_d = {corner:.3} rad) lies beyond 180 degrees off axis with k = {kk:?}"),
        });
    }
    Ok(k)
}

/// The distorted angle `theta_d` at the image corner (the largest in the image), in radians.
pub fn corner_theta_d(k: &CameraIntrinsics) -> f64 {
    let mx = k.cx.max(k.width as f64 - k.cx) / k.fx;
    let my = k.cy.max(k.height as f64 - k.cy) / k.fy;
    (mx * mx + my * my).sqrt()
}

/// The ray angle from the optical axis at the image corner, in radians (`None` if the lens
/// has no ray there).
pub fn corner_theta(k: &CameraIntrinsics) -> Option<f64> {
    let mx = k.cx.max(k.width as f64 - k.cx);
    let my = k.cy.max(k.height as f64 - k.cy);
    let ray = k.unproject([k.cx + mx, k.cy + my])?;
    let r = (ray[0] * ray[0] + ray[1] * ray[1]).sqrt();
    Some(r.atan2(ray[2]))
}

/// Applies a round field-of-view mask to a rendered frame (row-major `width` x `height`):
/// pixels outside the circle of radius `frac` x half the shorter side, centred on the image,
/// are black in `rgb` (3 bytes a pixel) and have no depth (NaN) in `depth_m`: a real scope's
/// image has no scene there. The test is [`endotwin_hal::camera::in_field_of_view`], the
/// one the controller's ROI applies, so the two agree pixel for pixel.
pub fn apply_fov_mask(rgb: &mut [u8], depth_m: &mut [f32], width: u32, height: u32, frac: f64) {
    let (w, h) = (width as usize, height as usize);
    for y in 0..h {
        for x in 0..w {
            if !endotwin_hal::camera::in_field_of_view(x, y, w, h, frac) {
                let i = y * w + x;
                if let Some(px) = rgb.get_mut(3 * i..3 * i + 3) {
                    px.fill(0);
                }
                if let Some(d) = depth_m.get_mut(i) {
                    *d = f32::NAN;
                }
            }
        }
    }
}

/// The distortion coefficients of a fisheye lens (zeros for other models).
pub fn distortion(k: &CameraIntrinsics) -> [f64; 4] {
    match &k.lens {
        LensModel::EquidistantFisheye { k } => *k,
        LensModel::Pinhole => [0.0; 4],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_lens_is_140_degrees_with_99_degree_corners() {
        let k = intrinsics_from_config(&CameraConfig::default()).unwrap();
        let edge = k.unproject([k.width as f64, k.cy]).unwrap();
        assert!((edge[0].atan2(edge[2]).to_degrees() - 70.0).abs() < 1e-9);
        let c = corner_theta(&k).unwrap().to_degrees();
        assert!((c - 70.0 * 2f64.sqrt()).abs() < 1e-6, "{c}");
    }

    #[test]
    fn bad_fields_are_named() {
        let bad = CameraConfig {
            width: 0,
            ..CameraConfig::default()
        };
        assert!(intrinsics_from_config(&bad)
            .unwrap_err()
            .to_string()
            .contains("camera.width"));
        let bad = CameraConfig {
            distortion: [-1.0, 0.0, 0.0, 0.0],
            ..CameraConfig::default()
        };
        assert!(intrinsics_from_config(&bad)
            .unwrap_err()
            .to_string()
            .contains("camera.distortion"));
        let bad = CameraConfig {
            noise_std: f64::NAN,
            ..CameraConfig::default()
        };
        assert!(intrinsics_from_config(&bad)
            .unwrap_err()
            .to_string()
            .contains("camera.noise_std"));
        let bad = CameraConfig {
            fov_mask_radius_frac: Some(-0.5),
            ..CameraConfig::default()
        };
        assert!(intrinsics_from_config(&bad)
            .unwrap_err()
            .to_string()
            .contains("camera.fov_mask_radius_frac"));
    }

    #[test]
    fn fov_mask_blackens_the_corners_and_keeps_the_circle() {
        let (w, h) = (40u32, 30u32);
        let mut rgb = vec![200u8; (3 * w * h) as usize];
        let mut depth = vec![0.1f32; (w * h) as usize];
        apply_fov_mask(&mut rgb, &mut depth, w, h, 1.0);
        // Corners out, centre and the middle of the long sides' inscribed circle in.
        for (x, y, inside) in [
            (0, 0, false),
            (39, 29, false),
            (20, 15, true),
            (20, 0, true),
            (4, 15, false),
            (5, 15, true),
        ] {
            let i = (y * w + x) as usize;
            assert_eq!(depth[i].is_finite(), inside, "({x}, {y})");
            assert_eq!(rgb[3 * i] == 200, inside, "({x}, {y})");
        }
    }
}
