//! Exact view culling of the phantom mesh for the fisheye camera.
//!
//! The vertex shader (`scene.wgsl`) sends every vertex whose ray angle from the optical axis
//! exceeds the clip angle `theta_clip`, or whose distance exceeds the far distance, past the far
//! plane (clip z > 1); a triangle whose three vertices are all there is clipped whole and writes
//! nothing. The mesh is split into runs of consecutive triangles ([`Chunk`]), each with a
//! bounding sphere; a chunk whose sphere lies wholly outside the clip cone, or wholly beyond the
//! far distance, holds only such triangles and is not drawn. The frame is therefore the same as
//! drawing the whole mesh (the remaining triangles are drawn in their original order), only
//! cheaper: the part of the lumen behind the tip (about 1.3 of the 1.6 m of Task 3 late in a
//! run) costs no vertex work.
//!
//! Runs of consecutive triangles are compact for the swept-tube phantoms (ring after ring); for
//! a mesh file in arbitrary order the spheres are large and little is culled, which is still
//! exact.

use std::ops::Range;

use nalgebra::{Isometry3, Point3};

pub use super::chunk::{bounding_sphere, Chunk};
use super::lod::LodRule;

/// Triangles per chunk: about 13 rings of a 40-vertex tube (50 mm of a builtin phantom).
pub const CHUNK_TRIANGLES: usize = 1024;

/// Angular safety margin of the cone test, rad (the shader compares in f32).
const MARGIN_RAD: f64 = 1e-3;

/// Splits the mesh into chunks of at most `per_chunk` consecutive triangles.
pub fn chunks(vertices: &[[f64; 3]], triangles: &[[u32; 3]], per_chunk: usize) -> Vec<Chunk> {
    let per_chunk = per_chunk.max(1);
    let mut out = Vec::with_capacity(triangles.len().div_ceil(per_chunk));
    for (k, run) in triangles.chunks(per_chunk).enumerate() {
        let (c, r) = bounding_sphere(|| run.iter().flatten().map(|&i| vertices[i as usize]));
        let first = (k * per_chunk) as u32;
        out.push(Chunk {
            triangles: first..first + run.len() as u32,
            centre_m: c,
            radius_m: r,
            levels: Vec::new(),
        });
    }
    out
}

/// Whether any point of the sphere (`centre` in the camera frame, z forward) can be within
/// `theta_clip` of the optical axis and within `far_m` of the lens.
pub fn sphere_visible(centre: &Point3<f64>, radius_m: f64, theta_clip: f64, far_m: f64) -> bool {
    let d = centre.coords.norm();
    if d <= radius_m {
        return true;
    }
    if d - radius_m > far_m {
        return false;
    }
    let angle = centre.x.hypot(centre.y).atan2(centre.z);
    let half = (radius_m / d).asin();
    angle - half <= theta_clip + MARGIN_RAD
}

/// Triangle ranges to draw for a camera at `world_from_camera`: the visible chunks, adjacent
/// ones merged, in mesh order. With `lod`, each visible chunk is drawn at the coarsest of its
/// levels the rule allows (see [`super::lod`]); without, always whole (the exact mesh).
pub fn visible_ranges(
    chunks: &[Chunk],
    world_from_camera: &Isometry3<f64>,
    theta_clip: f64,
    far_m: f64,
    lod: Option<&LodRule>,
) -> Vec<Range<u32>> {
    let cam_from_world = world_from_camera.inverse();
    let mut out: Vec<Range<u32>> = Vec::new();
    for c in chunks {
        let p = cam_from_world * Point3::from(c.centre_m);
        if !sphere_visible(&p, c.radius_m, theta_clip, far_m) {
            continue;
        }
        let tris = match lod.and_then(|rule| rule.choose(c, &p, theta_clip)) {
            Some(level) => level.triangles.clone(),
            None => c.triangles.clone(),
        };
        match out.last_mut() {
            Some(last) if last.end == tris.start => last.end = tris.end,
            _ => out.push(tris),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    /// The shader's rule for one vertex (camera frame): beyond the far plane?
    fn beyond(p: &Point3<f64>, theta_clip: f64, far: f64) -> bool {
        p.x.hypot(p.y).atan2(p.z) > theta_clip || p.coords.norm() > far
    }

    #[test]
    fn culled_chunks_hold_only_clipped_triangles() {
        // A wavy tube of 60 rings x 16 vertices, seen from many poses.
        let (rings, nv) = (60usize, 16usize);
        let mut v = Vec::new();
        for i in 0..rings {
            let z = 0.004 * i as f64;
            for k in 0..nv {
                let a = k as f64 * std::f64::consts::TAU / nv as f64;
                v.push([0.02 * a.cos() + 0.01 * (8.0 * z).sin(), 0.02 * a.sin(), z]);
            }
        }
        let mut t = Vec::new();
        for i in 0..rings - 1 {
            for k in 0..nv {
                let (a, b) = ((i * nv + k) as u32, (i * nv + (k + 1) % nv) as u32);
                t.push([a, b, a + nv as u32]);
                t.push([b, b + nv as u32, a + nv as u32]);
            }
        }
        let ch = chunks(&v, &t, 40);
        assert_eq!(ch.iter().map(|c| c.triangles.len()).sum::<usize>(), t.len());
        let mut culled_any = false;
        for step in 0..40 {
            let s = step as f64;
            let pose = Isometry3::from_parts(
                Translation3::new(0.003 * (s * 0.7).sin(), 0.002 * s.cos(), 0.006 * s),
                UnitQuaternion::from_scaled_axis(Vector3::new(
                    0.3 * (s * 0.4).sin(),
                    0.2 * (s * 0.9).cos(),
                    0.1 * s,
                )),
            );
            for theta_clip in [1.2, 2.0, 2.8] {
                for far in [0.05, 20.0] {
                    let ranges = visible_ranges(&ch, &pose, theta_clip, far, None);
                    let inv = pose.inverse();
                    for (j, tri) in t.iter().enumerate() {
                        let drawn = ranges.iter().any(|r| r.contains(&(j as u32)));
                        if !drawn {
                            culled_any = true;
                            let all_beyond = tri.iter().all(|&i| {
                                beyond(&(inv * Point3::from(v[i as usize])), theta_clip, far)
                            });
                            assert!(all_beyond, "triangle {j} culled but visible at step {step}, clip {theta_clip}, far {far}");
                        }
                    }
                    // Ranges are in order and disjoint.
                    assert!(ranges.windows(2).all(|w| w[0].end < w[1].start));
                }
            }
        }
        assert!(culled_any, "the test never exercised culling");
    }

    #[test]
    fn sphere_test_edges() {
        // Lens inside the sphere: always drawn.
        assert!(sphere_visible(
            &Point3::new(0.0, 0.0, -0.01),
            0.02,
            0.5,
            20.0
        ));
        // Straight behind, small sphere: culled for any clip angle short of pi.
        assert!(!sphere_visible(
            &Point3::new(0.0, 0.0, -1.0),
            0.1,
            2.8,
            20.0
        ));
        // Ahead: drawn; beyond far: culled.
        assert!(sphere_visible(&Point3::new(0.0, 0.0, 1.0), 0.1, 0.1, 20.0));
        assert!(!sphere_visible(
            &Point3::new(0.0, 0.0, 30.0),
            0.1,
            1.0,
            20.0
        ));
    }
}
