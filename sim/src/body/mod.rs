//! The endoscope's body in the twin: the Cosserat chain ([`rod`]), the tendon drive of the
//! active section ([`tendon`]), the motors and friction wheels ([`wheels`]), assembled in
//! [`ScopeBody`] inside a phantom.
//!
//! Geometry: the rod's proximal end (s = 0) is held on the phantom's entry axis (the
//! centreline's first point and tangent) by the insertion drive; at t = 0 the distal
//! `initial_insertion_m` of the rod is inside the phantom and the rest lies straight behind
//! the entry in a guide tube (a frictionless tube 2 mm wider in radius than the scope). Link frames:
//! z along the rod towards the tip, x = d1, y = d2 with d2 along gravity at the start (so the
//! camera's image "down" is the world's down when the tip is straight). Walls are fixed rapier
//! trimesh colliders (two-sided: a one-sided mesh let capsules tunnel into the folds) with
//! the configured wall friction.

pub mod rod;
pub mod tendon;
pub mod wheels;

use std::collections::HashMap;

use endotwin_hal::{
    DeviceError, ErrorKind, MotorCommand, MotorFaults, MotorLimits, MotorState, Motors, Stamp,
};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;

use crate::config::{
    EndoscopeConfig, PhysicsConfig, TendonConfig, TissueConfig, WallModel, WheelConfig,
};
use crate::phantom::{Centreline, Phantom, TriMesh};
use crate::rng::SimRng;
use crate::tissue::{Colon, WallContact};
use crate::truth::{Contact, RodStrain, ScopeTruth};
use rod::{BaseMode, Rod, RodParams, ROD_GROUP, WALL_GROUP};
use tendon::TendonDrive;
use wheels::MotorModel;

