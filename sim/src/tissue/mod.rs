//! A living colon: a compliant wall around a mobile, tethered centreline (issue 17).
//!
//! The model, and why:
//! * The lumen is a generalised cylinder around the centreline: rest radius per arc length
//!   (the phantom's radius profile, folds included; for mesh phantoms the radius measured from
//!   the mesh). A scope point's penetration is its distance from the centreline plus the scope's
//!   radius minus the rest radius. This needs no distance query against triangles and works the
//!   same for generated and mesh phantoms; what it cannot represent is a lumen that is not
//!   star-shaped about its centreline (for one, a fold that overhangs).
//! * The wall yields locally with a Kelvin-Voigt law per contact patch (one scope link):
//!   `F = max(0, k delta + c delta_dot)`, k and c per labelled segment. Penalty forces on the
//!   links are applied explicitly; k = 1.5 N/mm on a 10 g link gives omega dt = 0.8 at the 2 ms
//!   physics step (stable below 2). The wall keeps a state: its radial yield per node and angle
//!   bin, which follows the indentation under load and relaxes with c / k when the scope leaves.
//! * The centreline is a chain of nodes (every `node_spacing_m`) tethered to the abdomen by
//!   springs (stiff for the retroperitoneal rectum, descending and ascending colon, soft for the
//!   sigmoid and transverse colon on their mesentery), coupled to their neighbours by the
//!   colon's axial tension, with viscous drag. The first node (the anus) is held. Displacements
//!   obey `c u' = F - K u` (K: tethers plus the chain's tension Laplacian, the same for the three
//!   coordinates), integrated by implicit Euler with the contact reactions linearised (their
//!   stiffness on the diagonal), so the step is stable for any tether, tension or wall stiffness.
//!   The wall moves with the centreline; the scope's reactions are spread over the two nearest
//!   nodes.
//! * Why not rapier bodies for the rings or a deformable trimesh: rebuilding a 30 000-triangle
//!   collider every step, or hundreds of ring bodies and joints, costs far more than the
//!   scope's own solve, and the loop must keep running at twice real time on one core.

use nalgebra::{UnitQuaternion, Vector3};

use crate::config::{TissueConfig, WallModel};
use crate::phantom::{Centreline, TriMesh};

