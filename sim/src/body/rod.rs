//! The discrete Cosserat rod: a chain of rigid capsule links in rapier joined by impulse
//! joints whose angular motors are the rod's bending and torsion springs.
//!
//! Discretisation (N links of length l over the rod length L):
//! * Joint j (1..N-1) sits at s_j = j l between links j-1 and j. Its Voronoi length is l, so
//!   its bending stiffness is k_b = EI / l and its torsional stiffness k_t = GJ / l; where EI
//!   changes across the joint (shaft to active section) the two half-links act in series:
//!   k = 1 / ((l/2)/EI_1 + (l/2)/EI_2).
//! * The base joint at s = 0 (between the clamp or the wheel carriage and link 0) has Voronoi
//!   length l/2, so k = 2 EI / l. With this the chain's tip deflection under a tip load is the
//!   trapezoidal quadrature of the beam's compliance (relative error 1 / (2 N^2)).
//! * The joint springs are rapier "force-based" motors (an implicit spring-damper solved with
//!   the constraints), so the stiff rod is stable at the physics step; damping is a fraction
//!   of one joint's critical damping, c = 2 zeta sqrt(k I).
//! * Rest angles of the joints are settable (the tendons use them to impose curvature).
//!
//! Why impulse joints and not rapier multibodies: the reduced-coordinate multibody solve is
//! dense in the link count (measured in this project at about 50 ms a step for 100 links),
//! the impulse chain is linear in it; see `validate_physics::bench_physics` for the figures.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;

/// Interaction group of the rod's links.
pub const ROD_GROUP: Group = Group::GROUP_1;
/// Interaction group of walls (phantom, guide tube).
pub const WALL_GROUP: Group = Group::GROUP_2;

/// How the proximal end (s = 0) is held.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BaseMode {
    /// Clamped: position and orientation fixed (validation cantilevers).
    Clamped,
    /// Held on the entry axis by the insertion drive: free to slide along the axis, driven by
    /// a Coulomb-limited velocity motor (the friction wheels); rotations sprung to the axis.
    Wheels {
        /// Coulomb limit of the axial drive force mu N, in newtons.
        max_force_n: f64,
    },
}

/// Parameters of a discrete rod.
#[derive(Debug, Clone, PartialEq)]
pub struct RodParams {
    /// Total length L, in metres.
    pub length_m: f64,
    /// Number of links N.
    pub links: usize,
    /// Outer radius, in metres.
    pub radius_m: f64,
    /// Bending stiffness EI of each link, in N m^2 (length N).
    pub ei_nm2: Vec<f64>,
    /// Torsional stiffness GJ, in N m^2.
    pub gj_nm2: f64,
    /// Mass per unit length, in kg/m.
    pub linear_density_kg_per_m: f64,
    /// Damping ratio of the joint springs.
    pub damping_ratio: f64,
    /// Extra rotational inertia factor of the links (>= 1). Statics do not depend on inertia;
    /// a factor above 1 only slows the (already negligible) rotary dynamics of the links and
    /// improves the conditioning of the solver.
    pub inertia_scale: f64,
    /// Friction coefficient of the links' surface.
    pub friction: f64,
    /// Viscous damping of every link against the world (rapier linear and angular damping),
    /// in 1/s. Statics do not depend on it; the validation uses it to settle the floppy rod
    /// (first cantilever mode of the 1 m scope: about 0.5 Hz) quickly.
    pub body_damping_per_s: f64,
    /// Joint formulation: rapier multibody (reduced coordinates, exact joints) when true,
    /// impulse joints (maximal coordinates) otherwise.
    pub multibody: bool,
    /// Inertial mass scaling S >= 1: links carry S times their mass and inertia, and gravity
    /// acts on them with scale 1/S, so weights (and every static result) are unchanged while
    /// the impulse solver is better conditioned (the quasi-static insertion is slow enough
    /// that the slower rigid-body dynamics do not matter).
    pub mass_scale: f64,
}

