//! The camera's path through a phantom: poses along the centreline from entry to far end, at
//! evenly spaced arc lengths, optionally with a seeded random lateral offset (up to
//! [`MAX_OFFSET_FRACTION`] of the local lumen radius), view tilt (up to [`MAX_TILT_DEG`] off the
//! tangent) and roll. The flythrough datasets ([`crate::dataset`]) and the rendering benchmark
//! ([`super::bench_render`]) fly these poses.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::error::RenderError;
use crate::phantom::Phantom;
use crate::rng::SimRng;

/// Largest lateral offset from the centreline, as a fraction of the local radius.
pub const MAX_OFFSET_FRACTION: f64 = 0.5;
/// Largest angle between the view direction and the centreline's tangent, in degrees.
pub const MAX_TILT_DEG: f64 = 35.0;
/// A camera pose on the flythrough.
#[derive(Debug, Clone, PartialEq)]
pub struct FlyPose {
    /// World from camera (OpenCV camera axes).
    pub world_from_camera: Isometry3<f64>,
    /// Arc length of the centreline point the pose was drawn at, in metres.
    pub s_m: f64,
}

/// Centreline arc lengths (the phantom's `s_m` if consistent, else cumulative chord lengths).
fn arc_lengths(phantom: &Phantom) -> Result<Vec<f64>, RenderError> {
    let pts = &phantom.centreline.points;
    let bad = |reason: String| RenderError::BadMesh {
        phantom: phantom.name.clone(),
        reason,
    };
    if pts.len() < 2 {
        return Err(bad(format!(
            "centreline has {} points, need at least 2",
            pts.len()
        )));
    }
    if pts.iter().flatten().any(|c| !c.is_finite()) {
        return Err(bad("centreline has a non-finite point".into()));
    }
    let s = &phantom.centreline.s_m;
    if s.len() == pts.len() && s.windows(2).all(|w| w[1] > w[0]) {
        return Ok(s.clone());
    }
    let mut acc = vec![0.0];
    for w in pts.windows(2) {
        let d = Vector3::from(w[1]) - Vector3::from(w[0]);
        acc.push(acc.last().copied().unwrap_or(0.0) + d.norm());
    }
    if acc.windows(2).any(|w| w[1] <= w[0]) {
        return Err(bad("centreline has repeated points".into()));
    }
    Ok(acc)
}

/// Point, unit tangent and radius of the centreline at arc length `s` (linear interpolation).
fn centreline_at(phantom: &Phantom, s_all: &[f64], s: f64) -> (Vector3<f64>, Vector3<f64>, f64) {
    let pts = &phantom.centreline.points;
    let i = match s_all.binary_search_by(|v| v.total_cmp(&s)) {
        Ok(i) => i.min(pts.len() - 2),
        Err(i) => i.saturating_sub(1).min(pts.len() - 2),
    };
    let (a, b) = (Vector3::from(pts[i]), Vector3::from(pts[i + 1]));
    let f = ((s - s_all[i]) / (s_all[i + 1] - s_all[i])).clamp(0.0, 1.0);
    let p = a + (b - a) * f;
    // Tangent: chord over a window of about one radius, for smoothness.
    let j0 = i.saturating_sub(2);
    let j1 = (i + 3).min(pts.len() - 1);
    let t = (Vector3::from(pts[j1]) - Vector3::from(pts[j0])).normalize();
    let radii = &phantom.centreline.radius_m;
    let r = if radii.len() == pts.len() {
        radii[i] + (radii[i + 1] - radii[i]) * f
    } else {
        0.0
    };
    (p, t, r)
}

/// A rotation whose third column (camera z) is `z`, rolled by `roll` about it.
fn look_along(z: Vector3<f64>, roll: f64) -> UnitQuaternion<f64> {
    let helper = if z.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x0 = helper.cross(&z).normalize();
    let y0 = z.cross(&x0);
    let (s, c) = roll.sin_cos();
    let x = x0 * c + y0 * s;
    let y = z.cross(&x);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(
        &[x, y, z],
    )))
}

/// `frames` poses along the centreline, from just past the entry to one radius before the far
/// end. With `rng` each gets a random lateral offset, tilt and roll; without, the camera is on
/// the centreline looking along the tangent.
pub fn centreline_poses(
    phantom: &Phantom,
    frames: usize,
    mut rng: Option<&mut SimRng>,
) -> Result<Vec<FlyPose>, RenderError> {
    let s_all = arc_lengths(phantom)?;
    let total = s_all[s_all.len() - 1];
    let (_, _, r0) = centreline_at(phantom, &s_all, total);
    let r_end = if r0 > 0.0 { r0 } else { 0.02 };
    let (s0, s1) = (0.05 * total, (total - 1.5 * r_end).max(0.1 * total));
    let mut out = Vec::with_capacity(frames);
    for i in 0..frames {
        let s = if frames == 1 {
            s0
        } else {
            s0 + (s1 - s0) * i as f64 / (frames - 1) as f64
        };
        let (p, t, r) = centreline_at(phantom, &s_all, s);
        let (pos, dir, roll) = match rng.as_deref_mut() {
            Some(rng) => {
                let q = look_along(t, 0.0);
                let (ex, ey) = (q * Vector3::x(), q * Vector3::y());
                let a = rng.range(0.0, std::f64::consts::TAU);
                let rad = MAX_OFFSET_FRACTION * r * rng.uniform().sqrt();
                let pos = p + (ex * a.cos() + ey * a.sin()) * rad;
                let tilt = MAX_TILT_DEG.to_radians() * rng.uniform().sqrt();
                let az = rng.range(0.0, std::f64::consts::TAU);
                let dir =
                    (t * tilt.cos() + (ex * az.cos() + ey * az.sin()) * tilt.sin()).normalize();
                (pos, dir, rng.range(0.0, std::f64::consts::TAU))
            }
            None => (p, t, 0.0),
        };
        out.push(FlyPose {
            world_from_camera: Isometry3::from_parts(
                Translation3::from(pos),
                look_along(dir, roll),
            ),
            s_m: s,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Material;
    use crate::render::testmesh;

    #[test]
    fn poses_stay_inside_the_lumen_and_are_seeded() {
        let p =
            testmesh::bent_closed_tube(|_| 0.025, 0.2, 0.15, 1.2, 24, 0.005, Material::Silicone);
        let a = centreline_poses(&p, 20, Some(&mut SimRng::new(3))).unwrap();
        let b = centreline_poses(&p, 20, Some(&mut SimRng::new(3))).unwrap();
        assert_eq!(a, b);
        let s_all = arc_lengths(&p).unwrap();
        for pose in &a {
            let (c, t, r) = centreline_at(&p, &s_all, pose.s_m);
            let d = pose.world_from_camera.translation.vector - c;
            let lateral = (d - t * d.dot(&t)).norm();
            assert!(
                lateral <= MAX_OFFSET_FRACTION * r + 1e-3,
                "{lateral} vs {r}"
            );
            let z = pose.world_from_camera.rotation * Vector3::z();
            assert!(z.dot(&t) >= MAX_TILT_DEG.to_radians().cos() - 0.05);
        }
    }
}
