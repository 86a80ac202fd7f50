//! Level of detail for swept-tube phantoms: distant stretches of the lumen drawn from every
//! second, fourth, eighth or sixteenth ring, with a stated bound on the error.
//!
//! # Why
//!
//! Looking down the lumen, most of the triangles in view are far away and smaller than a
//! pixel: measured on Task 1 views, 88-93 % of the front-facing triangles inside the image
//! cover less than one pixel (most less than a tenth), at a median distance of 300-430 mm;
//! about 1 500 triangles cover the other pixels. The software rasteriser pays for every
//! triangle (vertex shading, set-up, and at least one 4 x 4 block of fragment work), so those
//! far triangles, not the pixels, set the frame time.
//!
//! # What is drawn instead
//!
//! The builtin and generated phantoms are sweeps of rings of `per_ring` vertices along the
//! centreline ([`detect`] recognises the sweep's exact triangle pattern; any other mesh is drawn
//! as it is). Their triangles are cut into chunks of [`ROWS_PER_CHUNK`] rows of quads. For each
//! chunk, coarser levels keep every `step`-th ring (2, 4, 8, 16; the chunk's first and last
//! rings always) and join consecutive kept rings with the same quad pattern. All levels use
//! the original vertices and normals, and every level keeps the chunk's boundary rings whole,
//! so neighbouring chunks at different levels meet without cracks, and the coarse triangles
//! lie inside the chunk's bounding sphere (the culling of [`super::cull`] stays exact).
//!
//! # The error bound
//!
//! For each level the build records the largest distance of a dropped vertex from the coarse
//! surface (its point on the coarse edge between the kept rings, an upper bound on the
//! distance to the coarse triangles), and the largest angle between a dropped vertex's normal
//! and the normal the coarse triangles interpolate there. When drawing, a chunk uses the
//! coarsest level whose displacement, seen from the lens at the chunk's nearest possible
//! distance and magnified by the lens's largest local scale (pixels per radian, radial or
//! tangential) at the chunk's largest possible off-axis angle, is at most [`MAX_SHIFT_PX`],
//! whose coarse edges are at most [`MAX_SPAN_PX`] long in the image, and whose normal error is
//! at most [`MAX_NORMAL_RAD`] or whose coarse edges are at most [`MAX_SUBPIXEL_SPAN_PX`] long.
//! A chunk around the lens is always drawn whole. The per-pixel ray-plane depth then moves by the displacement (more at grazing
//! incidence), and the shading by the normal error; see the module doc of `render` for the
//! measured effect on frames and depth.

use nalgebra::Point3;

pub use super::chunk::Level;
use super::chunk::{bounding_sphere, Chunk};

/// Rows of quads per chunk (16 rings of 4 mm on the builtin phantoms: 64 mm of lumen).
pub const ROWS_PER_CHUNK: usize = 16;

/// The ring steps of the coarser levels.
pub const STEPS: [usize; 4] = [2, 4, 8, 16];

/// The largest image displacement a coarser level may cause, in pixels.
pub const MAX_SHIFT_PX: f64 = 0.25;

/// The largest shading-normal error a coarser level may cause, in radians (2 degrees: at most
/// 3.5 % of a diffuse term lit at grazing incidence), unless its coarse edges are sub-pixel.
pub const MAX_NORMAL_RAD: f64 = 2.0 * std::f64::consts::PI / 180.0;

/// The longest a coarse edge may be in the image, pixels. The renderer draws straight-edged
/// triangles between exactly projected vertices and intersects each pixel's ray with its
/// triangle's plane; the fisheye bends long edges, so a long coarse triangle would hand pixels
/// to the wrong plane, or leave a hole where its fragments fail the wrap-around test.
pub const MAX_SPAN_PX: f64 = 4.0;

/// Coarse edges shorter than this in the image (pixels) may smooth the normals by any angle:
/// the detail they drop (a fold's flank, say) is smaller than a pixel, so a pixel shows one
/// point sample of it either way.
pub const MAX_SUBPIXEL_SPAN_PX: f64 = 1.0;

/// A swept tube: vertices `i * per_ring + k` (ring `i`, vertex `k`), triangles `2 * (i *
/// per_ring + k)` and the next one the quad between rings `i` and `i + 1` at `k`, first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RingLayout {
    /// Number of rings.
    pub rings: usize,
    /// Vertices per ring.
    pub per_ring: usize,
}

impl RingLayout {
    /// The two triangles of the quad between rings `i` and `j` at vertex `k` (wound as the
    /// phantom sweep winds them: normals into the lumen).
    fn quad(&self, i: usize, j: usize, k: usize) -> [[u32; 3]; 2] {
        let nv = self.per_ring;
        let a = (i * nv + k) as u32;
        let b = (i * nv + (k + 1) % nv) as u32;
        let c = (j * nv + k) as u32;
        let d = (j * nv + (k + 1) % nv) as u32;
        [[a, c, b], [b, c, d]]
    }