/// Why a tissue model could not be built.
#[derive(Debug, thiserror::Error)]
#[error("tissue configuration `{field}`: {message}")]
pub struct TissueError {
    /// The offending field.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

fn err(field: impl Into<String>, message: impl Into<String>) -> TissueError {
    TissueError {
        field: field.into(),
        message: message.into(),
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn scale(a: [f64; 3], k: f64) -> [f64; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = norm(a);
    if n > 0.0 {
        scale(a, 1.0 / n)
    } else {
        [0.0, 0.0, 1.0]
    }
}

/// Checks a tissue configuration; returns the first bad field.
pub fn check_config(cfg: &TissueConfig) -> Result<(), TissueError> {
    let pos = |f: &str, v: f64| {
        if v > 0.0 && v.is_finite() {
            Ok(())
        } else {
            Err(err(f, format!("must be > 0 and finite, got {v}")))
        }
    };
    let nonneg = |f: &str, v: f64| {
        if v >= 0.0 && v.is_finite() {
            Ok(())
        } else {
            Err(err(f, format!("must be >= 0 and finite, got {v}")))
        }
    };
    pos("tissue.wall_stiffness_n_per_m", cfg.wall_stiffness_n_per_m)?;
    nonneg("tissue.wall_damping_n_s_per_m", cfg.wall_damping_n_s_per_m)?;
    if !(cfg.node_spacing_m >= 0.002 && cfg.node_spacing_m <= 0.2) {
        return Err(err(
            "tissue.node_spacing_m",
            format!("must be within 0.002..=0.2 m, got {}", cfg.node_spacing_m),
        ));
    }
    if !(4..=256).contains(&cfg.angle_bins) {
        return Err(err(
            "tissue.angle_bins",
            format!("must be within 4..=256, got {}", cfg.angle_bins),
        ));
    }
    pos(
        "tissue.tether_stiffness_n_per_m2",
        cfg.tether_stiffness_n_per_m2,
    )?;
    pos("tissue.drag_n_s_per_m2", cfg.drag_n_s_per_m2)?;
    nonneg("tissue.chain_tension_n", cfg.chain_tension_n)?;
    nonneg("tissue.bending_stiffness_n_m2", cfg.bending_stiffness_n_m2)?;
    pos(
        "tissue.insufflation_pressure_pa",
        cfg.insufflation_pressure_pa,
    )?;
    for (i, s) in cfg.segments.iter().enumerate() {
        let f = |name: &str| format!("tissue.segments[{i}].{name}");
        if !(s.s_start_m.is_finite()
            && s.s_end_m.is_finite()
            && s.s_end_m > s.s_start_m
            && s.s_start_m >= 0.0)
        {
            return Err(err(
                f("s_end_m"),
                format!(
                    "needs 0 <= s_start_m < s_end_m, got {}..{}",
                    s.s_start_m, s.s_end_m
                ),
            ));
        }
        if !(s.tether_stiffness_n_per_m2 > 0.0 && s.tether_stiffness_n_per_m2.is_finite()) {
            return Err(err(
                f("tether_stiffness_n_per_m2"),
                format!(
                    "must be > 0 and finite, got {}",
                    s.tether_stiffness_n_per_m2
                ),
            ));
        }
        if let Some(k) = s.wall_stiffness_n_per_m {
            if !(k > 0.0 && k.is_finite()) {
                return Err(err(
                    f("wall_stiffness_n_per_m"),
                    format!("must be > 0 and finite, got {k}"),
                ));
            }
        }
    }
    Ok(())
}

/// One contact patch of the scope on the wall.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallContact {
    /// Indentation of the wall's rest surface, in metres (> 0 in contact).
    pub depth_m: f64,
    /// Outward unit normal of the wall (from the centreline towards the wall), world frame.
    pub normal: [f64; 3],
    /// Material arc length of the contact along the centreline, in metres.
    pub s_m: f64,
    /// Index of the fine centreline segment of the contact (the search hint for the next step).
    pub segment: usize,
    /// Angle bin of the contact around the centreline.
    pub bin: usize,
    /// Velocity of the wall at the contact, m/s (world frame).
    pub wall_velocity: [f64; 3],
}

/// The deformed state of the colon, for the ground truth and the metrics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TissueTruth {
    /// Node positions of the deformed centreline (world frame, metres), entry first.
    pub nodes_m: Vec<[f64; 3]>,
    /// Material arc length of each node, in metres.
    pub node_s_m: Vec<f64>,
    /// Largest displacement of the centreline from its rest position, in metres.
    pub max_centreline_displacement_m: f64,
    /// Largest local yield of the wall (radial indentation), in metres.
    pub max_wall_indentation_m: f64,
    /// Largest wall displacement: centreline displacement plus local yield at a node, in metres.
    pub max_wall_displacement_m: f64,
    /// Largest tether force on a node, in newtons.
    pub max_tether_force_n: f64,
    /// Sum of the normal forces the scope applies to the wall, in newtons.
    pub total_normal_force_n: f64,
    /// Elastic energy stored in the wall, tethers and chain, in joules.
    pub stored_energy_j: f64,
}

/// The colon: wall state and mobile centreline.
#[derive(Debug, Clone)]
pub struct Colon {
    /// The rest centreline (the phantom's), sampled finely.
    rest: Centreline,
    /// The deformed fine centreline (same arc lengths and radii as `rest`: material coordinates).
    deformed: Centreline,
    /// Rest frame vector e1 at each fine point (parallel transport), for the angle bins.
    e1: Vec<[f64; 3]>,
    /// Material arc length of the nodes.
    node_s: Vec<f64>,
    /// Node displacements from rest and those of the step before (for velocities).
    u: Vec<[f64; 3]>,
    u_prev: Vec<[f64; 3]>,
    /// Tether stiffness per node, N/m.
    k_tether: Vec<f64>,
    /// Drag per node, N s/m.
    c_node: Vec<f64>,
    /// Chain link stiffness between neighbouring nodes, N/m.
    k_chain: f64,
    /// Bending stiffness of the discrete beam, EI / h^3, N/m (on the second difference of the
    /// node displacements).
    k_bend: f64,
    /// Flexural rigidity EI, N m^2, and the wrinkling moment of each node, N m.
    ei: f64,
    m_wrinkle: Vec<f64>,
    /// Node spacing, m.
    h: f64,
    /// Wall stiffness per node, N/m.
    k_wall: Vec<f64>,
    /// Wall damping, N s/m.
    c_wall: f64,
    /// Angle bins.
    bins: usize,
    /// Local wall yield per node and bin, metres.
    yield_m: Vec<f64>,
    /// Yield demanded by this step's contacts per node and bin.
    demand_m: Vec<f64>,
    /// Loads on the nodes gathered this step (N) and the contact stiffness attached (N/m).
    load: Vec<[f64; 3]>,
    load_k: Vec<f64>,
    total_normal_n: f64,
    /// The total normal force and wall energy of the last completed step.
    last_total: f64,
    wall_energy_j: f64,
    last_wall_energy_j: f64,
    dt_s: f64,
}

/// Solves a symmetric positive definite pentadiagonal system by banded Cholesky: `a0` the
/// diagonal, `a1[i]` = A(i + 1, i), `a2[i]` = A(i + 2, i); the right-hand side `rhs` is
/// overwritten with the solution. The factor's bandwidth equals the matrix's, so the cost is
/// linear in the number of nodes.
fn solve_pentadiagonal(a0: &[f64], a1: &[f64], a2: &[f64], rhs: &mut [[f64; 3]]) {
    let n = a0.len();
    if n == 0 {
        return;
    }
    let at = |v: &[f64], i: usize| v.get(i).copied().unwrap_or(0.0);
    // L's diagonal, first and second sub-diagonals (l1[i] = L(i + 1, i), l2[i] = L(i + 2, i)).
    let mut l0 = vec![0.0; n];
    let mut l1 = vec![0.0; n];
    let mut l2 = vec![0.0; n];
    for i in 0..n {
        if i >= 2 {
            l2[i - 2] = at(a2, i - 2) / l0[i - 2];
        }
        if i >= 1 {
            let mut v = at(a1, i - 1);
            if i >= 2 {
                v -= l2[i - 2] * l1[i - 2];
            }
            l1[i - 1] = v / l0[i - 1];
        }
        let mut d = a0[i];
        if i >= 1 {
            d -= l1[i - 1] * l1[i - 1];
        }
        if i >= 2 {
            d -= l2[i - 2] * l2[i - 2];
        }
        l0[i] = d.max(1e-300).sqrt();
    }
    // L y = b, then L^T x = y.
    for i in 0..n {
        let mut v = rhs[i];
        if i >= 1 {
            v = sub(v, scale(rhs[i - 1], l1[i - 1]));
        }
        if i >= 2 {
            v = sub(v, scale(rhs[i - 2], l2[i - 2]));
        }
        rhs[i] = scale(v, 1.0 / l0[i]);
    }
    for i in (0..n).rev() {
        let mut v = rhs[i];
        if i + 1 < n {
            v = sub(v, scale(rhs[i + 1], l1[i]));
        }
        if i + 2 < n {
            v = sub(v, scale(rhs[i + 2], l2[i]));
        }
        rhs[i] = scale(v, 1.0 / l0[i]);
    }
}

impl Colon {
    /// Builds the colon around `centreline` with `cfg` (which must name the compliant model),
    /// advanced in steps of `dt_s`.
    pub fn new(
        centreline: &Centreline,
        cfg: &TissueConfig,
        dt_s: f64,
    ) -> Result<Colon, TissueError> {
        check_config(cfg)?;
        if cfg.model != WallModel::Compliant {
            return Err(err("tissue.model", "the colon model needs `compliant`"));
        }
        if centreline.points.len() < 2 || centreline.radius_m.len() != centreline.points.len() {
            return Err(err(
                "phantom",
                "the centreline needs at least 2 points with a radius each",
            ));
        }
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return Err(err("physics.dt_s", "must be > 0"));
        }
        let length = centreline.length_m();
        let m = ((length / cfg.node_spacing_m).round() as usize).max(1);
        let h = length / m as f64;
        let node_s: Vec<f64> = (0..=m).map(|i| h * i as f64).collect();
        let seg_at = |s: f64| {
            cfg.segments
                .iter()
                .find(|g| s >= g.s_start_m && s <= g.s_end_m)
        };
        let mut k_tether = Vec::with_capacity(m + 1);
        let mut c_node = Vec::with_capacity(m + 1);
        let mut k_wall = Vec::with_capacity(m + 1);
        for (i, &s) in node_s.iter().enumerate() {
            // Each node carries the colon within half a spacing either side.
            let share = if i == 0 || i == m { 0.5 * h } else { h };
            let g = seg_at(s);
            k_tether.push(
                g.map(|g| g.tether_stiffness_n_per_m2)
                    .unwrap_or(cfg.tether_stiffness_n_per_m2)
                    * share,
            );
            c_node.push(cfg.drag_n_s_per_m2 * share);
            k_wall.push(
                g.and_then(|g| g.wall_stiffness_n_per_m)
                    .unwrap_or(cfg.wall_stiffness_n_per_m),
            );
        }
        // Rest frames by parallel transport, as the phantom's rings are swept.
        let n = centreline.points.len();
        let mut e1 = Vec::with_capacity(n);
        let t0 = centreline.tangent_at(0.0);
        let helper = if t0[1].abs() < 0.9 {
            [0.0, 1.0, 0.0]
        } else {
            [1.0, 0.0, 0.0]
        };
        let mut u = normalize(cross(helper, t0));
        for i in 0..n {
            let t = if i + 1 < n {
                normalize(sub(centreline.points[i + 1], centreline.points[i]))
            } else {
                normalize(sub(centreline.points[i], centreline.points[i - 1]))
            };
            u = normalize(sub(u, scale(t, dot(u, t))));
            e1.push(u);
        }
        let bins = cfg.angle_bins as usize;
        Ok(Colon {
            rest: centreline.clone(),
            deformed: centreline.clone(),
            e1,
            u: vec![[0.0; 3]; m + 1],
            u_prev: vec![[0.0; 3]; m + 1],
            k_tether,
            c_node,
            k_chain: cfg.chain_tension_n / h,
            k_bend: cfg.bending_stiffness_n_m2 / (h * h * h),
            ei: cfg.bending_stiffness_n_m2,
            m_wrinkle: node_s
                .iter()
                .map(|&s| {
                    let r = centreline.radius_at(s);
                    0.5 * cfg.insufflation_pressure_pa * std::f64::consts::PI * r * r * r
                })
                .collect(),
            h,
            k_wall,
            c_wall: cfg.wall_damping_n_s_per_m,
            bins,
            yield_m: vec![0.0; (m + 1) * bins],
            demand_m: vec![0.0; (m + 1) * bins],
            load: vec![[0.0; 3]; m + 1],
            load_k: vec![0.0; m + 1],
            node_s,
            total_normal_n: 0.0,
            last_total: 0.0,
            wall_energy_j: 0.0,
            last_wall_energy_j: 0.0,
            dt_s,
        })
    }

