//! Ground truth of the twin. Sim-only: these types never reach the controller.
//!
//! (Interface types; filled by the rod model under issue 3.)

use nalgebra::Isometry3;

/// The rod's strain at one node (a joint between two links).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RodStrain {
    /// Arc length of the node from the proximal end of the sensed length, in metres.
    pub s_m: f64,
    /// Bending curvature vector about the material directors (d1, d2), in 1/m.
    pub kappa: [f64; 2],
    /// Torsion (twist rate about the tangent d3), in rad/m.
    pub tau: f64,
    /// Axial strain (dimensionless).
    pub axial: f64,
}

/// One contact between a link and the phantom wall.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Contact {
    /// Index of the link.
    pub link: usize,
    /// Contact point, world frame, in metres.
    pub point_m: [f64; 3],
    /// Normal force magnitude, in newtons.
    pub normal_force_n: f64,
    /// Penetration depth (positive = overlapping), in metres. A compliant wall yields to the
    /// scope instead of being penetrated: 0 there (its indentation is in
    /// [`ScopeTruth::tissue`]).
    pub penetration_m: f64,
}

/// Everything the twin knows about the endoscope at one instant.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ScopeTruth {
    /// Simulated time, in nanoseconds.
    pub t_ns: u64,
    /// Pose (world from link) of each link, proximal first. Link frames: z along the rod's
    /// tangent (towards the tip), x and y the material directors d1, d2.
    pub links: Vec<Isometry3<f64>>,
    /// World-from-camera pose of the tip camera (OpenCV frame: z forward, x right, y down).
    pub camera: Isometry3<f64>,
    /// Pose of the fibre's proximal end (s = 0): the known base frame of the reconstruction.
    pub base: Isometry3<f64>,
    /// Strain at each joint, proximal first.
    pub strain: Vec<RodStrain>,
    /// Rod centreline positions (world frame) at each joint, proximal first.
    pub joint_points_m: Vec<[f64; 3]>,
    /// Bending elastic energy E_b = sum 1/2 EI |kappa|^2 ds, in J.
    pub bending_energy_j: f64,
    /// Torsion elastic energy E_t = sum 1/2 GJ tau^2 ds, in J.
    pub torsion_energy_j: f64,
    /// Current contacts with the phantom's wall (not the guide tube behind the entry: it is
    /// the robot's hardware, not tissue). The contact-force metrics and the safety limit use
    /// these.
    pub contacts: Vec<Contact>,
    /// Largest current penetration into the wall, in metres.
    pub max_penetration_m: f64,
    /// True insertion of the shaft past the entry, in metres.
    pub insertion_m: f64,
    /// Arc length along the phantom's centreline reached by the tip, in metres.
    pub progress_m: f64,
    /// Motor positions [q1 rad, q2 rad, q3 m] as the encoders read them.
    pub q: [f64; 3],
    /// The colon's deformed state (compliant phantoms only, see [`crate::tissue`]).
    pub tissue: Option<crate::tissue::TissueTruth>,
}

impl ScopeTruth {
    /// The largest normal force of the wall contacts, N (0 without contact).
    pub fn max_contact_force_n(&self) -> f64 {
        self.contacts
            .iter()
            .map(|c| c.normal_force_n)
            .fold(0.0, f64::max)
    }

    /// How far behind the tip the strongest wall contact lies, measured along the scope from
    /// the camera back to the origin of the contact's link, m (`None` without contact). Tells a
    /// tip pressed on the wall (about 0) from a shaft pressed into a bend further back.
    pub fn strongest_contact_behind_tip_m(&self) -> Option<f64> {
        let c = self
            .contacts
            .iter()
            .max_by(|a, b| a.normal_force_n.total_cmp(&b.normal_force_n))?;
        let origins: Vec<_> = self.links.iter().map(|l| l.translation.vector).collect();
        let last = origins.len().checked_sub(1)?;
        let along: f64 = (c.link.min(last)..last)
            .map(|k| (origins[k + 1] - origins[k]).norm())
            .sum();
        Some(along + (self.camera.translation.vector - origins[last]).norm())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Isometry3;

    #[test]
    fn the_strongest_contact_is_located_along_the_scope_behind_the_tip() {
        // Four 40 mm links on +z, the camera 30 mm past the last link's origin.
        let links: Vec<_> = (0..4)
            .map(|k| Isometry3::translation(0.0, 0.0, 0.04 * k as f64))
            .collect();
        let mut t = ScopeTruth {
            links,
            camera: Isometry3::translation(0.0, 0.0, 0.15),
            ..ScopeTruth::default()
        };
        assert_eq!(t.strongest_contact_behind_tip_m(), None);
        let c = |link, f| Contact {
            link,
            point_m: [0.0, 0.01, 0.04 * link as f64],
            normal_force_n: f,
            penetration_m: 0.0,
        };
        t.contacts = vec![c(3, 1.0), c(1, 2.5), c(0, 0.5)];
        // Link 1's origin is two links (80 mm) and the camera's 30 mm behind the tip.
        let d = t.strongest_contact_behind_tip_m().unwrap();
        assert!((d - 0.11).abs() < 1e-12, "{d}");
        t.contacts = vec![c(3, 4.0)];
        let d = t.strongest_contact_behind_tip_m().unwrap();
        assert!((d - 0.03).abs() < 1e-12, "{d}");
    }
}
