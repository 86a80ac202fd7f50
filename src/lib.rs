//! # endotwin: the digital twin of a robotic flexible endoscope
//!
//! The root package binds the twin (`endotwin-sim`) or the robot's drivers to the controller
//! (`endotwin-controller`) through the hardware contracts (`endotwin-hal`):
//!
//! * [`scenario`]: typed, validated scenario files.
//! * [`runner`]: the deterministic fixed-step loop over any [`runner::Plant`].


#![warn(missing_docs)]

pub mod runner;
pub mod scenario;
