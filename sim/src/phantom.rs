//! Phantoms: the lumen the endoscope navigates, as a triangle mesh with inward normals plus
//! its centreline.
//!
//! (Interface types. The generators, the built-in phantoms of Tasks 1-3 and mesh import are
//! built under issue 3.)

use crate::config::Material;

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
}