    /// Triangles of the sweep part (the rest, e.g. an end cap, follows them).
    pub fn sweep_triangles(&self) -> usize {
        2 * self.per_ring * (self.rings - 1)
    }
}

/// Recognises the ring sweep of the phantom generator (`phantom::sweep_tube`) at the start of
/// `triangles`: returns its layout if at least two rows of quads follow the pattern exactly.
pub fn detect(triangles: &[[u32; 3]], vertices: usize) -> Option<RingLayout> {
    let nv = triangles.first()?[1] as usize;
    if nv < 3 {
        return None;
    }
    let probe = RingLayout {
        rings: 2,
        per_ring: nv,
    };
    let mut rows = 0;
    'rows: while 2 * nv * (rows + 1) <= triangles.len() && (rows + 2) * nv <= vertices {
        for k in 0..nv {
            let q = probe.quad(rows, rows + 1, k);
            let at = 2 * (rows * nv + k);
            if triangles[at] != q[0] || triangles[at + 1] != q[1] {
                break 'rows;
            }
        }
        rows += 1;
    }
    (rows >= 2).then_some(RingLayout {
        rings: rows + 1,
        per_ring: nv,
    })
}

fn lerp(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + t * (b[0] - a[0]),
        a[1] + t * (b[1] - a[1]),
        a[2] + t * (b[2] - a[2]),
    ]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn angle(a: [f64; 3], b: [f64; 3]) -> f64 {
    let (na, nb) = (dist(a, [0.0; 3]), dist(b, [0.0; 3]));
    if na == 0.0 || nb == 0.0 {
        return std::f64::consts::PI;
    }
    let c = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) / (na * nb);
    c.clamp(-1.0, 1.0).acos()
}

/// Chunks of the sweep part of `layout` with their coarser levels, and the coarse triangles
/// (to be appended after the mesh's `mesh_triangles` triangles, whose indices the levels use).
pub fn ring_chunks(
    vertices: &[[f64; 3]],
    normals: &[[f32; 3]],
    layout: &RingLayout,
    mesh_triangles: usize,
) -> (Vec<Chunk>, Vec<[u32; 3]>) {
    let nv = layout.per_ring;
    let rows = layout.rings - 1;
    let v = |i: usize, k: usize| vertices[i * nv + k];
    let n = |i: usize, k: usize| {
        let m = normals[i * nv + k];
        [m[0] as f64, m[1] as f64, m[2] as f64]
    };
    let mut chunks = Vec::new();
    let mut extra: Vec<[u32; 3]> = Vec::new();
    let mut r0 = 0;
    while r0 < rows {
        let r1 = (r0 + ROWS_PER_CHUNK).min(rows);
        // Bounding sphere of the chunk's rings r0..=r1.
        let (c, radius) = bounding_sphere(|| vertices[r0 * nv..(r1 + 1) * nv].iter().copied());
        let mut levels = Vec::new();
        for step in STEPS {
            if step > r1 - r0 {
                break;
            }
            let mut kept: Vec<usize> = (r0..r1).step_by(step).collect();
            kept.push(r1);
            let first = (mesh_triangles + extra.len()) as u32;
            let (mut shift, mut normal, mut span) = (0.0f64, 0.0f64, 0.0f64);
            for w in kept.windows(2) {
                let (ra, rb) = (w[0], w[1]);
                for k in 0..nv {
                    extra.extend(layout.quad(ra, rb, k));
                    span = span.max(dist(v(ra, k), v(rb, k)));
                    for r in ra + 1..rb {
                        let t = (r - ra) as f64 / (rb - ra) as f64;
                        shift = shift.max(dist(v(r, k), lerp(v(ra, k), v(rb, k), t)));
                        normal = normal.max(angle(n(r, k), lerp(n(ra, k), n(rb, k), t)));
                    }
                }
            }
            levels.push(Level {
                triangles: first..(mesh_triangles + extra.len()) as u32,
                max_shift_m: shift,
                max_normal_rad: normal,
                max_span_m: span,
            });
        }
        let first = (2 * nv * r0) as u32;
        chunks.push(Chunk {
            triangles: first..(2 * nv * r1) as u32,
            centre_m: c,
            radius_m: radius,
            levels,
        });
        r0 = r1;
    }
    (chunks, extra)
}

