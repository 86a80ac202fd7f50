//! The mesh as runs of consecutive triangles ([`Chunk`]), each with a bounding sphere and its
//! coarser versions ([`Level`]): the unit the view culling ([`super::cull`]) skips and the level
//! of detail ([`super::lod`]) coarsens. Both stages read these types; neither owns them.

use std::ops::Range;

/// A run of consecutive triangles with its bounding sphere (world frame).
#[derive(Debug, Clone, PartialEq)]
pub struct Chunk {
    /// Triangles `first .. first + count` of the mesh.
    pub triangles: Range<u32>,
    /// Centre of the bounding sphere, m.
    pub centre_m: [f64; 3],
    /// Radius of the bounding sphere, m.
    pub radius_m: f64,
    /// Coarser versions, finest first (empty unless the mesh is a ring sweep: see
    /// [`super::lod`]).
    pub levels: Vec<Level>,
}

/// A sphere holding every point `points()` yields: centred on their bounding box, radius to the
/// farthest (m).
pub fn bounding_sphere<I: Iterator<Item = [f64; 3]>>(points: impl Fn() -> I) -> ([f64; 3], f64) {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in points() {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let c = [
        0.5 * (lo[0] + hi[0]),
        0.5 * (lo[1] + hi[1]),
        0.5 * (lo[2] + hi[2]),
    ];
    let r = points()
        .map(|p| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt())
        .fold(0.0, f64::max);
    (c, r)
}

/// A coarser version of a chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct Level {
    /// Its triangles, as indices into the renderer's triangle list (after the mesh's own).
    pub triangles: Range<u32>,
    /// Largest distance of a dropped vertex from the coarse surface, m.
    pub max_shift_m: f64,
    /// Largest angle between a dropped vertex's normal and the interpolated one, rad.
    pub max_normal_rad: f64,
    /// Longest coarse edge along the lumen (between corresponding vertices of kept rings), m.
    pub max_span_m: f64,
}