impl RodParams {
    /// Link length l, in metres.
    pub fn link_length_m(&self) -> f64 {
        self.length_m / self.links as f64
    }
    /// Mass of one link, in kg.
    pub fn link_mass_kg(&self) -> f64 {
        self.linear_density_kg_per_m * self.link_length_m()
    }
    /// Principal inertia of a link (x, y transverse; z axial), in kg m^2.
    pub fn link_inertia(&self) -> [f64; 3] {
        let m = self.link_mass_kg();
        let l = self.link_length_m();
        let r = self.radius_m;
        let it = m * (l * l / 12.0 + r * r / 4.0) * self.inertia_scale;
        let ia = 0.5 * m * r * r * self.inertia_scale;
        [it, it, ia]
    }
    /// Bending stiffness of joint j (0 = base joint), N m / rad.
    pub fn k_bend(&self, j: usize) -> f64 {
        let l = self.link_length_m();
        if j == 0 {
            2.0 * self.ei_nm2[0] / l
        } else {
            1.0 / (0.5 * l / self.ei_nm2[j - 1] + 0.5 * l / self.ei_nm2[j])
        }
    }
    /// Torsional stiffness of joint j (0 = base joint), N m / rad.
    pub fn k_twist(&self, j: usize) -> f64 {
        let l = self.link_length_m();
        if j == 0 {
            2.0 * self.gj_nm2 / l
        } else {
            self.gj_nm2 / l
        }
    }
    /// Voronoi length of joint j (l/2 at the base, l elsewhere), in metres.
    pub fn voronoi_m(&self, j: usize) -> f64 {
        if j == 0 {
            0.5 * self.link_length_m()
        } else {
            self.link_length_m()
        }
    }
}

/// f64 nalgebra isometry -> rapier pose (f32).
pub fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}

/// rapier pose (f32) -> f64 nalgebra isometry.
pub fn from_pose(p: &Pose) -> Isometry3<f64> {
    let t = p.translation;
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::from_quaternion(Quaternion::new(r.w as f64, r.x as f64, r.y as f64, r.z as f64)),
    )
}

/// f64 vector -> rapier vector.
pub fn to_vec(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

/// A joint of either formulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointHandle {
    /// An impulse joint.
    Impulse(ImpulseJointHandle),
    /// A multibody joint.
    Multibody(MultibodyJointHandle),
}

/// The rod in its rapier world.
pub struct Rod {
    /// The parameters it was built from.
    pub params: RodParams,
    /// The rapier world (bodies, colliders, joints, pipelines).
    pub world: PhysicsWorld,
    /// Link bodies, proximal first.
    pub links: Vec<RigidBodyHandle>,
    /// Link colliders, proximal first.
    pub colliders: Vec<ColliderHandle>,
    /// Joints, base joint first (joint j couples link j-1 and j; joint 0 the anchor and link 0).
    pub joints: Vec<JointHandle>,
    /// The fixed anchor body (clamp / entry).
    pub anchor: RigidBodyHandle,
    /// World pose of the anchor frame at s = 0 (z along the rod's initial direction).
    pub anchor_frame: Isometry3<f64>,
    /// Rest angles [about d1, about d2, twist] of every joint, in rad.
    pub rest: Vec<[f64; 3]>,
    base: BaseMode,
}

impl Rod {
    /// Builds a straight rod with its proximal end at `anchor_frame` (the rod runs along the
    /// frame's +z), every link along it; `dt_s` and `iterations` set the integration.
    pub fn new(params: RodParams, anchor_frame: Isometry3<f64>, base: BaseMode, gravity: [f64; 3], dt_s: f64, iterations: usize) -> Rod {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(gravity[0] as f32, gravity[1] as f32, gravity[2] as f32);
        let ip = &mut world.integration_parameters;
        ip.dt = dt_s as f32;
        ip.num_solver_iterations = iterations.max(1);
        // Scale lengths to the scope (centimetres): allowed contact error 0.1 mm instead of 1 mm.
        ip.length_unit = 0.1;
        ip.normalized_prediction_distance = 0.01; // 1 mm
        ip.contact_clustering = false;
        let anchor = world.bodies.insert(RigidBodyBuilder::fixed().pose(to_pose(&anchor_frame)));
        let n = params.links;
        let l = params.link_length_m();
        let ms = params.mass_scale.max(1.0);
        let m = params.link_mass_kg() * ms;
        let inertia = params.link_inertia().map(|v| v * ms);
        let mut links = Vec::with_capacity(n);
        let mut colliders = Vec::with_capacity(n);
        for i in 0..n {
            let centre = anchor_frame * Translation3::new(0.0, 0.0, (i as f64 + 0.5) * l);
            let mp = MassProperties::new(
                Vector::ZERO,
                m as f32,
                Vector::new(inertia[0] as f32, inertia[1] as f32, inertia[2] as f32),
            );
            let rb = RigidBodyBuilder::dynamic().pose(to_pose(&centre)).additional_mass_properties(mp)
                .gravity_scale((1.0 / ms) as f32)
                .linear_damping(params.body_damping_per_s as f32)
                .angular_damping(params.body_damping_per_s as f32)
                .can_sleep(false);
            let h = world.bodies.insert(rb);
            let col = ColliderBuilder::capsule_z((0.5 * l) as f32, params.radius_m as f32)
                .density(0.0)
                .friction(params.friction as f32)
                .friction_combine_rule(CoefficientCombineRule::Min)
                .collision_groups(InteractionGroups::new(ROD_GROUP, WALL_GROUP, InteractionTestMode::And));
            let ch = world.colliders.insert_with_parent(col, h, &mut world.bodies);
            links.push(h);
            colliders.push(ch);
        }
        let rest = vec![[0.0; 3]; n];
        let mut rod = Rod { params, world, links, colliders, joints: Vec::new(), anchor, anchor_frame, rest, base };
        for j in 0..n {
            let joint = rod.joint_data(j);
            let (b1, b2) = if j == 0 { (rod.anchor, rod.links[0]) } else { (rod.links[j - 1], rod.links[j]) };
            let h = if rod.params.multibody {
                match rod.world.multibody_joints.insert(b1, b2, joint, true) {
                    Some(h) => JointHandle::Multibody(h),
                    None => JointHandle::Impulse(rod.world.impulse_joints.insert(b1, b2, joint, true)),
                }
            } else {
                JointHandle::Impulse(rod.world.impulse_joints.insert(b1, b2, joint, true))
            };
            rod.joints.push(h);
        }
        rod
    }