/// Why the body could not be built.
#[derive(Debug, thiserror::Error)]
pub enum BodyError {
    /// A configuration value is out of range.
    #[error("endoscope configuration `{field}`: {message}")]
    InvalidConfig {
        /// The offending field (`endoscope.links`, `physics.dt_s`, ...).
        field: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The phantom cannot be used as a collider.
    #[error("phantom `{name}`: {message}")]
    Phantom {
        /// The phantom's name.
        name: String,
        /// What is wrong.
        message: String,
    },
}

/// The motors' error (the twin's motors only refuse non-finite commands).
#[derive(Debug, thiserror::Error)]
#[error("twin motors: {0}")]
pub struct TwinMotorError(String);

impl DeviceError for TwinMotorError {
    fn kind(&self) -> ErrorKind {
        ErrorKind::InvalidData
    }
    fn device(&self) -> &str {
        "twin motors"
    }
}

/// Clearance of the guide tube behind the entry, in metres (between the scope and the
/// middle of each of the tube's flat sides).
pub const GUIDE_CLEARANCE_M: f64 = 0.002;

/// Sides of the guide tube's polygonal cross-section (one side flat at the bottom; the
/// inscribed radius is the scope's radius plus [`GUIDE_CLEARANCE_M`], so the flat sides keep the
/// 2 mm clearance and the corners allow 2.16 mm).
///
/// Where the physics time went: the shaft behind the entry lies on the guide's floor, and every
/// side within the contact prediction distance ([`rod::CONTACT_PREDICTION_M`]) of a link is a
/// contact plane the solver works on. In the former 24-gon the sides at 15..60 degrees from the
/// floor are only 0.07..1.0 mm from a link resting on it (7 planes a link): on Task 3 about 1250
/// guide contact points against about 30 with the phantom, most of the physics step. With 8
/// sides the next sides are 45 degrees away and 0.59 mm from the resting link (3 planes, about
/// 550 points). The guide is a frictionless modelling aid that keeps the shaft on the entry
/// axis. Measured (oracle depth unless said, 20 s, one core, loaded machine, main's binary in the
/// same minute), physics per control step:
/// * Task 3: 7.0-7.4 ms (24-gon, 5 cm rings, 3 cm chunks) -> 3.0-3.2 ms (8 sides,
///   [`GUIDE_SEGMENT_M`]); Task 1: 7.1-7.8 -> 3.1 ms; with VDEN depth 7.31 -> 3.22 (Task 3) and
///   7.52 -> 3.31 ms (Task 1).
/// * The 24-gon in [`GUIDE_SEGMENT_M`] segments (the same surface): 4.6 ms, but the shortened
///   Task 2 of `tests/scenarios.rs` then oscillated (L_et 1652 / 1783 mm, planning / no planning,
///   against 380 / 396 mm with the former guide and 287 / 304 mm with 8 sides; the test allows
///   600): Task 2's adaptive servo is sensitive to small changes of the contact dynamics.
/// * The guide's own contact forces came out jumpier on the full Task 1 (std 0.34 N against
///   0.17 N, largest per step 4.88 N against 2.17 N, largest 0.1 s mean 2.76 N against 1.38 N;
///   outcome unchanged: T_in 102.9 s, L_et 1838 against 1854 mm; full Task 3, oracle, planning:
///   success, T_in 132.4 s, L_et 2485 mm, largest 4.57 N per step / 3.91 N over 0.1 s). Those
///   figures counted the guide; since then [`ScopeTruth::contacts`](crate::truth::ScopeTruth),
///   and with it the contact-force metrics and the 5 N safety limit, holds the phantom's
///   contacts only (the guide is the robot's hardware, not tissue).
pub const GUIDE_SIDES: usize = 8;

/// Length of the guide tube's triangles along its axis and of its collider chunks, in metres.
///
/// The tube is straight, so long triangles give exactly the same surface: 0.3 m (a 1.6 m guide
/// is 6 chunks of 16 triangles) instead of rings of 5 cm in 3 cm chunks ([`WALL_CHUNK_M`], tuned
/// for the phantom's curved wall), which gave each link 2 to 3 contact pairs with the guide, each
/// solved with its own contact points.
pub const GUIDE_SEGMENT_M: f64 = 0.3;

/// The simulated endoscope inside its phantom.
pub struct ScopeBody {
    rod: Rod,
    motors: MotorModel,
    tendons: TendonDrive,
    /// Active joints and the part of their Voronoi length inside the active section.
    active_joints: Vec<(usize, f64)>,
    dt_s: f64,
    dt_ns: u64,
    t_ns: u64,
    centreline: Centreline,
    /// The tip's arc length along the centreline, tracked continuously.
    progress: crate::progress::ProgressTracker,
    entry_dir: Vector3<f64>,
    initial_insertion_m: f64,
    /// Wall colliders: true for the phantom's, false for the guide tube's.
    wall_colliders: HashMap<ColliderHandle, bool>,
    collider_link: HashMap<ColliderHandle, usize>,
    pending_cmd: [f64; 3],
    halted: bool,
    /// The configured Coulomb limit of the wheels, N (fault injection scales it).
    wheel_force_n: f64,
    /// Motors stalled by fault injection.
    stalled: [bool; 3],
    /// The compliant, mobile colon (`tissue.model = "compliant"`); `None`: the phantom is a fixed
    /// trimesh collider.
    colon: Option<Colon>,
    /// The contact patches of the last step on the compliant wall.
    tissue_contacts: Vec<Contact>,
    /// Per link, the centreline segment of its last wall contact (the search hint).
    tissue_hints: Vec<Option<usize>>,
    wall_friction: f64,
}

fn cfg_err(field: &'static str, message: impl Into<String>) -> BodyError {
    BodyError::InvalidConfig {
        field,
        message: message.into(),
    }
}

/// Frame at `origin` whose z is `dir` and whose y is as close as possible to `down`.
pub fn frame_along(origin: Vector3<f64>, dir: Vector3<f64>, down: Vector3<f64>) -> Isometry3<f64> {
    let z = dir.normalize();
    let mut y = down - z * down.dot(&z);
    if y.norm() < 1e-6 {
        let alt = if z.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        y = alt - z * alt.dot(&z);
    }
    let y = y.normalize();
    let x = y.cross(&z);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(origin),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// A straight tube mesh (inward normals) from `z0` to `z1` along the frame's z: a prism of
/// `nv` flat sides with inscribed radius `radius`, one side centred on the frame's +y.
fn tube_mesh(
    frame: &Isometry3<f64>,
    z0: f64,
    z1: f64,
    radius: f64,
    nv: usize,
    rings: usize,
) -> TriMesh {
    let mut m = TriMesh::default();
    let half = std::f64::consts::PI / nv as f64;
    // Vertex (circumscribed) radius; vertices half a side either side of +y.
    let radius = radius / half.cos();
    for i in 0..=rings {
        let z = z0 + (z1 - z0) * i as f64 / rings as f64;
        for k in 0..nv {
            let a =
                std::f64::consts::FRAC_PI_2 + half + std::f64::consts::TAU * k as f64 / nv as f64;
            let p = frame * nalgebra::Point3::new(radius * a.cos(), radius * a.sin(), z);
            m.vertices.push([p.x, p.y, p.z]);
        }
    }
    for i in 0..rings {
        for k in 0..nv {
            let a = (i * nv + k) as u32;
            let b = (i * nv + (k + 1) % nv) as u32;
            let c = ((i + 1) * nv + k) as u32;
            let d = ((i + 1) * nv + (k + 1) % nv) as u32;
            m.triangles.push([a, c, b]);
            m.triangles.push([b, c, d]);
        }
    }
    m
}

/// Pre-processing flags of the wall trimeshes.
pub const WALL_MESH_FLAGS: TriMeshFlags = TriMeshFlags::MERGE_DUPLICATE_VERTICES;

/// Adds a fixed trimesh wall.
pub fn add_wall(
    world: &mut PhysicsWorld,
    mesh: &TriMesh,
    friction: f64,
    name: &str,
) -> Result<ColliderHandle, BodyError> {
    let verts: Vec<Vector> = mesh
        .vertices
        .iter()
        .map(|v| Vector::new(v[0] as f32, v[1] as f32, v[2] as f32))
        .collect();
    let col = ColliderBuilder::trimesh_with_flags(verts, mesh.triangles.clone(), WALL_MESH_FLAGS)
        .map_err(|e| BodyError::Phantom {
            name: name.into(),
            message: format!("trimesh collider: {e:?}"),
        })?
        .friction(friction as f32)
        .friction_combine_rule(CoefficientCombineRule::Min)
        .collision_groups(InteractionGroups::new(
            WALL_GROUP,
            ROD_GROUP,
            InteractionTestMode::And,
        ));
    Ok(world.colliders.insert(col))
}

/// Edge of the cubic cells that split a wall mesh into colliders, in metres.
pub const WALL_CHUNK_M: f64 = 0.03;

/// Adds a fixed wall as several trimesh colliders, one per [`WALL_CHUNK_M`] cube of triangle
/// centroids (vertices stored relative to the chunk's centre, the collider placed there).
///
/// Why: rapier recycles a contact pair (skips its narrow phase) while the pair's relative pose
/// drifts less than a bound scaled by the shapes' extents about their origins; one phantom-sized
/// trimesh never qualifies, 3 cm chunks do, and the broad phase culls far chunks (1 m Task 3
/// insertion, 4 substeps: one mesh 0.59 ms a step, 10 cm chunks 0.51, 5 cm 0.49, 3 cm 0.38, 2 cm
/// 0.40, 1.2 cm 0.44, with a 0.5 mm recycle distance and no clustering: 0.49). The surface is
/// the same triangles (no decimation). Chunks are ordered by cell index (deterministic).
pub fn add_wall_chunked(
    world: &mut PhysicsWorld,
    mesh: &TriMesh,
    friction: f64,
    name: &str,
) -> Result<Vec<ColliderHandle>, BodyError> {
    add_wall_in_chunks(world, mesh, friction, name, WALL_CHUNK_M)
}

/// [`add_wall_chunked`] with cubic cells of edge `chunk_m` (metres) instead of [`WALL_CHUNK_M`].
pub fn add_wall_in_chunks(
    world: &mut PhysicsWorld,
    mesh: &TriMesh,
    friction: f64,
    name: &str,
    chunk_m: f64,
) -> Result<Vec<ColliderHandle>, BodyError> {
    let mut cells: std::collections::BTreeMap<[i64; 3], Vec<[u32; 3]>> =
        std::collections::BTreeMap::new();
    for t in &mesh.triangles {
        let mut c = [0.0f64; 3];
        for &i in t {
            let v = mesh
                .vertices
                .get(i as usize)
                .ok_or_else(|| BodyError::Phantom {
                    name: name.into(),
                    message: format!("triangle index {i} out of range"),
                })?;
            for k in 0..3 {
                c[k] += v[k] / 3.0;
            }
        }
        if c.iter().any(|x| !x.is_finite()) {
            return Err(BodyError::Phantom {
                name: name.into(),
                message: "non-finite vertex".into(),
            });
        }
        let key = [
            (c[0] / chunk_m).floor() as i64,
            (c[1] / chunk_m).floor() as i64,
            (c[2] / chunk_m).floor() as i64,
        ];
        cells.entry(key).or_default().push(*t);
    }
    let mut out = Vec::with_capacity(cells.len());
    for (key, tris) in cells {
        let centre = Vector3::new(
            (key[0] as f64 + 0.5) * chunk_m,
            (key[1] as f64 + 0.5) * chunk_m,
            (key[2] as f64 + 0.5) * chunk_m,
        );
        let mut remap: HashMap<u32, u32> = HashMap::new();
        let mut verts: Vec<Vector> = Vec::new();
        let mut idx: Vec<[u32; 3]> = Vec::with_capacity(tris.len());
        for t in &tris {
            let mut nt = [0u32; 3];
            for (k, &i) in t.iter().enumerate() {
                nt[k] = *remap.entry(i).or_insert_with(|| {
                    let v = mesh.vertices[i as usize];
                    verts.push(Vector::new(
                        (v[0] - centre.x) as f32,
                        (v[1] - centre.y) as f32,
                        (v[2] - centre.z) as f32,
                    ));
                    (verts.len() - 1) as u32
                });
            }
            idx.push(nt);
        }
        let col = ColliderBuilder::trimesh_with_flags(verts, idx, WALL_MESH_FLAGS)
            .map_err(|e| BodyError::Phantom {
                name: name.into(),
                message: format!("trimesh collider: {e:?}"),
            })?
            .translation(rod::to_vec(&centre))
            .friction(friction as f32)
            .friction_combine_rule(CoefficientCombineRule::Min)
            .collision_groups(InteractionGroups::new(
                WALL_GROUP,
                ROD_GROUP,
                InteractionTestMode::And,
            ));
        out.push(world.colliders.insert(col));
    }
    Ok(out)
}

impl ScopeBody {
    /// Builds the scope in `phantom`, its proximal end on the entry axis with
    /// `scope.initial_insertion_m` already inside. `rng` is accepted for future randomised
    /// parameters (the body uses no random draws today; it forks the `"body"` stream only).
    pub fn new(
        scope: &EndoscopeConfig,
        tendon: &TendonConfig,
        wheels: &WheelConfig,
        physics: &PhysicsConfig,
        limits: &MotorLimits,
        phantom: &Phantom,
        rng: &mut SimRng,
    ) -> Result<ScopeBody, BodyError> {
        Self::new_with_tissue(scope, tendon, wheels, physics, limits, phantom, None, rng)
    }

    /// [`ScopeBody::new`] with the phantom's tissue mechanics: with `tissue.model =
    /// "compliant"` the wall is the compliant, mobile colon of [`crate::tissue`] instead of a
    /// fixed trimesh collider (the guide tube behind the entry stays a collider).
    #[allow(clippy::too_many_arguments)]
    pub fn new_with_tissue(
        scope: &EndoscopeConfig,
        tendon: &TendonConfig,
        wheels: &WheelConfig,
        physics: &PhysicsConfig,
        limits: &MotorLimits,
        phantom: &Phantom,
        tissue: Option<&TissueConfig>,
        rng: &mut SimRng,
    ) -> Result<ScopeBody, BodyError> {
        let _ = rng.fork("body");
        let length = scope.active_length_m + scope.passive_length_m;
        if !(scope.active_length_m > 0.0 && scope.passive_length_m >= 0.0 && length.is_finite()) {
            return Err(cfg_err(
                "endoscope.active_length_m",
                "lengths must be positive and finite",
            ));
        }
        if scope.links < 4 || scope.links > 1000 {
            return Err(cfg_err(
                "endoscope.links",
                format!("must be within 4..=1000, got {}", scope.links),
            ));
        }
        if scope.diameter_m.is_nan() || scope.diameter_m <= 0.0 {
            return Err(cfg_err("endoscope.diameter_m", "must be > 0"));
        }
        for (f, v) in [
            (
                "endoscope.shaft_bending_stiffness_nm2",
                scope.shaft_bending_stiffness_nm2,
            ),
            (
                "endoscope.active_bending_stiffness_nm2",
                scope.active_bending_stiffness_nm2,
            ),
            (
                "endoscope.torsional_stiffness_nm2",
                scope.torsional_stiffness_nm2,
            ),
            (
                "endoscope.linear_density_kg_per_m",
                scope.linear_density_kg_per_m,
            ),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(cfg_err(f, format!("must be > 0, got {v}")));
            }
        }
        if scope.damping_ratio.is_nan() || scope.damping_ratio < 0.0 {
            return Err(cfg_err("endoscope.damping_ratio", "must be >= 0"));
        }
        if !(scope.initial_insertion_m >= 0.0 && scope.initial_insertion_m <= length) {
            return Err(cfg_err(
                "endoscope.initial_insertion_m",
                format!("must be within 0..={length}"),
            ));
        }
        if !scope.initial_roll_rad.is_finite() {
            return Err(cfg_err("endoscope.initial_roll_rad", "must be finite"));
        }
        for (i, &q) in scope.initial_deflection_rad.iter().enumerate() {
            if !(q >= limits.position_min[i] && q <= limits.position_max[i]) {
                return Err(cfg_err(
                    "endoscope.initial_deflection_rad",
                    format!(
                        "q{} = {q} rad is outside the motor's range {}..={} rad",
                        i + 1,
                        limits.position_min[i],
                        limits.position_max[i]
                    ),
                ));
            }
        }
        if !(physics.dt_s > 0.0 && physics.dt_s <= 0.01) {
            return Err(cfg_err(
                "physics.dt_s",
                format!("must be within (0, 0.01] s, got {}", physics.dt_s),
            ));
        }
        if physics.gravity_m_s2.iter().any(|g| !g.is_finite()) {
            return Err(cfg_err("physics.gravity_m_s2", "must be finite"));
        }
        if phantom.centreline.points.len() < 2 || phantom.mesh.triangles.is_empty() {
            return Err(BodyError::Phantom {
                name: phantom.name.clone(),
                message: "needs a mesh and a centreline of at least 2 points".into(),
            });
        }
        let n = scope.links as usize;
        let l = length / n as f64;
        let ei: Vec<f64> = (0..n)
            .map(|i| {
                let c = (i as f64 + 0.5) * l;
                if c > scope.passive_length_m {
                    scope.active_bending_stiffness_nm2
                } else {
                    scope.shaft_bending_stiffness_nm2
                }
            })
            .collect();
        let params = RodParams {
            length_m: length,
            links: n,
            radius_m: 0.5 * scope.diameter_m,
            ei_nm2: ei,
            gj_nm2: scope.torsional_stiffness_nm2,
            linear_density_kg_per_m: scope.linear_density_kg_per_m,
            damping_ratio: scope.damping_ratio,
            inertia_scale: DEFAULT_INERTIA_SCALE,
            friction: physics.wall_friction,
            body_damping_per_s: SCOPE_BODY_DAMPING_PER_S,
            multibody: USE_MULTIBODY,
            mass_scale: SCOPE_MASS_SCALE,
            stretch_stiffness_n: SCOPE_STRETCH_STIFFNESS_N,
        };
        let (p0, t0) = phantom.entry();
        let entry_dir = Vector3::from(t0).normalize();
        let g = Vector3::from(physics.gravity());
        let down = if g.norm() > 0.0 { g } else { -Vector3::y() };
        let behind = length - scope.initial_insertion_m;
        let anchor = frame_along(Vector3::from(p0) - entry_dir * behind, entry_dir, down)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), scope.initial_roll_rad);
        let max_force = wheels::wheel_force_limit_n(wheels);
        let mut rod = Rod::new(
            params,
            anchor,
            BaseMode::Wheels {
                max_force_n: max_force,
            },
            physics.gravity(),
            physics.dt_s,
            physics.solver_iterations as usize,
        );
        for (i, h) in rod.colliders.iter().enumerate() {
            if let Some(c) = rod.world.colliders.get_mut(*h) {
                c.user_data = i as u128;
            }
        }
        let collider_link: HashMap<ColliderHandle, usize> = rod
            .colliders
            .iter()
            .enumerate()
            .map(|(i, h)| (*h, i))
            .collect();
        let colon = match tissue {
            Some(t) if t.model == WallModel::Compliant => Some(
                Colon::new(&phantom.centreline, t, physics.dt_s).map_err(|e| {
                    BodyError::Phantom {
                        name: phantom.name.clone(),
                        message: e.to_string(),
                    }
                })?,
            ),
            _ => None,
        };
        let walls = if colon.is_some() {
            Vec::new()
        } else {
            add_wall_chunked(
                &mut rod.world,
                &phantom.mesh,
                physics.wall_friction,
                &phantom.name,
            )?
        };
        let guide_frame = frame_along(Vector3::from(p0), entry_dir, down);
        let guide_len = behind + 0.1;
        let rings = ((guide_len / GUIDE_SEGMENT_M).ceil() as usize).max(1);
        let guide = tube_mesh(
            &guide_frame,
            -guide_len,
            0.002,
            0.5 * scope.diameter_m + GUIDE_CLEARANCE_M,
            GUIDE_SIDES,
            rings,
        );
        let guide_h =
            add_wall_in_chunks(&mut rod.world, &guide, 0.0, "guide tube", GUIDE_SEGMENT_M)?;
        let wall_colliders: HashMap<ColliderHandle, bool> = walls
            .iter()
            .map(|h| (*h, true))
            .chain(guide_h.iter().map(|h| (*h, false)))
            .collect();
        // Active joints: the share of each joint's Voronoi cell inside the active section.
        let s_active = scope.passive_length_m;
        let mut active_joints = Vec::new();
        for j in 1..=n {
            let lo = ((j - 1) as f64 * l).max(s_active);
            let hi = (j as f64 * l).min(length);
            if hi > lo + 1e-12 {
                active_joints.push((j, hi - lo));
            }
        }
        let q0 = [
            scope.initial_deflection_rad[0],
            scope.initial_deflection_rad[1],
            scope.initial_insertion_m,
        ];
        let tip0 = rod.tip_pose().translation.vector;
        let progress = crate::progress::ProgressTracker::start(
            &phantom.centreline,
            [tip0.x, tip0.y, tip0.z],
            scope.initial_insertion_m.max(0.0) + 0.05,
        );
        Ok(ScopeBody {
            rod,
            motors: MotorModel::new(limits, q0),
            tendons: TendonDrive::new(tendon, scope.active_length_m),
            active_joints,
            dt_s: physics.dt_s,
            dt_ns: (physics.dt_s * 1e9).round() as u64,
            t_ns: 0,
            centreline: phantom.centreline.clone(),
            progress,
            entry_dir,
            initial_insertion_m: scope.initial_insertion_m,
            wall_colliders,
            collider_link,
            pending_cmd: [0.0; 3],
            halted: false,
            wheel_force_n: max_force,
            stalled: [false; 3],
            colon,
            tissue_contacts: Vec::new(),
            tissue_hints: vec![None; n + 1],
            wall_friction: physics.wall_friction,
        })
    }

    /// Advances exactly `physics.dt_s`: motors track `motor_velocity_cmd` (clamped to the
    /// limits, first-order lag), tendons set the active section's rest curvature, the wheels
    /// push the shaft (Coulomb-limited), and rapier integrates the chain with its contacts.
    pub fn step(&mut self, motor_velocity_cmd: [f64; 3]) {
        let mut cmd = if motor_velocity_cmd.iter().all(|v| v.is_finite()) {
            motor_velocity_cmd
        } else {
            [0.0; 3]
        };
        let held = self.motors.position;
        for (c, &stalled) in cmd.iter_mut().zip(&self.stalled) {
            if stalled {
                *c = 0.0;
            }
        }
        self.motors.step(cmd, self.dt_s);
        for (i, &h) in held.iter().enumerate() {
            if self.stalled[i] {
                // A blocked rotor: no motion, whatever the command.
                self.motors.position[i] = h;
                self.motors.velocity[i] = 0.0;
            }
        }
        let kappa = self
            .tendons
            .update([self.motors.position[0], self.motors.position[1]]);
        for &(j, w) in &self.active_joints {
            self.rod.set_rest(j, [kappa[0] * w, kappa[1] * w, 0.0]);
        }
        self.rod.set_drive_speed(self.motors.velocity[2]);
        self.apply_tissue_forces();
        self.rod.step();
        if let Some(colon) = self.colon.as_mut() {
            colon.step();
            // Progress and the penetration check follow the deformed centreline (material arc
            // lengths: progress is measured along the colon, however it is stretched).
            self.centreline
                .points
                .clone_from(&colon.centreline().points);
        }
        self.t_ns += self.dt_ns;
        let tip = self.rod.tip_pose().translation.vector;
        self.progress
            .update(&self.centreline, [tip.x, tip.y, tip.z]);
    }

    /// Points per link at which the compliant wall is probed (ends, quarters, centre).
    const TISSUE_SAMPLES: usize = 5;

    /// The compliant wall's forces on the links for the next step (and their reactions on the
    /// colon). A link's probe points in contact form its contact patches: a run of neighbouring
    /// probes whose wall normals agree (within 60 degrees) is one patch, so a link that spans a
    /// tight flexure and touches the wall at both ends, or the outer wall at one end and the
    /// inner at the other, has a patch at each, and neither end passes through the wall unseen.
    /// Each patch carries the Kelvin-Voigt normal force of its deepest probe, applied at the
    /// depth-weighted centre of its probes, with Coulomb friction against the slip relative to
    /// the moving wall. Damping and friction are capped at what would stop the link's relative
    /// motion within one step (explicit forces: a larger force would reverse the motion and feed
    /// energy in), the cap shared between the link's patches.
    fn apply_tissue_forces(&mut self) {
        let Self {
            colon,
            rod,
            tissue_contacts,
            tissue_hints,
            wall_friction,
            dt_s,
            ..
        } = self;
        let Some(colon) = colon.as_mut() else { return };
        tissue_contacts.clear();
        let r = rod.params.radius_m;
        let mut probes: Vec<(Vector3<f64>, Option<WallContact>)> =
            Vec::with_capacity(Self::TISSUE_SAMPLES);
        let mut patches: Vec<ContactPatch> = Vec::with_capacity(Self::TISSUE_SAMPLES);
        for (i, hint) in tissue_hints
            .iter_mut()
            .enumerate()
            .take(rod.params.bodies())
        {
            let l = rod.params.body_length_m(i);
            let Some(b) = rod.world.bodies.get_mut(rod.links[i]) else {
                continue;
            };
            b.reset_forces(false);
            b.reset_torques(false);
            let pose = rod::from_pose(b.position());
            probes.clear();
            for k in 0..Self::TISSUE_SAMPLES {
                let z = l * (k as f64 / (Self::TISSUE_SAMPLES - 1) as f64 - 0.5);
                let p = pose * nalgebra::Point3::new(0.0, 0.0, z);
                probes.push((p.coords, colon.contact_hinted([p.x, p.y, p.z], r, hint)));
            }
            contact_patches(&probes, &mut patches);
            if patches.is_empty() {
                continue;
            }
            let m = b.mass() as f64;
            let cap = 0.5 * m / *dt_s / patches.len() as f64;
            let c = pose.translation.vector;
            for patch in &patches {
                let (wc, p) = (&patch.contact, patch.centre());
                let v = b.velocity_at_point(rod::to_vec(&p));
                let v = Vector3::new(v.x as f64, v.y as f64, v.z as f64)
                    - Vector3::from(wc.wall_velocity);
                let n = Vector3::from(wc.normal);
                let vn = v.dot(&n);
                let damp = (colon.wall_damping() * vn).clamp(-cap * vn.abs(), cap * vn.abs());
                let fn_n = (colon.wall_stiffness_at(wc.s_m) * wc.depth_m + damp).max(0.0);
                let vt = v - n * vn;
                let vt_norm = vt.norm();
                let ft = if vt_norm > 1e-9 {
                    -vt * ((*wall_friction * fn_n).min(cap * vt_norm) / vt_norm)
                } else {
                    Vector3::zeros()
                };
                let f = -n * fn_n + ft;
                b.add_force(rod::to_vec(&f), true);
                b.add_torque(rod::to_vec(&(p - c).cross(&f)), true);
                colon.apply_reaction(wc, [-f.x, -f.y, -f.z], fn_n);
                let on_wall = p + n * r;
                tissue_contacts.push(Contact {
                    link: i,
                    point_m: [on_wall.x, on_wall.y, on_wall.z],
                    normal_force_n: fn_n,
                    penetration_m: 0.0,
                });
            }
        }
    }

    /// The compliant colon, when the phantom has one.
    pub fn colon(&self) -> Option<&Colon> {
        self.colon.as_ref()
    }

    /// Fault injection: scales the wheels' grip (the Coulomb limit mu N) by `grip` in [0, 1];
    /// 1 restores the configured drive. Below the shaft's resistance the wheels slip.
    pub fn set_wheel_grip(&mut self, grip: f64) {
        let g = if grip.is_finite() {
            grip.clamp(0.0, 1.0)
        } else {
            1.0
        };
        self.rod.set_wheel_force_limit(self.wheel_force_n * g);
    }

    /// Fault injection: a stalled motor (axis 0..3) does not follow its command; its encoder
    /// reads no motion.
    pub fn set_motor_stalled(&mut self, axis: usize, stalled: bool) {
        if let Some(s) = self.stalled.get_mut(axis) {
            *s = stalled;
        }
    }

    /// Steps with the last command given through the [`Motors`] trait.
    pub fn step_pending(&mut self) {
        let c = if self.halted {
            [0.0; 3]
        } else {
            self.pending_cmd
        };
        self.step(c);
    }

    /// Encoder readings: (positions [q1 rad, q2 rad, q3 m], velocities).
    pub fn motor_state(&self) -> ([f64; 3], [f64; 3]) {
        (self.motors.position, self.motors.velocity)
    }

    /// Simulated time, in nanoseconds.
    pub fn t_ns(&self) -> u64 {
        self.t_ns
    }

    /// The underlying rod (read-only).
    pub fn rod(&self) -> &Rod {
        &self.rod
    }

    /// True insertion of the shaft past the entry, in metres.
    pub fn insertion_m(&self) -> f64 {
        let base = self.rod.base_pose().translation.vector;
        self.initial_insertion_m
            + (base - self.rod.anchor_frame.translation.vector).dot(&self.entry_dir)
    }

    /// The rod's strain at every joint, proximal first (what the FBG fibre senses): the cheap
    /// part of [`ScopeBody::truth`], for sampling the fibre every physics step.
    pub fn strain(&self) -> Vec<RodStrain> {
        let p = &self.rod.params;
        let l = p.link_length_m();
        (1..=p.links)
            .map(|j| {
                let w = self.rod.joint_rotation(j);
                // The rod is inextensible: its axial strain is 0. The distance between the two
                // bodies' joint anchors (tens of micrometres) is the impulse solver's constraint
                // error, not a strain of the rod, and must not reach the fibre model: on a spun
                // fibre an axial strain of 1e-3 reads as 0.3 rad/m of torsion.
                RodStrain {
                    s_m: p.joint_s_m(j),
                    kappa: [w.x / l, w.y / l],
                    tau: w.z / l,
                    axial: 0.0,
                }
            })
            .collect()
    }

    /// World pose of the tip camera (OpenCV axes), without the rest of [`ScopeBody::truth`].
    pub fn camera_pose(&self) -> nalgebra::Isometry3<f64> {
        self.rod.tip_pose()
    }

    /// The complete ground truth at this instant.
    pub fn truth(&self) -> ScopeTruth {
        let p = &self.rod.params;
        let n = p.links;
        let links = self.rod.link_poses();
        let tip = self.rod.tip_pose();
        let base = self.rod.base_pose();
        let strain = self.strain();
        let joint_points = (1..=n)
            .map(|j| {
                let a =
                    links[j - 1] * nalgebra::Point3::new(0.0, 0.0, 0.5 * p.body_length_m(j - 1));
                let b = links[j] * nalgebra::Point3::new(0.0, 0.0, -0.5 * p.body_length_m(j));
                let m = nalgebra::center(&a, &b);
                [m.x, m.y, m.z]
            })
            .collect();
        let (eb, et) = self.rod.energies(false);
        // The phantom's contacts only: the guide tube behind the entry is the robot's own
        // hardware, not tissue, so its forces are neither wall contact nor a safety concern.
        let contacts = if self.colon.is_some() {
            self.tissue_contacts.clone()
        } else {
            self.contacts_with(true)
        };
        let max_pen = self.max_wall_penetration_m();
        let progress = self.progress.s_m();
        ScopeTruth {
            t_ns: self.t_ns,
            links,
            camera: tip,
            base,
            strain,
            joint_points_m: joint_points,
            bending_energy_j: eb,
            torsion_energy_j: et,
            contacts,
            max_penetration_m: max_pen,
            insertion_m: self.insertion_m(),
            progress_m: progress,
            q: self.motors.position,
            tissue: self.colon.as_ref().map(|c| c.truth()),
        }
    }

    /// Largest penetration of the scope into the phantom's wall, in metres: from the
    /// contacts with the phantom collider (the guide tube behind the entry is a modelling
    /// aid and not counted) and, independently, from the geometry: the distance of each link
    /// centre and end to the centreline plus the scope radius, minus the local lumen radius
    /// (exact for generated phantoms up to the mesh's chord error).
    ///
    /// A compliant wall yields to the scope (its surface follows the scope's), so nothing
    /// penetrates it: 0; its indentation is reported in [`ScopeTruth::tissue`].
    pub fn max_wall_penetration_m(&self) -> f64 {
        if self.colon.is_some() {
            return 0.0;
        }
        let mut pen: f64 = 0.0;
        for c in self.contacts_with(true) {
            pen = pen.max(c.penetration_m);
        }
        let r = self.rod.params.radius_m;
        for i in 0..self.rod.params.bodies() {
            let pose = self.rod.link_pose(i);
            let l = self.rod.params.body_length_m(i);
            for z in [-0.5 * l, 0.0, 0.5 * l] {
                let p = pose * nalgebra::Point3::new(0.0, 0.0, z);
                let along =
                    (p.coords - self.rod.anchor_frame.translation.vector).dot(&self.entry_dir);
                let behind_entry = along < self.rod.params.length_m - self.initial_insertion_m;
                if behind_entry {
                    continue;
                }
                let (s, d) = self.centreline.project([p.x, p.y, p.z]);
                if s <= 0.0 || s >= self.centreline.length_m() {
                    continue;
                }
                pen = pen.max(d + r - self.centreline.radius_at(s));
            }
        }
        pen.max(0.0)
    }

    /// Current contacts with the phantom's wall and the guide tube (points within the contact
    /// prediction distance that carry a force or overlap), with their normal forces (solver
    /// impulse / dt). [`ScopeBody::truth`] keeps the phantom's only.
    pub fn contacts(&self) -> Vec<Contact> {
        self.contacts_with(false)
    }

    /// Contacts with the walls (only the phantom's when `phantom_only`).
    fn contacts_with(&self, phantom_only: bool) -> Vec<Contact> {
        let mut out = Vec::new();
        let w = &self.rod.world;
        for pair in w.narrow_phase.contact_pairs() {
            let (c1, c2) = (pair.collider1, pair.collider2);
            let (link, link_is_1) = match (self.collider_link.get(&c1), self.collider_link.get(&c2))
            {
                (Some(i), None) if self.wall_colliders.contains_key(&c2) => (*i, true),
                (None, Some(i)) if self.wall_colliders.contains_key(&c1) => (*i, false),
                _ => continue,
            };
            let wall = if link_is_1 { c2 } else { c1 };
            if phantom_only && !self.wall_colliders.get(&wall).copied().unwrap_or(false) {
                continue;
            }
            let PairContacts::Rigid(rc) = &pair.contacts else {
                continue;
            };
            let Some(col) = w.colliders.get(if link_is_1 { c1 } else { c2 }) else {
                continue;
            };
            let pose = col.position();
            for m in rc.solver_manifolds() {
                for pt in &m.points {
                    let f = pt.data.impulse as f64 / self.dt_s;
                    let pen = (-pt.dist as f64).max(0.0);
                    if f <= 0.0 && pen <= 0.0 {
                        continue;
                    }
                    let local = if link_is_1 { pt.local_p1 } else { pt.local_p2 };
                    let wp = if link_is_1 {
                        pose.transform_point(local)
                    } else {
                        // local_p2 is in collider 2's frame, i.e. the link when link_is_1 is false.
                        pose.transform_point(local)
                    };
                    out.push(Contact {
                        link,
                        point_m: [wp.x as f64, wp.y as f64, wp.z as f64],
                        normal_force_n: f,
                        penetration_m: pen,
                    });
                }
            }
        }
        out.sort_by(|a, b| {
            a.link
                .cmp(&b.link)
                .then(a.point_m[0].total_cmp(&b.point_m[0]))
        });
        out
    }
}

