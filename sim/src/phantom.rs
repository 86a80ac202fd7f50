//! Phantoms: the lumen the endoscope navigates, as a triangle mesh with inward normals plus
//! its centreline.
//!
//! * [`Phantom::builtin`]: the phantoms of the paper's Tasks 1-3 (diameter 50 mm, over 1 m long).
//! * [`Phantom::generate`]: a tube swept along a Catmull-Rom centreline spline with a radius
//!   profile, optional haustral folds (raised-cosine annular ridges) and a closed far end.
//! * [`Phantom::from_config`]: built-in, generated or imported (OBJ / STL, see [`crate::mesh_io`]).
//! * [`Centreline::project`]: arc length reached by a point (the progress measure).

use std::path::Path;

use crate::config::{BuiltinPhantom, FoldConfig, GeneratorConfig, Material, PhantomConfig};
use crate::geometry::{add, cross, dot, normalize, scale, sub};
pub use crate::geometry::{Centreline, PhantomError, TriMesh};
use crate::mesh_io;

/// A phantom: its mesh, centreline, surface material and goal.
#[derive(Debug, Clone, PartialEq)]
pub struct Phantom {
    /// A short name (`task1`, a file name, ...).
    pub name: String,
    /// The lumen's wall.
    pub mesh: TriMesh,
    /// The lumen's centreline.
    pub centreline: Centreline,
    /// Surface appearance.
    pub material: Material,
    /// Repairs applied while loading an external mesh (empty for generated phantoms), in words.
    pub repairs: Vec<String>,
}

/// Distance kept before the far end of the lumen for the goal, in metres: two lumen
/// diameters. Nearer than this the closed end (the caecum) fills the camera's view, there is
/// no deeper lumen left to servo on, and the navigation task is complete.
pub const GOAL_MARGIN_M: f64 = 0.10;

/// Samples a centripetal-free (uniform) Catmull-Rom spline through `ctrl`, then resamples it
/// at a uniform arc-length step `ds`.
fn spline_resample(ctrl: &[[f64; 3]], ds: f64) -> Vec<[f64; 3]> {
    let n = ctrl.len();
    let mut dense = Vec::new();
    let sub_steps = 64;
    for i in 0..n - 1 {
        let p0 = if i == 0 {
            sub(scale(ctrl[0], 2.0), ctrl[1])
        } else {
            ctrl[i - 1]
        };
        let p1 = ctrl[i];
        let p2 = ctrl[i + 1];
        let p3 = if i + 2 < n {
            ctrl[i + 2]
        } else {
            sub(scale(ctrl[n - 1], 2.0), ctrl[n - 2])
        };
        for k in 0..sub_steps {
            let t = k as f64 / sub_steps as f64;
            let t2 = t * t;
            let t3 = t2 * t;
            let mut p = [0.0; 3];
            for d in 0..3 {
                p[d] = 0.5
                    * (2.0 * p1[d]
                        + (-p0[d] + p2[d]) * t
                        + (2.0 * p0[d] - 5.0 * p1[d] + 4.0 * p2[d] - p3[d]) * t2
                        + (-p0[d] + 3.0 * p1[d] - 3.0 * p2[d] + p3[d]) * t3);
            }
            dense.push(p);
        }
    }
    dense.push(ctrl[n - 1]);
    let cl = Centreline::from_points(dense, Vec::new());
    let total = cl.length_m();
    let m = ((total / ds).ceil() as usize).max(1);
    (0..=m)
        .map(|k| cl.point_at(total * k as f64 / m as f64))
        .collect()
}

