//! # endotwin-sim: the digital twin
//!
//! * [`config`]: the scenario sections the twin reads.
//! * [`phantom`]: phantom meshes and centrelines; [`progress`]: arc-length progress of the tip.
//! * [`mesh_io`]: OBJ / STL import, OBJ export, centreline CSV, mesh checks and repairs.
//! * [`body`]: the endoscope's body: Cosserat chain of rapier links, tendons, wheels, motors.
//! * [`validate_physics`]: the physics validation suite and benchmark.
//! * [`truth`]: ground truth (sim-only; never seen by the controller).
//! * [`rng`]: the scenario's seeded generator and its named streams.
//! * [`render`]: the headless wgpu fisheye camera with true depth; [`dataset`]: flythrough export.
//! * [`twin`]: the assembled twin behind the hal device traits.
//! * [`fibre`]: the multi-core FBG fibre (wavelengths from the rod's strain) and its validation.
//!
//! The twin implements the `endotwin-hal` device traits, so the runner binds it to the
//! controller exactly as it binds the robot's drivers.

#![warn(missing_docs)]

pub mod anatomy;
pub mod body;
pub mod config;
pub mod dataset;
pub mod fibre;
pub mod geometry;
pub mod mesh_io;
pub mod phantom;
pub mod progress;
pub mod render;
pub mod rng;
pub mod tissue;
pub mod truth;
pub mod twin;
pub mod validate_physics;
pub mod validate_tissue;