/// Viscous damping of the scope's links against the world, in 1/s (the lubricated lumen).
pub const SCOPE_BODY_DAMPING_PER_S: f64 = 2.0;

/// Inertial mass scaling of the scope's links (see [`rod::RodParams::mass_scale`]).
pub const SCOPE_MASS_SCALE: f64 = 1.0;

/// Stretch / shear stiffness EA = GA of the scope, in N (see
/// [`rod::RodParams::stretch_stiffness_n`]).
pub const SCOPE_STRETCH_STIFFNESS_N: f64 = 0.0;

/// Joint formulation of the scope (see [`rod::RodParams::multibody`]).
pub const USE_MULTIBODY: bool = false;

/// Rotational inertia factor of the links (see [`RodParams::inertia_scale`]): 100.
///
/// Why: rapier's soft-constraint solver (PGS sweeps per substep plus an unbiased
/// stabilisation sweep) reaches a static equilibrium that differs from the spring law by a
/// bias that grows with (omega h)^2, omega the highest joint frequency sqrt(k / I) and h the
/// substep. A link's own rotary inertia is tiny (torsion: 1/2 m r^2), so that bias was +9 %
/// on the end-torque twist at 32 substeps. Scaling the links' rotary inertia (not their mass,
/// not any stiffness) lowers omega tenfold: the statics (`validate physics`) then match the
/// analytic answers within 0.1 % at 0.5 ms substeps (dt 2 ms, the former 4 substeps) and within
/// 0.8 % at the default 1 ms (2 substeps of 2 PGS sweeps: end-torque twist +0.20 %, gravity sag
/// +0.78 %). Keeping omega h as at 0.5 ms would take x400 (twist +0.00 %, sag +0.37 %), but
/// that slows the tendon-bent tip (r_g k about 3.8 for the 0.12 m active section) to about half
/// its x100 response, and the adaptive visual servo then oscillates: Task 1 with oracle depth,
/// 30 s (dt 4 ms, 4 substeps), mean image error 13.8 px at x400 against 1.6 px at x100 and
/// 1.4 px with the former 4 substeps of 0.5 ms. The price of x100 is in the dynamics only: the torsional
/// wave slows from about 170 m/s to 17 m/s (about 60 ms over the 1 m scope), and bending
/// acquires a Rayleigh rotary-inertia term with radius of gyration
/// r_g = sqrt(100 (l^2/12 + r^2/4)) = 0.12 m, so a bending mode of wavenumber k is slowed by
/// 1 / sqrt(1 + (r_g k)^2): about 3 % for the first mode of a free 1 m cantilever, about 20 %
/// for that of a free 0.3 m length, more for shorter waves. The insertion is quasi-static
/// (20 mm/s, lumen damping), where this does not show; a dynamic study should lower it.
pub const DEFAULT_INERTIA_SCALE: f64 = 100.0;

