//! # endotwin-sim: the digital twin
//!
//! * [`config`]: the scenario sections the twin reads.
//! * [`phantom`]: phantom meshes and centrelines.
//! * [`truth`]: ground truth (sim-only; never seen by the controller).
//! * [`rng`]: the scenario's seeded generator and its named streams.
//! * [`fibre`]: the multi-core FBG fibre (wavelengths from the rod's strain) and its validation.
//!
//! The twin implements the `endotwin-hal` device traits, so the runner binds it to the
//! controller exactly as it binds the robot's drivers.

#![warn(missing_docs)]

pub mod config;
pub mod fibre;
pub mod phantom;
pub mod rng;
pub mod truth;
pub mod render;
pub mod dataset;