    fn joint_data(&self, j: usize) -> GenericJoint {
        let l = self.params.link_length_m() as f32;
        let (kb, kt) = (self.params.k_bend(j), self.params.k_twist(j));
        let inertia = self.params.link_inertia().map(|v| v * self.params.mass_scale.max(1.0));
        let zeta = self.params.damping_ratio;
        let cb = 2.0 * zeta * (kb * inertia[0]).sqrt();
        let ct = 2.0 * zeta * (kt * inertia[2]).sqrt();
        let (locked, frame1) = match (j, self.base) {
            (0, BaseMode::Clamped) => (JointAxesMask::LIN_AXES, Pose::IDENTITY),
            (0, BaseMode::Wheels { .. }) => (JointAxesMask::LIN_X | JointAxesMask::LIN_Y, Pose::IDENTITY),
            _ => (JointAxesMask::LIN_AXES, Pose::from_translation(Vector::new(0.0, 0.0, 0.5 * l))),
        };
        let frame2 = Pose::from_translation(Vector::new(0.0, 0.0, -0.5 * l));
        let mut b = GenericJointBuilder::new(locked).local_frame1(frame1).local_frame2(frame2).contacts_enabled(false);
        let r = self.rest[j];
        for (axis, k, c, target) in [
            (JointAxis::AngX, kb, cb, r[0]),
            (JointAxis::AngY, kb, cb, r[1]),
            (JointAxis::AngZ, kt, ct, r[2]),
        ] {
            b = b.motor_model(axis, MotorModel::ForceBased).set_motor(axis, target as f32, 0.0, k as f32, c as f32);
        }
        if let (0, BaseMode::Wheels { max_force_n }) = (j, self.base) {
            b = b
                .motor_model(JointAxis::LinZ, MotorModel::ForceBased)
                .motor_velocity(JointAxis::LinZ, 0.0, 1.0e4)
                .motor_max_force(JointAxis::LinZ, max_force_n as f32);
        }
        b.build()
    }

    /// Sets the rest angles of joint j ([about d1, about d2, twist], rad).
    pub fn set_rest(&mut self, j: usize, rest: [f64; 3]) {
        if self.rest[j] == rest {
            return;
        }
        self.rest[j] = rest;
        let (kb, kt) = (self.params.k_bend(j), self.params.k_twist(j));
        let inertia = self.params.link_inertia().map(|v| v * self.params.mass_scale.max(1.0));
        let zeta = self.params.damping_ratio;
        let cb = (2.0 * zeta * (kb * inertia[0]).sqrt()) as f32;
        let ct = (2.0 * zeta * (kt * inertia[2]).sqrt()) as f32;
        if let Some(data) = self.joint_data_mut(j) {
            data.set_motor(JointAxis::AngX, rest[0] as f32, 0.0, kb as f32, cb);
            data.set_motor(JointAxis::AngY, rest[1] as f32, 0.0, kb as f32, cb);
            data.set_motor(JointAxis::AngZ, rest[2] as f32, 0.0, kt as f32, ct);
        }
    }

    /// Sets the target axial speed of the wheel drive, in m/s (only with [`BaseMode::Wheels`]).
    pub fn set_drive_speed(&mut self, v_m_s: f64) {
        if let Some(data) = self.joint_data_mut(0) {
            data.set_motor_velocity(JointAxis::LinZ, v_m_s as f32, 1.0e4);
        }
    }