    /// The deformed centreline (material arc lengths, rest radii).
    pub fn centreline(&self) -> &Centreline {
        &self.deformed
    }

    /// The rest centreline.
    pub fn rest_centreline(&self) -> &Centreline {
        &self.rest
    }

    /// Number of centreline nodes.
    pub fn nodes(&self) -> usize {
        self.node_s.len()
    }

    /// Angle bins per node.
    pub fn angle_bins(&self) -> usize {
        self.bins
    }

    /// Node index below `s` and the fraction towards the next.
    fn node_at(&self, s: f64) -> (usize, f64) {
        let m = self.node_s.len() - 1;
        let h = self.node_s[m] / m.max(1) as f64;
        if h.is_nan() || h <= 0.0 {
            return (0, 0.0);
        }
        let x = (s / h).clamp(0.0, m as f64);
        let i = (x.floor() as usize).min(m.saturating_sub(1));
        (i, x - i as f64)
    }

    /// Displacement of the centreline at material arc length `s`, metres.
    pub fn displacement_at(&self, s: f64) -> [f64; 3] {
        if self.node_s.len() < 2 {
            return self.u[0];
        }
        let (i, t) = self.node_at(s);
        add(scale(self.u[i], 1.0 - t), scale(self.u[i + 1], t))
    }

    fn velocity_at(&self, s: f64) -> [f64; 3] {
        if self.node_s.len() < 2 {
            return [0.0; 3];
        }
        let (i, t) = self.node_at(s);
        let v = |k: usize| scale(sub(self.u[k], self.u_prev[k]), 1.0 / self.dt_s);
        add(scale(v(i), 1.0 - t), scale(v(i + 1), t))
    }

    /// Wall stiffness at `s`, N/m.
    pub fn wall_stiffness_at(&self, s: f64) -> f64 {
        let (i, t) = self.node_at(s);
        if t < 0.5 || i + 1 >= self.k_wall.len() {
            self.k_wall[i]
        } else {
            self.k_wall[i + 1]
        }
    }

    /// Wall damping, N s/m.
    pub fn wall_damping(&self) -> f64 {
        self.c_wall
    }