/// Radius at arc length `s` from the nominal radius, the optional profile and the folds.
fn radius_profile(cfg: &GeneratorConfig, s: f64) -> f64 {
    let mut r = cfg.radius_m;
    let prof = &cfg.radius_profile;
    if !prof.is_empty() {
        r = if s <= prof[0][0] {
            prof[0][1]
        } else if s >= prof[prof.len() - 1][0] {
            prof[prof.len() - 1][1]
        } else {
            let mut v = prof[0][1];
            for w in prof.windows(2) {
                if s >= w[0][0] && s <= w[1][0] {
                    let t = if w[1][0] > w[0][0] {
                        (s - w[0][0]) / (w[1][0] - w[0][0])
                    } else {
                        0.0
                    };
                    v = w[0][1] + t * (w[1][1] - w[0][1]);
                }
            }
            v
        };
    }
    r - fold_height(cfg.folds.as_ref(), s)
}

/// Radial height of the haustral folds at arc length `s`: raised-cosine ridges of width
/// `width_m` centred every `spacing_m` (the first one `spacing_m` past the entry).
fn fold_height(folds: Option<&FoldConfig>, s: f64) -> f64 {
    let Some(f) = folds else { return 0.0 };
    if f.spacing_m <= 0.0 || f.width_m <= 0.0 || s < 0.5 * f.spacing_m {
        return 0.0;
    }
    let k = (s / f.spacing_m).round();
    if k < 1.0 {
        return 0.0;
    }
    let d = (s - k * f.spacing_m).abs();
    if d >= 0.5 * f.width_m {
        0.0
    } else {
        f.height_m * 0.5 * (1.0 + (std::f64::consts::TAU * d / f.width_m).cos())
    }
}

impl Phantom {
    /// One of the built-in phantoms of the paper's tasks.
    ///
    /// * Task 1: feature-less silicone tube, gentle planar S-curve, 1.23 m.
    /// * Task 2: feature-less silicone tube, a tighter 3-D (out-of-plane) curve, 1.2 m.
    /// * Task 3: colonoscopy-training layout (rectum, sigmoid, descending colon, splenic
    ///   flexure, transverse colon, hepatic flexure, ascending colon, caecum) with haustral
    ///   folds, mucosa material, about 1.5 m.
    ///
    /// All are 50 mm in diameter, enter at the origin along +z (gravity is -y) and are closed
    /// at the far end.
    pub fn builtin(name: BuiltinPhantom) -> Phantom {
        let (cfg, label, material) = builtin_config(name);
        match Self::generate(&cfg, label, material) {
            Ok(p) => p,
            // The built-in parameters are constants validated by the tests; this branch only
            // exists so that no panic path remains.
            Err(_) => Phantom {
                name: label.into(),
                mesh: TriMesh::default(),
                centreline: Centreline::default(),
                material,
                repairs: vec!["generation failed".into()],
            },
        }
    }

    /// Generates a tubular phantom from a centreline spline and a radius profile.
    pub fn generate(
        cfg: &GeneratorConfig,
        name: &str,
        material: Material,
    ) -> Result<Phantom, PhantomError> {
        if cfg.centreline.len() < 2 {
            return Err(PhantomError::InvalidParameter {
                field: "centreline",
                message: "needs at least 2 points".into(),
            });
        }
        if cfg.radius_m.is_nan() || cfg.radius_m <= 0.0 {
            return Err(PhantomError::InvalidParameter {
                field: "radius_m",
                message: format!("must be > 0, got {}", cfg.radius_m),
            });
        }
        if cfg.ring_spacing_m.is_nan() || cfg.ring_spacing_m <= 0.0 {
            return Err(PhantomError::InvalidParameter {
                field: "ring_spacing_m",
                message: "must be > 0".into(),
            });
        }
        if cfg.ring_vertices < 6 {
            return Err(PhantomError::InvalidParameter {
                field: "ring_vertices",
                message: "must be >= 6".into(),
            });
        }
        if cfg.centreline.iter().flatten().any(|v| !v.is_finite()) {
            return Err(PhantomError::InvalidParameter {
                field: "centreline",
                message: "non-finite coordinate".into(),
            });
        }
        let pts = spline_resample(&cfg.centreline, cfg.ring_spacing_m.min(0.004));
        let cl0 = Centreline::from_points(pts, Vec::new());
        let radii: Vec<f64> = cl0.s_m.iter().map(|&s| radius_profile(cfg, s)).collect();
        if radii.iter().any(|r| r.is_nan() || *r <= 0.0) {
            return Err(PhantomError::InvalidParameter {
                field: "folds.height_m",
                message: "folds close the lumen".into(),
            });
        }
        let cl = Centreline {
            radius_m: radii,
            ..cl0
        };
        let mesh = sweep_tube(&cl, cfg.ring_vertices as usize, cfg.closed_end);
        Ok(Phantom {
            name: name.into(),
            mesh,
            centreline: cl,
            material,
            repairs: Vec::new(),
        })
    }