    /// The joint data of joint j, for modification.
    fn joint_data_mut(&mut self, j: usize) -> Option<&mut GenericJoint> {
        match self.joints[j] {
            JointHandle::Impulse(h) => self.world.impulse_joints.get_mut(h, true).map(|jt| &mut jt.data),
            JointHandle::Multibody(h) => {
                let (mb, id) = self.world.multibody_joints.get_mut(h)?;
                mb.link_mut(id).map(|l| &mut l.joint.data)
            }
        }
    }

    /// Pose of link i (world from link; z along the rod).
    pub fn link_pose(&self, i: usize) -> Isometry3<f64> {
        self.world.bodies.get(self.links[i]).map(|b| from_pose(b.position())).unwrap_or_else(Isometry3::identity)
    }

    /// All link poses, proximal first.
    pub fn link_poses(&self) -> Vec<Isometry3<f64>> {
        (0..self.params.links).map(|i| self.link_pose(i)).collect()
    }

    /// Pose of the rod's proximal end (s = 0): link 0 moved back by l/2.
    pub fn base_pose(&self) -> Isometry3<f64> {
        self.link_pose(0) * Translation3::new(0.0, 0.0, -0.5 * self.params.link_length_m())
    }

    /// Pose of the distal tip (s = L): the last link moved forward by l/2.
    pub fn tip_pose(&self) -> Isometry3<f64> {
        self.link_pose(self.params.links - 1) * Translation3::new(0.0, 0.0, 0.5 * self.params.link_length_m())
    }

    /// Relative rotation vector of joint j ([about d1, about d2, about d3] of the proximal
    /// frame), in rad. Joint 0 is measured against the anchor frame.
    pub fn joint_rotation(&self, j: usize) -> Vector3<f64> {
        let r1 = if j == 0 { self.anchor_frame.rotation } else { self.link_pose(j - 1).rotation };
        let r2 = self.link_pose(j).rotation;
        (r1.inverse() * r2).scaled_axis()
    }

    /// Elastic energies (bending, torsion) in J, over all joints (base included), measured
    /// from the straight, untwisted rod: E_b = sum 1/2 EI |kappa|^2 ds with kappa = theta /
    /// ds, i.e. sum 1/2 k_b |theta|^2; E_t likewise with GJ and the twist.
    pub fn energies(&self, include_base: bool) -> (f64, f64) {
        let mut eb = 0.0;
        let mut et = 0.0;
        for j in (if include_base { 0 } else { 1 })..self.params.links {
            let w = self.joint_rotation(j);
            eb += 0.5 * self.params.k_bend(j) * (w.x * w.x + w.y * w.y);
            et += 0.5 * self.params.k_twist(j) * w.z * w.z;
        }
        (eb, et)
    }

    /// Advances one step.
    pub fn step(&mut self) {
        self.world.step();
    }

    /// Whether every link pose is finite.
    pub fn is_finite(&self) -> bool {
        self.link_poses().iter().all(|p| p.translation.vector.iter().all(|v| v.is_finite()) && p.rotation.coords.iter().all(|v| v.is_finite()))
    }

    /// Applies a world-frame force (N) at the tip of the last link for the next step (as a
    /// force at the link's centre plus the moment (p - c) x f; rapier's `add_force_at_point`
    /// is not used, see the notes of `validate_physics`).
    pub fn add_tip_force(&mut self, f: Vector3<f64>) {
        let last = self.params.links - 1;
        let c = self.link_pose(last).translation.vector;
        let tip = self.tip_pose().translation.vector;
        let torque = (tip - c).cross(&f);
        if let Some(b) = self.world.bodies.get_mut(self.links[last]) {
            b.reset_forces(false);
            b.reset_torques(false);
            b.add_force(to_vec(&f), true);
            b.add_torque(to_vec(&torque), true);
        }
    }

    /// Applies a constant torque (N m, world frame) to the last link (persistent until reset).
    pub fn add_tip_torque(&mut self, t: Vector3<f64>) {
        if let Some(b) = self.world.bodies.get_mut(*self.links.last().unwrap_or(&self.anchor)) {
            b.reset_torques(false);
            b.add_torque(to_vec(&t), true);
        }
    }

    /// Largest link speed, in m/s (a settling measure).
    pub fn max_speed(&self) -> f64 {
        self.links
            .iter()
            .filter_map(|h| self.world.bodies.get(*h))
            .map(|b| {
                let v = b.linvel();
                ((v.x * v.x + v.y * v.y + v.z * v.z) as f64).sqrt()
            })
            .fold(0.0, f64::max)
    }
}