impl Motors for ScopeBody {
    type Error = TwinMotorError;

    fn state(&mut self) -> Result<MotorState, Self::Error> {
        Ok(MotorState {
            stamp: Stamp {
                t_ns: self.t_ns,
                seq: self.t_ns / self.dt_ns.max(1),
            },
            position: self.motors.position,
            velocity: self.motors.velocity,
            enabled: [!self.halted; 3],
            faults: [MotorFaults::default(); 3],
        })
    }

    fn command(&mut self, cmd: &MotorCommand) -> Result<(), Self::Error> {
        if !cmd.is_finite() {
            return Err(TwinMotorError(format!(
                "non-finite velocity command {:?}",
                cmd.velocity
            )));
        }
        self.pending_cmd = cmd.velocity;
        self.halted = false;
        Ok(())
    }

    fn halt(&mut self) -> Result<(), Self::Error> {
        self.pending_cmd = [0.0; 3];
        self.halted = true;
        Ok(())
    }
}

/// One contact patch of a link on the compliant wall.
#[derive(Debug, Clone, Copy)]
struct ContactPatch {
    /// The patch's deepest probe: its indentation, normal and place on the wall.
    contact: WallContact,
    /// The sum of its probe points weighted by their depths (world frame, m^2).
    weighted_sum: Vector3<f64>,
    /// The sum of its probes' depths, in metres.
    depth_sum_m: f64,
}