    /// Builds the phantom a scenario names. Relative mesh paths are resolved against
    /// `base_dir` (the scenario file's folder).
    pub fn from_config(cfg: &PhantomConfig, base_dir: &Path) -> Result<Phantom, PhantomError> {
        match cfg {
            PhantomConfig::Builtin { name } => Ok(Self::builtin(*name)),
            PhantomConfig::Generated(g) => Self::generate(g, "generated", Material::Silicone),
            PhantomConfig::Mesh {
                path,
                centreline,
                scale,
            } => {
                let mesh_path = base_dir.join(path);
                let cl_path = centreline.as_ref().map(|c| base_dir.join(c));
                Self::from_mesh_file(&mesh_path, cl_path.as_deref(), *scale)
            }
        }
    }

    /// Loads an external mesh (OBJ or STL), checks and repairs it (see [`mesh_io::repair_lumen`]),
    /// and reads its centreline from `centreline` (CSV) or extracts one from the mesh.
    pub fn from_mesh_file(
        path: &Path,
        centreline: Option<&Path>,
        scale_to_m: f64,
    ) -> Result<Phantom, PhantomError> {
        if !(scale_to_m > 0.0 && scale_to_m.is_finite()) {
            return Err(PhantomError::InvalidParameter {
                field: "scale",
                message: format!("must be > 0, got {scale_to_m}"),
            });
        }
        let bytes = std::fs::read(path).map_err(|e| PhantomError::Io {
            path: path.into(),
            source: e,
        })?;
        Self::from_mesh_bytes(&bytes, path, centreline, scale_to_m)
    }

    /// [`Phantom::from_mesh_file`] on a mesh already in memory: `path` names it in messages and
    /// its extension chooses the format (the fuzz target of the mesh loaders calls this).
    pub fn from_mesh_bytes(
        bytes: &[u8],
        path: &Path,
        centreline: Option<&Path>,
        scale_to_m: f64,
    ) -> Result<Phantom, PhantomError> {
        if !(scale_to_m > 0.0 && scale_to_m.is_finite()) {
            return Err(PhantomError::InvalidParameter {
                field: "scale",
                message: format!("must be > 0, got {scale_to_m}"),
            });
        }
        let mut mesh = mesh_io::parse_mesh(bytes, path)?;
        for v in &mut mesh.vertices {
            *v = scale(*v, scale_to_m);
        }
        let pts = match centreline {
            Some(c) => {
                let pts = mesh_io::read_centreline_csv(c)?;
                if pts.len() < 2 {
                    return Err(PhantomError::Parse {
                        path: c.into(),
                        line: 0,
                        message: "a centreline needs at least 2 points".into(),
                    });
                }
                Some(pts)
            }
            None => None,
        };
        let mut report = mesh_io::MeshReport::default();
        let cl = mesh_io::repair_lumen(&mut mesh, path, pts, &mut report)?;
        let repairs = report.repairs();
        for r in &repairs {
            tracing::warn!(file = %path.display(), "mesh repair: {r}");
        }
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "mesh".into());
        Ok(Phantom {
            name,
            mesh,
            centreline: cl,
            material: Material::Silicone,
            repairs,
        })
    }

    /// Arc length of the goal along the centreline: the end of the lumen (the caecum) minus
    /// [`GOAL_MARGIN_M`], in metres.
    pub fn goal_s_m(&self) -> f64 {
        (self.centreline.length_m() - GOAL_MARGIN_M).max(0.0)
    }

    /// Writes the mesh as a Wavefront OBJ (metres).
    pub fn write_obj(&self, path: &Path) -> Result<(), PhantomError> {
        mesh_io::write_obj(&self.mesh, path, &self.name)
    }

    /// Writes the centreline as CSV (`s_m,x,y,z,radius_m` with a header line).
    pub fn write_centreline_csv(&self, path: &Path) -> Result<(), PhantomError> {
        mesh_io::write_centreline_csv(&self.centreline, path)
    }

    /// Entry point and initial unit direction of the lumen (the centreline's first point and
    /// tangent).
    pub fn entry(&self) -> ([f64; 3], [f64; 3]) {
        (
            self.centreline.point_at(0.0),
            self.centreline.tangent_at(0.0),
        )
    }
}