/// When a chunk may be drawn coarser: the lens's pixel scale and the error limits.
#[derive(Debug, Clone, PartialEq)]
pub struct LodRule {
    /// Pixels per radian at the image centre (the larger focal length).
    pub focal_px: f64,
    /// The fisheye's distortion k1..k4 (theta_d = theta (1 + k1 theta^2 + ...)).
    pub k: [f64; 4],
    /// Largest image displacement allowed, px.
    pub max_shift_px: f64,
    /// Largest normal error allowed, rad.
    pub max_normal_rad: f64,
}

impl LodRule {
    /// The limits of this module with the lens `focal_px`, `k`.
    pub fn new(focal_px: f64, k: [f64; 4]) -> Self {
        Self {
            focal_px,
            k,
            max_shift_px: MAX_SHIFT_PX,
            max_normal_rad: MAX_NORMAL_RAD,
        }
    }

    /// The largest local magnification of the lens, px per radian of view angle, over view
    /// angles up to `theta`: the radial one `f dtheta_d/dtheta` or the tangential one
    /// `f theta_d / sin theta` (1.57 f at 90 degrees for the equidistant lens).
    pub fn scale_up_to(&self, theta: f64) -> f64 {
        let k = self.k;
        let mut s: f64 = 1.0;
        let n = 32;
        for i in 0..=n {
            let t = theta.max(0.0) * i as f64 / n as f64;
            let t2 = t * t;
            let td = t * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))));
            let dtd =
                1.0 + t2 * (3.0 * k[0] + t2 * (5.0 * k[1] + t2 * (7.0 * k[2] + t2 * 9.0 * k[3])));
            let tangential = if t > 1e-9 { td / t.sin() } else { 1.0 };
            s = s.max(dtd.abs()).max(tangential.abs());
        }
        self.focal_px * s
    }

    /// The coarsest level of `chunk` allowed when its bounding sphere's centre is `centre`
    /// (camera frame, m) and the view is clipped at `theta_clip`: the chunk's own triangles
    /// (`None`) or one of its levels.
    pub fn choose<'a>(
        &self,
        chunk: &'a Chunk,
        centre: &Point3<f64>,
        theta_clip: f64,
    ) -> Option<&'a Level> {
        if chunk.levels.is_empty() {
            return None;
        }
        let d = centre.coords.norm();
        let near = d - chunk.radius_m;
        if near <= 0.0 {
            return None;
        }
        let half = (chunk.radius_m / d).asin();
        let theta = (centre.x.hypot(centre.y).atan2(centre.z) + half).min(theta_clip);
        let px_per_m = self.scale_up_to(theta) / near;
        chunk.levels.iter().rev().find(|l| {
            let span_px = l.max_span_m * px_per_m;
            l.max_shift_m * px_per_m <= self.max_shift_px
                && span_px <= MAX_SPAN_PX
                && (l.max_normal_rad <= self.max_normal_rad || span_px <= MAX_SUBPIXEL_SPAN_PX)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{BuiltinPhantom, Material};
    use crate::phantom::Phantom;

    #[test]
    fn the_builtin_sweeps_are_recognised_and_other_meshes_are_not() {
        for b in [
            BuiltinPhantom::Task1,
            BuiltinPhantom::Task2,
            BuiltinPhantom::Task3,
        ] {
            let p = Phantom::builtin(b);
            let l = detect(&p.mesh.triangles, p.mesh.vertices.len()).expect("a sweep");
            assert!(
                l.per_ring >= 6 && l.rings * l.per_ring <= p.mesh.vertices.len(),
                "{l:?}"
            );
            // Everything after the sweep is the end cap (one fan of per_ring triangles) or nothing.
            let rest = p.mesh.triangles.len() - l.sweep_triangles();
            assert!(
                rest == 0 || rest == l.per_ring,
                "{rest} triangles after the sweep"
            );
        }
        // The renderer tests' tubes are sweeps of the same pattern.
        let t = crate::render::testmesh::straight_closed_tube(
            0.02,
            0.0,
            0.1,
            8,
            0.02,
            Material::Silicone,
        );
        assert_eq!(
            detect(&t.mesh.triangles, t.mesh.vertices.len()).map(|l| l.per_ring),
            Some(8)
        );
        // The same triangles in another order, or wound the other way, are not.
        let mut shuffled = t.mesh.triangles.clone();
        shuffled.reverse();
        assert_eq!(detect(&shuffled, t.mesh.vertices.len()), None);
        let flipped: Vec<[u32; 3]> = t
            .mesh
            .triangles
            .iter()
            .map(|&[a, b, c]| [a, c, b])
            .collect();
        assert_eq!(detect(&flipped, t.mesh.vertices.len()), None);
        assert_eq!(detect(&[], 0), None);
    }

    #[test]
    fn levels_cover_the_chunk_and_bound_their_error() {
        let p = Phantom::builtin(BuiltinPhantom::Task3);
        let l = detect(&p.mesh.triangles, p.mesh.vertices.len()).unwrap();
        let normals = vec![[0.0f32, 0.0, 1.0]; p.mesh.vertices.len()];
        let base = p.mesh.triangles.len();
        let (chunks, extra) = ring_chunks(&p.mesh.vertices, &normals, &l, base);
        assert_eq!(
            chunks.last().unwrap().triangles.end as usize,
            l.sweep_triangles()
        );
        for c in &chunks {
            let rows = c.triangles.len() / (2 * l.per_ring);
            for lv in &c.levels {
                let tris =
                    &extra[lv.triangles.start as usize - base..lv.triangles.end as usize - base];
                // Every coarse triangle uses the chunk's vertices only, and lies in its sphere.
                for t in tris {
                    for &i in t {
                        let q = p.mesh.vertices[i as usize];
                        assert!(dist(q, c.centre_m) <= c.radius_m + 1e-12);
                    }
                }
                assert!(
                    tris.len() < c.triangles.len() && tris.len() >= 2 * l.per_ring,
                    "{} of {}",
                    tris.len(),
                    c.triangles.len()
                );
                assert!(rows >= 2);
                // The bound is a real bound: every dropped vertex is within it of its coarse
                // edge, checked here independently by a point-to-segment distance.
                for w in tris.chunks(2 * l.per_ring) {
                    let (ra, rb) = (w[0][0] as usize / l.per_ring, w[0][1] as usize / l.per_ring);
                    for r in ra + 1..rb {
                        for k in 0..l.per_ring {
                            let (a, b, q) = (
                                p.mesh.vertices[ra * l.per_ring + k],
                                p.mesh.vertices[rb * l.per_ring + k],
                                p.mesh.vertices[r * l.per_ring + k],
                            );
                            let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                            let t = ((q[0] - a[0]) * ab[0]
                                + (q[1] - a[1]) * ab[1]
                                + (q[2] - a[2]) * ab[2])
                                / (ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]);
                            let seg = dist(q, lerp(a, b, t.clamp(0.0, 1.0)));
                            assert!(seg <= lv.max_shift_m + 1e-12, "{seg} > {}", lv.max_shift_m);
                        }
                    }
                }
            }
        }
        // Task 3's folds (3 mm) make the 16-ring level of a folded chunk shift by millimetres.
        assert!(chunks
            .iter()
            .any(|c| c.levels.last().is_some_and(|lv| lv.max_shift_m > 1e-3)));
    }

    #[test]
    fn the_rule_keeps_near_chunks_whole_and_coarsens_far_ones() {
        let rule = LodRule::new(52.4, [0.0; 4]);
        // Equidistant lens: tangential scale theta / sin theta.
        assert!(
            (rule.scale_up_to(std::f64::consts::FRAC_PI_2) / 52.4 - std::f64::consts::FRAC_PI_2)
                .abs()
                < 1e-9
        );
        let lv = |s: f64| Level {
            triangles: 0..1,
            max_shift_m: s,
            max_normal_rad: 0.0,
            max_span_m: 0.01,
        };
        let c = Chunk {
            triangles: 0..10,
            centre_m: [0.0; 3],
            radius_m: 0.03,
            levels: vec![lv(1e-4), lv(1e-3), lv(4e-3)],
        };
        // Around the lens: whole.
        assert_eq!(rule.choose(&c, &Point3::new(0.0, 0.0, 0.02), 2.0), None);
        // 0.1 mm at 0.2 - 0.03 m on the axis: 1e-4 * 52.4 * 1.0x / 0.17 = 0.03 px: level 0; 1 mm = 0.31 px: no.
        assert_eq!(
            rule.choose(&c, &Point3::new(0.0, 0.0, 0.2), 2.0),
            Some(&c.levels[0])
        );
        // Far on the axis: the coarsest that fits.
        assert_eq!(
            rule.choose(&c, &Point3::new(0.0, 0.0, 1.0), 2.0),
            Some(&c.levels[2])
        );
        // A normal error over the limit is used only where the coarse edges are sub-pixel:
        // 10 mm at 1 m is 0.52 px; at 0.3 m, 1.9 px.
        let bent = Chunk {
            levels: vec![Level {
                max_normal_rad: 0.1,
                ..lv(0.0)
            }],
            ..c.clone()
        };
        assert_eq!(
            rule.choose(&bent, &Point3::new(0.0, 0.0, 1.0), 2.0),
            Some(&bent.levels[0])
        );
        assert_eq!(rule.choose(&bent, &Point3::new(0.0, 0.0, 0.3), 2.0), None);
    }
}