impl ContactPatch {
    /// Where the patch's force acts: the depth-weighted centre of its probes (world frame, m).
    fn centre(&self) -> Vector3<f64> {
        self.weighted_sum / self.depth_sum_m
    }
}

/// Groups a link's probe points (in order along the link) into contact patches: a run of
/// neighbouring probes in contact whose wall normals agree within 60 degrees is one patch; a
/// probe out of contact, or a normal turned further, starts the next.
fn contact_patches(probes: &[(Vector3<f64>, Option<WallContact>)], out: &mut Vec<ContactPatch>) {
    out.clear();
    let mut last_normal: Option<Vector3<f64>> = None;
    for (p, wc) in probes {
        let Some(wc) = wc else {
            last_normal = None;
            continue;
        };
        let n = Vector3::from(wc.normal);
        let joins = last_normal.is_some_and(|m| m.dot(&n) >= 0.5);
        last_normal = Some(n);
        match out.last_mut() {
            Some(patch) if joins => {
                patch.weighted_sum += p * wc.depth_m;
                patch.depth_sum_m += wc.depth_m;
                if wc.depth_m > patch.contact.depth_m {
                    patch.contact = *wc;
                }
            }
            _ => {
                out.push(ContactPatch {
                    contact: *wc,
                    weighted_sum: p * wc.depth_m,
                    depth_sum_m: wc.depth_m,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touching(depth_m: f64, normal: [f64; 3]) -> Option<WallContact> {
        Some(WallContact {
            depth_m,
            normal,
            s_m: 0.0,
            segment: 0,
            bin: 0,
            wall_velocity: [0.0; 3],
        })
    }

    fn along(z: f64) -> Vector3<f64> {
        Vector3::new(0.0, 0.0, z)
    }

    #[test]
    fn a_link_across_a_flexure_has_a_patch_at_each_end() {
        // Both ends pressed into the outer wall of a bend, the middle free: two patches, each
        // with its own depth, so the shallower end is not left to pass through the wall.
        let probes = [
            (along(-0.02), touching(0.003, [1.0, 0.0, 0.0])),
            (along(-0.01), touching(0.001, [1.0, 0.0, 0.0])),
            (along(0.0), None),
            (along(0.01), touching(0.001, [0.0, 1.0, 0.0])),
            (along(0.02), touching(0.003, [0.0, 1.0, 0.0])),
        ];
        let mut out = Vec::new();
        contact_patches(&probes, &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].contact.depth_m, 0.003);
        assert_eq!(out[1].contact.depth_m, 0.003);
        assert_eq!(out[1].contact.normal, [0.0, 1.0, 0.0]);
        // Depth-weighted centres: three quarters of the way to the deeper probe.
        assert!(
            (out[0].centre().z + 0.0175).abs() < 1e-12,
            "{}",
            out[0].centre().z
        );
        assert!(
            (out[1].centre().z - 0.0175).abs() < 1e-12,
            "{}",
            out[1].centre().z
        );
    }

    #[test]
    fn normals_turned_apart_split_a_run_in_contact() {
        // All five probes in contact, the outer wall at one end and the inner wall (opposite
        // normal) at the other: two patches; agreeing normals: one.
        let n_out = [1.0, 0.0, 0.0];
        let n_in = [-1.0, 0.0, 0.0];
        let mut probes: Vec<_> = (0..5)
            .map(|k| (along(0.01 * (k as f64 - 2.0)), touching(0.001, n_out)))
            .collect();
        let mut out = Vec::new();
        contact_patches(&probes, &mut out);
        assert_eq!(out.len(), 1);
        assert!(out[0].centre().norm() < 1e-12);
        probes[3].1 = touching(0.002, n_in);
        probes[4].1 = touching(0.004, n_in);
        contact_patches(&probes, &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].contact.depth_m, 0.004);
        assert_eq!(out[1].contact.normal, n_in);
        contact_patches(&[(along(0.0), None)], &mut out);
        assert!(out.is_empty());
    }
}