/// The generator parameters of a built-in phantom.
pub fn builtin_config(name: BuiltinPhantom) -> (GeneratorConfig, &'static str, Material) {
    let base = GeneratorConfig {
        radius_m: 0.025,
        closed_end: true,
        ring_spacing_m: 0.004,
        ring_vertices: 40,
        ..Default::default()
    };
    match name {
        BuiltinPhantom::Task1 => (
            GeneratorConfig {
                centreline: vec![
                    [0.0, 0.0, 0.0],
                    [0.0, 0.0, 0.25],
                    [0.04, 0.0, 0.45],
                    [0.10, 0.0, 0.65],
                    [0.10, 0.0, 0.85],
                    [0.04, 0.0, 1.05],
                    [0.0, 0.0, 1.25],
                ],
                ..base
            },
            "task1",
            Material::Silicone,
        ),
        BuiltinPhantom::Task2 => (
            GeneratorConfig {
                centreline: vec![
                    [0.0, 0.0, 0.0],
                    [0.0, 0.0, 0.25],
                    [0.06, 0.04, 0.40],
                    [0.16, 0.07, 0.46],
                    [0.24, 0.04, 0.56],
                    [0.22, -0.02, 0.70],
                    [0.12, -0.04, 0.78],
                    [0.04, 0.0, 0.90],
                    [0.06, 0.05, 1.04],
                    [0.12, 0.06, 1.14],
                ],
                ..base
            },
            "task2",
            Material::Silicone,
        ),
        BuiltinPhantom::Task3 => (
            GeneratorConfig {
                // The control points keep every bend of the centreline at a radius of at least
                // 2.4 lumen radii (62 mm; see the test `bends_are_no_tighter_than_two_lumen_radii`).
                // An earlier layout put two 90-degree turns (sigmoid into descending colon, and
                // the hepatic flexure) on single, unevenly spaced control points, which the
                // uniform Catmull-Rom spline turned into kinks of 32..35 mm radius: a round
                // 50 mm lumen bent that tightly has its inner wall compressed to a third of the
                // centreline's length, which the phantom's soft tube (or a colon) cannot hold
                // open; in the rigid twin the shaft had to be forced round them and pressed on
                // the folds either side of the kink with over 5 N.
                centreline: vec![
                    // rectum
                    [0.0, 0.0, 0.0],
                    [0.0, 0.0, 0.22],
                    // sigmoid
                    [0.04, 0.02, 0.34],
                    [0.03, 0.035, 0.42],
                    [-0.03, 0.04, 0.48],
                    [-0.10, 0.025, 0.51],
                    // descending colon
                    [-0.155, 0.0, 0.57],
                    [-0.17, 0.0, 0.66],
                    // splenic flexure
                    [-0.15, 0.01, 0.76],
                    [-0.08, 0.02, 0.81],
                    // transverse colon
                    [0.02, 0.0, 0.80],
                    [0.10, -0.005, 0.80],
                    // hepatic flexure
                    [0.165, 0.005, 0.76],
                    // ascending colon
                    [0.19, 0.0, 0.66],
                    [0.185, 0.0, 0.54],
                    // caecum
                    [0.175, 0.0, 0.42],
                ],
                folds: Some(FoldConfig {
                    spacing_m: 0.05,
                    height_m: 0.003,
                    width_m: 0.02,
                }),
                ..base
            },
            "task3",
            Material::Mucosa,
        ),
    }
}