    /// Closest point of the deformed centreline to `p`: (segment index, fraction, arc length,
    /// squared distance), searched within `window` segments of `hint` (all when `None` or when
    /// the best lies on the window's edge).
    fn closest(&self, p: [f64; 3], hint: Option<usize>, window: usize) -> (usize, f64, f64, f64) {
        let pts = &self.deformed.points;
        let nseg = pts.len() - 1;
        let scan = |lo: usize, hi: usize| {
            let mut best = (0usize, 0.0f64, f64::INFINITY);
            for i in lo..hi {
                let a = pts[i];
                let ab = sub(pts[i + 1], a);
                let l2 = dot(ab, ab);
                let t = if l2 > 0.0 {
                    (dot(sub(p, a), ab) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let d = sub(p, add(a, scale(ab, t)));
                let d2 = dot(d, d);
                if d2 < best.2 {
                    best = (i, t, d2);
                }
            }
            best
        };
        let mut best = match hint {
            Some(h) => {
                let lo = h.saturating_sub(window);
                let hi = (h + window + 1).min(nseg);
                let b = scan(lo, hi);
                if (b.0 == lo && lo > 0) || (b.0 + 1 == hi && hi < nseg) {
                    scan(0, nseg)
                } else {
                    b
                }
            }
            None => scan(0, nseg),
        };
        if !best.2.is_finite() {
            best = (0, 0.0, norm(sub(p, pts[0])).powi(2));
        }
        let s = self.deformed.s_m[best.0]
            + best.1 * (self.deformed.s_m[best.0 + 1] - self.deformed.s_m[best.0]);
        (best.0, best.1, s, best.2)
    }

    /// The contact of a scope point `p` (on the scope's axis, radius `scope_radius_m`) with the
    /// wall, if it indents the wall's rest surface. Points that project before the entry (inside
    /// the guide) have none; beyond the far end the closed caecum pushes back along the axis.
    pub fn contact(
        &self,
        p: [f64; 3],
        scope_radius_m: f64,
        hint: Option<usize>,
    ) -> Option<WallContact> {
        let mut h = hint;
        self.contact_hinted(p, scope_radius_m, &mut h)
    }

    /// [`Colon::contact`] that also keeps `hint` on the nearest centreline segment, contact or
    /// not (the next search then scans a short window instead of the whole centreline).
    pub fn contact_hinted(
        &self,
        p: [f64; 3],
        scope_radius_m: f64,
        hint: &mut Option<usize>,
    ) -> Option<WallContact> {
        let (i, t, s, d2) = self.closest(p, *hint, 12);
        *hint = Some(i);
        let pts = &self.deformed.points;
        let tan = normalize(sub(pts[i + 1], pts[i]));
        let q = add(pts[i], scale(sub(pts[i + 1], pts[i]), t));
        let r = sub(p, q);
        let last = pts.len() - 2;
        if i == 0 && t <= 0.0 && dot(r, tan) < 0.0 {
            return None;
        }
        let radius = self.deformed.radius_at(s);
        let dist = d2.sqrt();
        let (mut depth, mut normal) = (
            dist + scope_radius_m - radius,
            if dist > 1e-12 {
                scale(r, 1.0 / dist)
            } else {
                self.e1[i]
            },
        );
        if i == last && t >= 1.0 {
            // The closed far end (the caecum): a flat cap across the lumen.
            let ax = dot(r, tan) + scope_radius_m;
            if ax > depth {
                depth = ax;
                normal = tan;
            }
        }
        if depth.is_nan() || depth <= 0.0 {
            return None;
        }
        // Angle bin in the rest frame (the displacement field translates the rings).
        let e1 = self.e1[i];
        let e2 = cross(tan, e1);
        let ang = dot(normal, e2).atan2(dot(normal, e1));
        let bin = (((ang / std::f64::consts::TAU).rem_euclid(1.0) * self.bins as f64) as usize)
            .min(self.bins - 1);
        Some(WallContact {
            depth_m: depth,
            normal,
            s_m: s,
            segment: i,
            bin,
            wall_velocity: self.velocity_at(s),
        })
    }

    /// Normal force of the Kelvin-Voigt wall for an indentation `depth_m` growing at
    /// `depth_rate_m_s` at arc length `s_m`, N (never pulling).
    pub fn normal_force(&self, s_m: f64, depth_m: f64, depth_rate_m_s: f64) -> f64 {
        (self.wall_stiffness_at(s_m) * depth_m + self.c_wall * depth_rate_m_s).max(0.0)
    }

    /// Applies the reaction of one contact patch to the wall: `force` (N, world frame, the force
    /// the scope applies to the wall) at material arc length `s_m`, whose normal stiffness is
    /// `stiffness_n_per_m`; `c` is the contact (for the wall's local yield).
    pub fn apply_reaction(&mut self, c: &WallContact, force: [f64; 3], normal_force_n: f64) {
        if self.node_s.len() < 2 || !force.iter().all(|v| v.is_finite()) {
            return;
        }
        let (i, t) = self.node_at(c.s_m);
        let k = self.wall_stiffness_at(c.s_m);
        for (j, w) in [(i, 1.0 - t), (i + 1, t)] {
            self.load[j] = add(self.load[j], scale(force, w));
            self.load_k[j] += k * w;
        }
        let j = if t < 0.5 { i } else { i + 1 };
        let cell = j * self.bins + c.bin;
        self.demand_m[cell] = self.demand_m[cell].max(c.depth_m);
        self.total_normal_n += normal_force_n;
        self.wall_energy_j += 0.5 * k * c.depth_m * c.depth_m;
    }

    /// Applies an external force (N, world frame) at material arc length `s_m` for the next
    /// step, with no contact stiffness (validation loads).
    pub fn apply_load(&mut self, s_m: f64, force: [f64; 3]) {
        if self.node_s.len() < 2 || !force.iter().all(|v| v.is_finite()) {
            return;
        }
        let (i, t) = self.node_at(s_m);
        self.load[i] = add(self.load[i], scale(force, 1.0 - t));
        self.load[i + 1] = add(self.load[i + 1], scale(force, t));
    }

    /// Advances the colon by one step under the loads gathered since the last step, then clears
    /// them.
    pub fn step(&mut self) {
        let n = self.node_s.len();
        let dt = self.dt_s;
        // Implicit Euler on (tethers + drag + contact stiffness + tension + bending): the
        // stiffness matrix is pentadiagonal (bending couples second neighbours).
        let mut a0 = vec![0.0; n];
        let mut a1 = vec![0.0; n.saturating_sub(1)];
        let mut a2 = vec![0.0; n.saturating_sub(2)];
        let mut rhs = vec![[0.0; 3]; n];
        for i in 0..n {
            a0[i] = self.c_node[i] / dt + self.k_tether[i] + self.load_k[i];
            rhs[i] = add(
                scale(self.u[i], self.c_node[i] / dt + self.load_k[i]),
                self.load[i],
            );
        }
        for i in 0..n.saturating_sub(1) {
            // Tension: k_c |u_{i+1} - u_i|^2 / 2.
            a0[i] += self.k_chain;
            a0[i + 1] += self.k_chain;
            a1[i] -= self.k_chain;
        }
        for j in 1..n.saturating_sub(1) {
            // Bending: k_b |u_{j-1} - 2 u_j + u_{j+1}|^2 / 2 (free ends: no moment), with the
            // secant stiffness of the wrinkled tube where the moment reached M_w (lagged by a
            // step: the moment then stays at M_w as the curvature grows).
            let kb = self.k_bend * self.wrinkle_factor(j);
            a0[j - 1] += kb;
            a0[j] += 4.0 * kb;
            a0[j + 1] += kb;
            a1[j - 1] -= 2.0 * kb;
            a1[j] -= 2.0 * kb;
            a2[j - 1] += kb;
        }
        // The anus is held at the entry (by the sphincter and the robot's entry port): pinned,
        // u_0 = 0, so its couplings drop out of the other rows.
        a0[0] = 1.0;
        rhs[0] = [0.0; 3];
        if n > 1 {
            a1[0] = 0.0;
        }
        if n > 2 {
            a2[0] = 0.0;
        }
        solve_pentadiagonal(&a0, &a1, &a2, &mut rhs);
        self.u_prev = std::mem::replace(&mut self.u, rhs);
        self.u[0] = [0.0; 3];
        // The wall's local yield: follows the indentation under load, relaxes with c / k.
        for j in 0..n {
            let k = self.k_wall[j];
            let decay = if self.c_wall > 0.0 {
                (-dt * k / self.c_wall).exp()
            } else {
                0.0
            };
            for b in 0..self.bins {
                let cell = j * self.bins + b;
                self.yield_m[cell] = self.demand_m[cell].max(self.yield_m[cell] * decay);
                self.demand_m[cell] = 0.0;
            }
        }
        // The deformed fine centreline.
        for k in 0..self.rest.points.len() {
            let d = self.displacement_at(self.rest.s_m[k]);
            self.deformed.points[k] = add(self.rest.points[k], d);
        }
        self.last_total = self.total_normal_n;
        self.total_normal_n = 0.0;
        self.last_wall_energy_j = self.wall_energy_j;
        self.wall_energy_j = 0.0;
        for i in 0..n {
            self.load[i] = [0.0; 3];
            self.load_k[i] = 0.0;
        }
    }

    /// Change of curvature at interior node `j` (from the second difference of the
    /// displacements), 1/m.
    fn curvature_change(&self, j: usize) -> f64 {
        let c = add(sub(self.u[j - 1], scale(self.u[j], 2.0)), self.u[j + 1]);
        norm(c) / (self.h * self.h)
    }

    /// Secant factor of the bending stiffness at node `j`: 1 below the wrinkling moment,
    /// M_w / (EI kappa) past it.
    fn wrinkle_factor(&self, j: usize) -> f64 {
        let m = self.ei * self.curvature_change(j);
        if m > self.m_wrinkle[j] && m > 0.0 {
            self.m_wrinkle[j] / m
        } else {
            1.0
        }
    }

    /// Bending energy of interior node `j` for the wrinkling law M = min(EI kappa, M_w), J.
    fn bending_energy_j(&self, j: usize) -> f64 {
        let k = self.curvature_change(j);
        let mw = self.m_wrinkle[j];
        if self.ei <= 0.0 {
            0.0
        } else if self.ei * k <= mw {
            0.5 * self.ei * k * k * self.h
        } else {
            (mw * k - 0.5 * mw * mw / self.ei) * self.h
        }
    }

    /// Largest bending moment of the colon now, N m (at most the wrinkling moment).
    pub fn max_bending_moment_n_m(&self) -> f64 {
        (1..self.u.len().saturating_sub(1))
            .map(|j| (self.ei * self.curvature_change(j)).min(self.m_wrinkle[j]))
            .fold(0.0, f64::max)
    }

    /// Node positions of the deformed centreline, entry first (world frame, metres).
    pub fn node_positions(&self) -> Vec<[f64; 3]> {
        self.node_s
            .iter()
            .zip(&self.u)
            .map(|(&s, u)| add(self.rest.point_at(s), *u))
            .collect()
    }

    /// Node displacements from rest, metres.
    pub fn displacements(&self) -> &[[f64; 3]] {
        &self.u
    }

    /// Local wall yield of node `j`, bin `b`, metres.
    pub fn wall_yield_m(&self, j: usize, b: usize) -> f64 {
        self.yield_m.get(j * self.bins + b).copied().unwrap_or(0.0)
    }

    /// Elastic energy of the tethers and the chain (tension and bending), J.
    pub fn chain_energy_j(&self) -> f64 {
        let mut e = 0.0;
        for (i, u) in self.u.iter().enumerate() {
            e += 0.5 * self.k_tether[i] * dot(*u, *u);
            if i + 1 < self.u.len() {
                let d = sub(self.u[i + 1], *u);
                e += 0.5 * self.k_chain * dot(d, d);
            }
            if i + 2 < self.u.len() {
                e += self.bending_energy_j(i + 1);
            }
        }
        e
    }

    /// The deformed state now.
    pub fn truth(&self) -> TissueTruth {
        let mut t = TissueTruth {
            nodes_m: self.node_positions(),
            node_s_m: self.node_s.clone(),
            total_normal_force_n: self.last_total,
            stored_energy_j: self.chain_energy_j() + self.last_wall_energy_j,
            ..Default::default()
        };
        for (j, u) in self.u.iter().enumerate() {
            let d = norm(*u);
            let w = (0..self.bins)
                .map(|b| self.yield_m[j * self.bins + b])
                .fold(0.0, f64::max);
            t.max_centreline_displacement_m = t.max_centreline_displacement_m.max(d);
            t.max_wall_indentation_m = t.max_wall_indentation_m.max(w);
            t.max_wall_displacement_m = t.max_wall_displacement_m.max(d + w);
            t.max_tether_force_n = t.max_tether_force_n.max(self.k_tether[j] * d);
        }
        t
    }

    /// Per-vertex parameters of a wall mesh for [`Colon::deform_vertices`]: the material arc
    /// length and angle bin of each vertex, and its rest offset from the centreline.
    pub fn vertex_params(&self, mesh: &TriMesh) -> Vec<(f64, usize, [f64; 3])> {
        let mut out = Vec::with_capacity(mesh.vertices.len());
        let mut hint = None;
        for &v in &mesh.vertices {
            // The search runs on the deformed centreline: call this before the colon moves.
            let (i, t, s, _) = self.closest(v, hint, 12);
            hint = Some(i);
            let pts = &self.rest.points;
            let q = add(pts[i], scale(sub(pts[i + 1], pts[i]), t));
            let r = sub(v, q);
            let tan = normalize(sub(pts[i + 1], pts[i]));
            let e1 = self.e1[i];
            let e2 = cross(tan, e1);
            let ang = dot(r, e2).atan2(dot(r, e1));
            let bin = (((ang / std::f64::consts::TAU).rem_euclid(1.0) * self.bins as f64) as usize)
                .min(self.bins - 1);
            out.push((s, bin, r));
        }
        out
    }

    /// Writes the deformed positions of a wall mesh's vertices into `out`: each vertex's ring
    /// moves with the centreline at its arc length and turns with it (the minimal rotation of
    /// the rest tangent onto the deformed one, so the ring stays a cross-section of the
    /// deformed tube, as the contact law's tube around the deformed centreline is), and the
    /// vertex moves outwards by the wall's local yield in its bin. A ring only translated
    /// would shear the tube where the colon turns: across the deformed axis it would be
    /// narrower than the mechanical lumen by the cosine of the turn, and a tip pressed into a
    /// tented flexure could end up outside the drawn wall (a black frame).
    pub fn deform_vertices(
        &self,
        rest: &[[f64; 3]],
        params: &[(f64, usize, [f64; 3])],
        out: &mut Vec<[f64; 3]>,
    ) {
        out.clear();
        // Per fine segment: the minimal rotation of the rest tangent onto the deformed one.
        let (rp, dp) = (&self.rest.points, &self.deformed.points);
        let rot: Vec<UnitQuaternion<f64>> = (0..rp.len().saturating_sub(1))
            .map(|k| {
                let a = Vector3::from(normalize(sub(rp[k + 1], rp[k])));
                let b = Vector3::from(normalize(sub(dp[k + 1], dp[k])));
                UnitQuaternion::rotation_between(&a, &b).unwrap_or_else(UnitQuaternion::identity)
            })
            .collect();
        let s_m = &self.rest.s_m;
        let segment = |s: f64| {
            s_m.partition_point(|&x| x <= s)
                .saturating_sub(1)
                .min(rot.len().saturating_sub(1))
        };
        let hinges = self.hinges(&rot, &segment);
        for (v, (s, bin, r)) in rest.iter().zip(params) {
            let (i, t) = self.node_at(*s);
            let j = if t < 0.5 {
                i
            } else {
                (i + 1).min(self.node_s.len() - 1)
            };
            let w = self.wall_yield_m(j, *bin);
            let hinge = hinges.iter().find(|h| (*s - h.s_m).abs() < h.half_width_m);
            let (foot_def, r_def) = match hinge {
                // Inside a hinge's fan: the ring turns about the hinge point, part way from the
                // leg before to the leg after by its place in the fan.
                Some(h) => {
                    let lambda = (*s - h.s_m + h.half_width_m) / (2.0 * h.half_width_m);
                    let q = h.before.slerp(&h.after, lambda);
                    (h.point, (q * Vector3::from(*r)).into())
                }
                None => {
                    let q = rot
                        .get(segment(*s))
                        .copied()
                        .unwrap_or_else(UnitQuaternion::identity);
                    (
                        add(sub(*v, *r), self.displacement_at(*s)),
                        (q * Vector3::from(*r)).into(),
                    )
                }
            };
            let rn = norm(r_def);
            let radial = if rn > 1e-9 {
                scale(r_def, w / rn)
            } else {
                [0.0; 3]
            };
            out.push(add(add(foot_def, r_def), radial));
        }
    }

    /// Where the drawn wall fans about a fold of the deformed centreline.
    ///
    /// The displacement field is linear between nodes, so where the colon folds (a wrinkled
    /// colon bends at its wrinkling moment, which concentrates the turn on the node under the
    /// load) the deformed centreline turns by a finite angle at a node, and the contact law's
    /// wall, the tube around that polyline, has a round outer side there: a sphere about the
    /// node. Rings that each turned with their own leg would leave that wedge to a few long
    /// chords that cut into the lumen (to 0.76 of the radius at a 71-degree fold), and a lens
    /// pressed into the wedge would sit outside the drawn wall. So the rings within
    /// `r tan(turn / 2)` of the node (the part of each leg whose inner side lies inside the other
    /// leg's tube anyway), at most half a node spacing, are drawn as a fan about the node
    /// instead, their rotation interpolated from one leg's to the other's: their outer side then
    /// lies on the sphere. Folds of less than [`HINGE_MIN_TURN_RAD`] are drawn as they are.
    fn hinges(&self, rot: &[UnitQuaternion<f64>], segment: &dyn Fn(f64) -> usize) -> Vec<Hinge> {
        let m = self.node_s.len();
        if m < 3 || rot.is_empty() {
            return Vec::new();
        }
        let h = self.node_s[m - 1] / (m - 1) as f64;
        (1..m - 1)
            .filter_map(|j| {
                let s = self.node_s[j];
                let (kb, ka) = (segment(s - 0.25 * h), segment(s + 0.25 * h));
                let (before, after) = (rot[kb], rot[ka]);
                // The deformed legs' turn beyond the rest centreline's own.
                let turn_between = |c: &Centreline| {
                    let (a, b) = (c.tangent_at(s - 0.25 * h), c.tangent_at(s + 0.25 * h));
                    dot(a, b).clamp(-1.0, 1.0).acos()
                };
                let turn = turn_between(&self.deformed) - turn_between(&self.rest);
                if turn.is_nan() || turn <= HINGE_MIN_TURN_RAD {
                    return None;
                }
                let half_width_m =
                    (self.rest.radius_at(s) * (0.5 * turn.min(2.5)).tan()).min(0.5 * h);
                Some(Hinge {
                    s_m: s,
                    half_width_m,
                    point: self.deformed.point_at(s),
                    before,
                    after,
                })
            })
            .collect()
    }
}

/// Smallest fold of the deformed centreline at a node drawn as a fan (see `Colon::hinges`), in
/// radians: below it the chords between the legs' rings sag by less than 0.1 % of the radius
/// (1 - cos(turn / 2)).
pub const HINGE_MIN_TURN_RAD: f64 = 0.09;

/// A fold of the deformed centreline at a node, drawn as a fan of rings about it.
struct Hinge {
    /// Material arc length of the node, metres.
    s_m: f64,
    /// Rings within this arc length of the node are drawn in the fan, metres.
    half_width_m: f64,
    /// The deformed centreline at the node.
    point: [f64; 3],
    /// Rest-to-deformed rotation of the leg before the node.
    before: UnitQuaternion<f64>,
    /// The same for the leg after.
    after: UnitQuaternion<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TissueSegment;
    use crate::validate_tissue::straight_phantom;

    fn compliant() -> TissueConfig {
        TissueConfig {
            model: WallModel::Compliant,
            ..Default::default()
        }
    }

    #[test]
    fn pentadiagonal_solver_matches_a_dense_solve() {
        // A random SPD pentadiagonal matrix (diagonally dominant), solved against the dense
        // matrix's product.
        let n = 9;
        let mut r = 0.37_f64;
        let mut rnd = || {
            r = (r * 997.0 + 0.123).fract();
            r - 0.5
        };
        let a1: Vec<f64> = (0..n - 1).map(|_| rnd()).collect();
        let a2: Vec<f64> = (0..n - 2).map(|_| rnd()).collect();
        let a0: Vec<f64> = (0..n).map(|_| 3.0 + rnd()).collect();
        let b: Vec<[f64; 3]> = (0..n).map(|_| [rnd(), rnd(), rnd()]).collect();
        let mut dense = vec![vec![0.0; n]; n];
        for i in 0..n {
            dense[i][i] = a0[i];
            if i + 1 < n {
                dense[i + 1][i] = a1[i];
                dense[i][i + 1] = a1[i];
            }
            if i + 2 < n {
                dense[i + 2][i] = a2[i];
                dense[i][i + 2] = a2[i];
            }
        }
        let mut x = b.clone();
        solve_pentadiagonal(&a0, &a1, &a2, &mut x);
        for i in 0..n {
            for c in 0..3 {
                let ax: f64 = (0..n).map(|j| dense[i][j] * x[j][c]).sum();
                assert!((ax - b[i][c]).abs() < 1e-12, "row {i}: {ax} vs {}", b[i][c]);
            }
        }
    }

    #[test]
    fn bending_stiffness_spreads_a_point_load() {
        // The same lateral load on a mobile chain: with the colon's flexural rigidity the
        // displacement spreads further along it and the peak is lower than on a string.
        let p = straight_phantom(1.2).unwrap();
        let run = |ei: f64| {
            let cfg = TissueConfig {
                tether_stiffness_n_per_m2: 100.0,
                bending_stiffness_n_m2: ei,
                ..compliant()
            };
            let mut colon = Colon::new(&p.centreline, &cfg, 0.002).unwrap();
            let mid = (colon.nodes() - 1) / 2;
            let h = 1.2 / (colon.nodes() - 1) as f64;
            for _ in 0..4000 {
                colon.apply_load(h * mid as f64, [1.0, 0.0, 0.0]);
                colon.step();
            }
            let u = colon.displacements();
            (u[mid][0], u[mid + 5][0] / u[mid][0])
        };
        let (peak_string, spread_string) = run(0.0);
        let peak_beam_only = {
            // Without wrinkling (a high pressure) the beam is stiffer still.
            let cfg = TissueConfig {
                tether_stiffness_n_per_m2: 100.0,
                insufflation_pressure_pa: 1e9,
                ..compliant()
            };
            let mut colon = Colon::new(&p.centreline, &cfg, 0.002).unwrap();
            let mid = (colon.nodes() - 1) / 2;
            let h = 1.2 / (colon.nodes() - 1) as f64;
            for _ in 0..4000 {
                colon.apply_load(h * mid as f64, [1.0, 0.0, 0.0]);
                colon.step();
            }
            colon.displacements()[mid][0]
        };
        let (peak_beam, spread_beam) = run(crate::config::COLON_BENDING_STIFFNESS_N_M2);
        assert!(peak_beam < peak_string, "{peak_beam} vs {peak_string}");
        assert!(
            spread_beam > spread_string,
            "{spread_beam} vs {spread_string}"
        );
        assert!(
            peak_beam_only < peak_beam,
            "{peak_beam_only} vs {peak_beam}"
        );
    }

    #[test]
    fn a_wrinkled_colon_bends_at_the_wrinkling_moment() {
        // A 3 N load on the default colon bends it past the wrinkling moment of 9 mmHg: the
        // moment settles at M_w (within 2 %) instead of EI kappa.
        let p = straight_phantom(1.2).unwrap();
        let cfg = TissueConfig {
            tether_stiffness_n_per_m2: 100.0,
            ..compliant()
        };
        let mut colon = Colon::new(&p.centreline, &cfg, 0.002).unwrap();
        let mid = (colon.nodes() - 1) / 2;
        let h = 1.2 / (colon.nodes() - 1) as f64;
        for _ in 0..5000 {
            colon.apply_load(h * mid as f64, [3.0, 0.0, 0.0]);
            colon.step();
        }
        let mw = 0.5 * cfg.insufflation_pressure_pa * std::f64::consts::PI * 0.025_f64.powi(3);
        let m = colon.max_bending_moment_n_m();
        let linear = cfg.bending_stiffness_n_m2 * colon.curvature_change(mid);
        assert!(
            linear > 1.2 * mw,
            "not wrinkled: EI kappa {linear} vs M_w {mw}"
        );
        assert!((m - mw).abs() < 0.02 * mw, "moment {m} vs M_w {mw}");
        assert!(colon.truth().stored_energy_j.is_finite());
    }

    #[test]
    fn bad_configuration_names_the_field() {
        let mut c = compliant();
        c.wall_stiffness_n_per_m = f64::NAN;
        assert_eq!(
            check_config(&c).unwrap_err().field,
            "tissue.wall_stiffness_n_per_m"
        );
        let mut c = compliant();
        c.segments.push(TissueSegment {
            label: "sigmoid".into(),
            s_start_m: 0.5,
            s_end_m: 0.2,
            ..Default::default()
        });
        assert_eq!(
            check_config(&c).unwrap_err().field,
            "tissue.segments[0].s_end_m"
        );
        let p = straight_phantom(0.6).unwrap();
        assert_eq!(
            Colon::new(&p.centreline, &TissueConfig::default(), 0.002)
                .unwrap_err()
                .field,
            "tissue.model"
        );
    }

    #[test]
    fn contact_depth_and_normal_in_a_straight_tube() {
        let p = straight_phantom(0.6).unwrap();
        let colon = Colon::new(&p.centreline, &compliant(), 0.002).unwrap();
        // Scope radius 6.5 mm on the axis: free.
        assert!(colon.contact([0.0, 0.0, 0.3], 0.0065, None).is_none());
        // 20 mm off the axis towards -y: 1.5 mm into the 25 mm wall, normal -y.
        let c = colon.contact([0.0, -0.020, 0.3], 0.0065, None).unwrap();
        assert!((c.depth_m - 0.0015).abs() < 1e-9, "{c:?}");
        assert!((c.normal[1] + 1.0).abs() < 1e-9, "{c:?}");
        assert!((c.s_m - 0.3).abs() < 1e-9);
        // Behind the entry: the guide's business.
        assert!(colon.contact([0.0, -0.02, -0.05], 0.0065, None).is_none());
        // Past the closed far end: pushed back along the axis.
        let c = colon.contact([0.0, 0.0, 0.605], 0.0065, None).unwrap();
        assert!(
            (c.normal[2] - 1.0).abs() < 1e-9 && (c.depth_m - 0.0115).abs() < 1e-9,
            "{c:?}"
        );
    }

    #[test]
    fn segments_set_the_tethers_and_a_mobile_segment_moves_further() {
        let p = straight_phantom(1.0).unwrap();
        let mut cfg = compliant();
        cfg.segments.push(TissueSegment {
            label: "sigmoid".into(),
            s_start_m: 0.4,
            s_end_m: 0.8,
            tether_stiffness_n_per_m2: 100.0,
            wall_stiffness_n_per_m: Some(800.0),
        });
        let mut colon = Colon::new(&p.centreline, &cfg, 0.002).unwrap();
        assert_eq!(colon.wall_stiffness_at(0.6), 800.0);
        assert_eq!(colon.wall_stiffness_at(0.2), cfg.wall_stiffness_n_per_m);
        for _ in 0..2000 {
            colon.apply_load(0.2, [0.5, 0.0, 0.0]);
            colon.apply_load(0.6, [0.5, 0.0, 0.0]);
            colon.step();
        }
        let fixed = colon.displacement_at(0.2)[0];
        let mobile = colon.displacement_at(0.6)[0];
        assert!(mobile > 10.0 * fixed && fixed > 0.0, "{fixed} {mobile}");
        // The deformed centreline moved with the nodes, the anus stayed.
        let (s, d) = colon.centreline().project([mobile, 0.0, 0.6]);
        assert!((s - 0.6).abs() < 1e-6 && d < 1e-9, "{s} {d}");
        assert_eq!(colon.displacement_at(0.0), [0.0; 3]);
        let t = colon.truth();
        assert!((t.max_centreline_displacement_m - mobile).abs() < 1e-3 * mobile.max(1e-9) + 1e-6);
        assert!(t.max_tether_force_n > 0.0);
    }

    #[test]
    fn deformed_vertices_follow_centreline_and_yield() {
        let p = straight_phantom(0.6).unwrap();
        let mut colon = Colon::new(
            &p.centreline,
            &TissueConfig {
                tether_stiffness_n_per_m2: 1e9,
                ..compliant()
            },
            0.002,
        )
        .unwrap();
        let params = colon.vertex_params(&p.mesh);
        // A direction inside one angle bin (255 degrees: bin 11 of 16) and on a ring vertex
        // (24 per ring, every 15 degrees).
        let a = 255f64.to_radians();
        let dir = [a.cos(), a.sin(), 0.0];
        let c = colon
            .contact(add(scale(dir, 0.020), [0.0, 0.0, 0.3]), 0.0065, None)
            .unwrap();
        let f = colon.normal_force(c.s_m, c.depth_m, 0.0);
        colon.apply_reaction(&c, scale(dir, f), f);
        colon.step();
        let mut out = Vec::new();
        colon.deform_vertices(&p.mesh.vertices, &params, &mut out);
        // The ring vertex nearest the contact moved out by the indentation.
        let target = add(scale(dir, 0.025), [0.0, 0.0, 0.3]);
        let mut best = (f64::INFINITY, 0.0);
        for (v, o) in p.mesh.vertices.iter().zip(&out) {
            let d = norm(sub(*v, target));
            if d < best.0 {
                best = (d, dot(sub(*o, *v), dir));
            }
        }
        assert!(best.0 < 0.003 && (best.1 - 0.0015).abs() < 1e-4, "{best:?}");
    }

    /// A wall vertex's (arc length, angle bin, rest radial vector), as `Colon::vertex_params` gives.
    type VertexParam = (f64, usize, [f64; 3]);

    /// A 1.2 m mobile colon (soft tethers) after 6 s under a steady 3 N lateral load at 0.6 m:
    /// the phantom, the colon and the wall mesh's vertex parameters.
    fn colon_bent_at_the_middle() -> (crate::phantom::Phantom, Colon, Vec<VertexParam>) {
        let p = straight_phantom(1.2).unwrap();
        let mut colon = Colon::new(
            &p.centreline,
            &TissueConfig {
                tether_stiffness_n_per_m2: 100.0,
                ..compliant()
            },
            0.002,
        )
        .unwrap();
        let params = colon.vertex_params(&p.mesh);
        for _ in 0..3000 {
            colon.apply_load(0.6, [3.0, 0.0, 0.0]);
            colon.step();
        }
        (p, colon, params)
    }

    #[test]
    fn deformed_rings_stay_cross_sections_of_the_bent_tube() {
        // A mobile colon bent by a 3 N lateral load: every drawn wall vertex lies at the lumen
        // radius from the deformed centreline (the contact law's wall), within 2 %.
        let (p, colon, params) = colon_bent_at_the_middle();
        let turn = {
            let u = colon.displacements();
            let h = 1.2 / (u.len() - 1) as f64;
            (1..u.len())
                .map(|i| ((u[i][0] - u[i - 1][0]) / h).abs().atan())
                .fold(0.0, f64::max)
        };
        assert!(turn > 0.2, "the colon barely turned: {turn} rad");
        let mut out = Vec::new();
        colon.deform_vertices(&p.mesh.vertices, &params, &mut out);
        let mut worst: f64 = 0.0;
        for (o, (s, _, _)) in out.iter().zip(&params) {
            // Away from the ends and from the load, where the wrinkled colon kinks (the
            // inner side of a kink lies inside the other leg's tube: a crease, not a ring).
            if *s < 0.05 || *s > 1.15 || (*s - 0.6).abs() < 0.06 {
                continue;
            }
            let (_, d) = colon.centreline().project(*o);
            worst = worst.max((d - 0.025).abs());
        }
        assert!(
            worst < 0.0005,
            "drawn wall off the lumen radius by {worst} m (turn {turn} rad)"
        );
    }

    #[test]
    fn the_drawn_wall_encloses_the_contact_laws_lumen_at_a_hinge() {
        // The wrinkled colon under a 3 N lateral load folds at the node under the load: the
        // deformed centreline kinks there and the contact law's wall around it has a round outer
        // side (a sphere about the node). The drawn wall must not cut inside it, or a lens in the
        // outer wedge sits outside the drawn tube and sees a black frame: every triangle's
        // centroid and edge midpoints on the outer side near the hinge lie at least 97 % of the
        // lumen radius from the deformed centreline.
        let (p, colon, params) = colon_bent_at_the_middle();
        let (b0, b1) = (
            colon.centreline().tangent_at(0.55),
            colon.centreline().tangent_at(0.65),
        );
        let kink = dot(b0, b1).clamp(-1.0, 1.0).acos();
        assert!(kink > 0.5, "the colon did not fold at the load: {kink} rad");
        // The outer side of the fold: against the load.
        let outer = normalize(sub(b0, b1));
        let hinge = colon.centreline().point_at(0.6);
        let mut out = Vec::new();
        colon.deform_vertices(&p.mesh.vertices, &params, &mut out);
        let mut worst = f64::INFINITY;
        let mut checked = 0;
        for tri in &p.mesh.triangles {
            let v = tri.map(|k| out[k as usize]);
            if tri
                .iter()
                .any(|&k| (params[k as usize].0 - 0.6).abs() > 0.08)
            {
                continue;
            }
            let c = scale(add(add(v[0], v[1]), v[2]), 1.0 / 3.0);
            for q in [
                c,
                scale(add(v[0], v[1]), 0.5),
                scale(add(v[1], v[2]), 0.5),
                scale(add(v[2], v[0]), 0.5),
            ] {
                if dot(normalize(sub(q, hinge)), outer) < 0.5 {
                    continue;
                }
                let (_, d) = colon.centreline().project(q);
                worst = worst.min(d / 0.025);
                checked += 1;
            }
        }
        assert!(checked > 20, "too few outer points checked: {checked}");
        eprintln!("outer side at the hinge: {worst:.3} of the radius, kink {kink:.2} rad, {checked} points");
        assert!(
            worst > 0.97,
            "the drawn wall cuts into the lumen at the hinge: {worst} of the radius (kink {kink} rad)"
        );
    }
}
