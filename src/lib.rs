//! # endotwin: the digital twin of a robotic flexible endoscope
//!
//! The root package binds the twin (`endotwin-sim`) or the robot's drivers to the controller
//! (`endotwin-controller`) through the hardware contracts (`endotwin-hal`):
//!
//! * [`scenario`]: typed, validated scenario files.
//! * [`runner`]: the deterministic fixed-step loop over any [`runner::Plant`].
//! * [`twin_run`]: one navigation run in the twin (`endotwin run`): trace and metrics.
//! * [`metrics`]: `metrics.json`.
//! * [`validate_fbg`]: the FBG reconstruction against the twin's truth.
//! * [`bench`]: speed measurements.
//! * [`loop_profile`]: where the closed loop's wall time goes (`endotwin bench loop`).
//! * [`depth_eval`]: VDEN against the renderer's truth on held-out views (`endotwin depth-eval`).


#![warn(missing_docs)]

pub mod bench;
pub mod depth_eval;
pub mod loop_profile;
pub mod metrics;
pub mod runner;
pub mod scenario;
pub mod twin_run;
pub mod validate_fbg;