/// Sweeps rings along the centreline with rotation-minimising (parallel-transport) frames;
/// triangles wind so that their normals point inwards. The far end is capped when `closed`.
fn sweep_tube(cl: &Centreline, nv: usize, closed: bool) -> TriMesh {
    let n = cl.points.len();
    let mut verts = Vec::with_capacity(n * nv + 1);
    let mut tris = Vec::with_capacity(2 * n * nv + nv);
    let t0 = cl.tangent_at(0.0);
    let helper = if t0[1].abs() < 0.9 {
        [0.0, 1.0, 0.0]
    } else {
        [1.0, 0.0, 0.0]
    };
    let mut u = normalize(cross(helper, t0));
    let mut t_prev = t0;
    for i in 0..n {
        let t = if i + 1 < n {
            normalize(sub(cl.points[i + 1], cl.points[i]))
        } else {
            t_prev
        };
        let tm = normalize(add(t, t_prev));
        // parallel transport of u to the new tangent (double reflection would be finer; the
        // step is small).
        u = normalize(sub(u, scale(tm, dot(u, tm))));
        let v = cross(tm, u);
        let r = cl.radius_m[i];
        for k in 0..nv {
            let a = std::f64::consts::TAU * k as f64 / nv as f64;
            let (sa, ca) = a.sin_cos();
            verts.push(add(cl.points[i], add(scale(u, r * ca), scale(v, r * sa))));
        }
        t_prev = t;
    }
    for i in 0..n - 1 {
        for k in 0..nv {
            let a = (i * nv + k) as u32;
            let b = (i * nv + (k + 1) % nv) as u32;
            let c = ((i + 1) * nv + k) as u32;
            let d = ((i + 1) * nv + (k + 1) % nv) as u32;
            // (u, v, t) is right-handed, so (a, c, b) faces inward.
            tris.push([a, c, b]);
            tris.push([b, c, d]);
        }
    }
    if closed {
        let tip = add(cl.points[n - 1], scale(t_prev, 0.0));
        let ci = verts.len() as u32;
        verts.push(tip);
        for k in 0..nv {
            let a = ((n - 1) * nv + k) as u32;
            let b = ((n - 1) * nv + (k + 1) % nv) as u32;
            tris.push([b, a, ci]);
        }
    }
    TriMesh {
        vertices: verts,
        triangles: tris,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::norm;

    #[test]
    fn builtins_are_long_wide_and_inward() {
        for name in [
            BuiltinPhantom::Task1,
            BuiltinPhantom::Task2,
            BuiltinPhantom::Task3,
        ] {
            let p = Phantom::builtin(name);
            assert!(
                p.centreline.length_m() > 1.0,
                "{name:?} {}",
                p.centreline.length_m()
            );
            let rmax = p.centreline.radius_m.iter().cloned().fold(0.0, f64::max);
            assert!((rmax - 0.025).abs() < 1e-12);
            // Inward normals: the normal points towards the centreline.
            let mut inward = 0;
            let n = p.mesh.triangles.len();
            for i in (0..n).step_by(97) {
                let (nrm, _) = p.mesh.triangle_normal_area(i);
                let c = p.mesh.triangle_centroid(i);
                let (s, _) = p.centreline.project(c);
                if dot(nrm, sub(p.centreline.point_at(s), c)) > 0.0 {
                    inward += 1;
                }
            }
            assert!(
                inward as f64 > 0.98 * (n / 97 + 1) as f64,
                "{name:?}: {inward}"
            );
            // No self-intersection: no wall vertex lies inside the lumen of a part of the tube
            // more than 0.1 m of arc away from its own section.
            let cl = &p.centreline;
            for v in p.mesh.vertices.iter().step_by(7) {
                let (s_v, _) = cl.project(*v);
                for j in (0..cl.points.len()).step_by(2) {
                    if (cl.s_m[j] - s_v).abs() > 0.1 {
                        let d = norm(sub(*v, cl.points[j]));
                        assert!(d > cl.radius_m[j], "{name:?}: the wall at s = {s_v:.3} m is {d:.4} m from the centreline at s = {:.3} m", cl.s_m[j]);
                    }
                }
            }
            // The goal (the caecum end) lies beyond the first metre.
            assert!(p.goal_s_m() > 1.0);
        }
        assert_eq!(
            Phantom::builtin(BuiltinPhantom::Task3).material,
            Material::Mucosa
        );
    }

    #[test]
    fn tube_segments_do_not_touch() {
        for name in [
            BuiltinPhantom::Task1,
            BuiltinPhantom::Task2,
            BuiltinPhantom::Task3,
        ] {
            let p = Phantom::builtin(name);
            let cl = &p.centreline;
            for i in (0..cl.points.len()).step_by(5) {
                for j in (0..cl.points.len()).step_by(5) {
                    if (cl.s_m[i] - cl.s_m[j]).abs() > 0.2 {
                        let d = norm(sub(cl.points[i], cl.points[j]));
                        assert!(
                            d > 0.06,
                            "{name:?}: s={} and s={} are {d} m apart",
                            cl.s_m[i],
                            cl.s_m[j]
                        );
                    }
                }
            }
        }
    }

    /// Smallest radius of curvature of the centreline, in metres: the turning angle between
    /// chords `w` points before and after each point, over their mean length.
    fn min_bend_radius_m(cl: &Centreline, w: usize) -> (f64, f64) {
        let mut best = (f64::INFINITY, 0.0);
        for i in w..cl.points.len().saturating_sub(w) {
            let a = sub(cl.points[i], cl.points[i - w]);
            let b = sub(cl.points[i + w], cl.points[i]);
            let ang = (dot(a, b) / (norm(a) * norm(b))).clamp(-1.0, 1.0).acos();
            let r = 0.5 * (norm(a) + norm(b)) / ang.max(1e-12);
            if r < best.0 {
                best = (r, cl.s_m[i]);
            }
        }
        best
    }

    #[test]
    fn bends_are_no_tighter_than_two_lumen_radii() {
        // A round lumen of radius r bent to centreline radius R has its inner wall at R - r: at
        // R = 2 r that wall is compressed to half the centreline's length. Tighter bends (the
        // old Task 3 had 32..35 mm kinks in a 25 mm lumen) are spline artefacts, not flexures.
        for name in [
            BuiltinPhantom::Task1,
            BuiltinPhantom::Task2,
            BuiltinPhantom::Task3,
        ] {
            let p = Phantom::builtin(name);
            let (r, s) = min_bend_radius_m(&p.centreline, 3);
            assert!(
                r >= 2.0 * 0.025,
                "{name:?}: bend radius {:.1} mm at s = {s:.3} m",
                r * 1e3
            );
        }
    }

    #[test]
    fn projection_recovers_arc_length() {
        let p = Phantom::builtin(BuiltinPhantom::Task1);
        for s in [0.0, 0.3, 0.77, 1.1] {
            let (s2, d) = p.centreline.project(p.centreline.point_at(s));
            assert!((s2 - s).abs() < 1e-9 && d < 1e-9, "{s} {s2} {d}");
        }
    }

    #[test]
    fn folds_narrow_the_lumen() {
        let p = Phantom::builtin(BuiltinPhantom::Task3);
        let rmin = p.centreline.radius_m.iter().cloned().fold(1.0, f64::min);
        assert!((rmin - 0.022).abs() < 2e-4, "{rmin}");
    }
}
