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
//! * [`faults`]: fault injection (`[faults]`) as a wrapper around any plant.
//! * [`safety`]: the supervisor's scenario settings and `endotwin faults` (the fault table).
//! * [`fault_table`]: `endotwin faults`, each fault class in a shortened Task 3 run.
//! * [`guard`]: outputs flushed on every ending (success, failure, error, panic, Ctrl-C).


#![warn(missing_docs)]

pub mod bench;
pub mod fault_table;
pub mod faults;
pub mod guard;
pub mod metrics;
pub mod runner;
pub mod safety;
pub mod scenario;
pub mod twin_run;
pub mod validate_fbg;
