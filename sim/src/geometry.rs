//! The geometry a phantom is made of: its wall as a triangle mesh ([`TriMesh`]) and its
//! centreline ([`Centreline`]), with the error of building, reading or writing them
//! ([`PhantomError`]). The phantom builders ([`crate::phantom`]) and the mesh files
//! ([`crate::mesh_io`]) both work on these types.

use std::path::PathBuf;

/// A triangle mesh, in metres. Triangles wind counter-clockwise when seen from inside the
/// lumen, so their normals point inwards (towards the centreline).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions, in metres, world frame.
    pub vertices: Vec<[f64; 3]>,
    /// Vertex indices of each triangle.
    pub triangles: Vec<[u32; 3]>,
}

/// The centreline of a phantom, sampled along its arc length.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Centreline {
    /// Points on the centreline, in metres, entry first.
    pub points: Vec<[f64; 3]>,
    /// Arc length of each point from the entry, in metres.
    pub s_m: Vec<f64>,
    /// Lumen radius at each point, in metres.
    pub radius_m: Vec<f64>,
}

/// Why a phantom could not be built or written.
#[derive(Debug, thiserror::Error)]
pub enum PhantomError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A file's content is malformed.
    #[error("{path}: line {line}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line (0 for binary files).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// The mesh is unusable as a lumen (and no repair applies).
    #[error("{path}: invalid mesh: {message}")]
    InvalidMesh {
        /// The file (or the phantom's name for generated meshes).
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A generator or centreline parameter is out of range.
    #[error("phantom parameter `{field}`: {message}")]
    InvalidParameter {
        /// The offending field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

// Small vector helpers (the mesh code works on plain `[f64; 3]`).
pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub(crate) fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub(crate) fn scale(a: [f64; 3], k: f64) -> [f64; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}
pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub(crate) fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
pub(crate) fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = norm(a);
    if n > 0.0 {
        scale(a, 1.0 / n)
    } else {
        [0.0, 0.0, 1.0]
    }
}

impl Centreline {
    /// Builds a centreline from points (entry first), computing arc lengths; `radius_m` is
    /// the lumen radius per point.
    pub fn from_points(points: Vec<[f64; 3]>, radius_m: Vec<f64>) -> Self {
        let mut s = Vec::with_capacity(points.len());
        let mut acc = 0.0;
        for i in 0..points.len() {
            if i > 0 {
                acc += norm(sub(points[i], points[i - 1]));
            }
            s.push(acc);
        }
        Self {
            points,
            s_m: s,
            radius_m,
        }
    }

    /// Total arc length, in metres.
    pub fn length_m(&self) -> f64 {
        self.s_m.last().copied().unwrap_or(0.0)
    }

    /// Projects a point onto the centreline polyline: returns (arc length of the closest
    /// point, distance to it), both in metres.
    pub fn project(&self, p: [f64; 3]) -> (f64, f64) {
        let n = self.points.len();
        if n == 0 {
            return (0.0, norm(p));
        }
        if n == 1 {
            return (0.0, norm(sub(p, self.points[0])));
        }
        let mut best = (0.0, f64::INFINITY);
        for i in 0..n - 1 {
            let a = self.points[i];
            let ab = sub(self.points[i + 1], a);
            let l2 = dot(ab, ab);
            let t = if l2 > 0.0 {
                (dot(sub(p, a), ab) / l2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let q = add(a, scale(ab, t));
            let d = norm(sub(p, q));
            if d < best.1 {
                best = (self.s_m[i] + t * (self.s_m[i + 1] - self.s_m[i]), d);
            }
        }
        best
    }

    /// Index of the segment containing arc length `s` and the fraction within it.
    fn locate(&self, s: f64) -> (usize, f64) {
        let n = self.points.len();
        if n < 2 {
            return (0, 0.0);
        }
        let s = s.clamp(0.0, self.length_m());
        let i = match self
            .s_m
            .binary_search_by(|v| v.partial_cmp(&s).unwrap_or(std::cmp::Ordering::Less))
        {
            Ok(i) => i.min(n - 2),
            Err(i) => i.saturating_sub(1).min(n - 2),
        };
        let ds = self.s_m[i + 1] - self.s_m[i];
        (
            i,
            if ds > 0.0 {
                (s - self.s_m[i]) / ds
            } else {
                0.0
            },
        )
    }

    /// The point at arc length `s` (clamped to the ends), in metres.
    pub fn point_at(&self, s: f64) -> [f64; 3] {
        if self.points.is_empty() {
            return [0.0; 3];
        }
        if self.points.len() == 1 {
            return self.points[0];
        }
        let (i, t) = self.locate(s);
        add(
            self.points[i],
            scale(sub(self.points[i + 1], self.points[i]), t),
        )
    }

    /// Unit tangent at arc length `s`.
    pub fn tangent_at(&self, s: f64) -> [f64; 3] {
        if self.points.len() < 2 {
            return [0.0, 0.0, 1.0];
        }
        let (i, _) = self.locate(s);
        normalize(sub(self.points[i + 1], self.points[i]))
    }

    /// Lumen radius at arc length `s`, in metres.
    pub fn radius_at(&self, s: f64) -> f64 {
        if self.radius_m.len() != self.points.len() || self.points.len() < 2 {
            return self.radius_m.first().copied().unwrap_or(0.025);
        }
        let (i, t) = self.locate(s);
        self.radius_m[i] + t * (self.radius_m[i + 1] - self.radius_m[i])
    }
}

impl TriMesh {
    /// Unit normal of triangle `i` (by its winding) and its area, in m^2.
    pub fn triangle_normal_area(&self, i: usize) -> ([f64; 3], f64) {
        let t = self.triangles[i];
        let a = self.vertices[t[0] as usize];
        let b = self.vertices[t[1] as usize];
        let c = self.vertices[t[2] as usize];
        let n = cross(sub(b, a), sub(c, a));
        let l = norm(n);
        (if l > 0.0 { scale(n, 1.0 / l) } else { [0.0; 3] }, 0.5 * l)
    }

    /// Centroid of triangle `i`.
    pub fn triangle_centroid(&self, i: usize) -> [f64; 3] {
        let t = self.triangles[i];
        let a = self.vertices[t[0] as usize];
        let b = self.vertices[t[1] as usize];
        let c = self.vertices[t[2] as usize];
        scale(add(add(a, b), c), 1.0 / 3.0)
    }
}
