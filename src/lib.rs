//! # endotwin: the digital twin of a robotic flexible endoscope
//!
//! The root package binds the twin (`endotwin-sim`) or the robot's drivers to the controller
//! (`endotwin-controller`) through the hardware contracts (`endotwin-hal`):
//!
//! * [`scenario`]: typed, validated scenario files; [`field_docs`]: the one-line doc of every
//!   scenario field (`endotwin scenario defaults`).
//! * [`runner`]: the deterministic fixed-step loop over any [`runner::Plant`].
//! * [`twin_run`]: one navigation run in the twin (`endotwin run`): trace and metrics.
//! * [`metrics`]: the run's `metrics.json`.
//! * [`phantom_check`]: `endotwin phantom check`, a lumen mesh as the importer sees it.
//! * [`validate_fbg`]: the FBG reconstruction against the twin's truth.
//! * [`bench`]: speed measurements.
//! * [`emulate`]: the twin behind the devices' real protocols (`endotwin emulate`).
//! * [`env`]: a steppable twin (reset / step) for the Python package's Gymnasium environment.
//! * [`robot`], [`robot_config`]: the physical robot's session (`endotwin robot`).
//! * [`record`]: rerun recordings (`--rrd`) and [`record_twin`], the twin's side of them.
//! * [`experiment`]: the paper's Table I over seeded, randomised trials; [`plots`]: its Fig. 7;
//!   [`anatomy_scenario`]: the scenario of one randomised anatomy.
//! * [`loop_profile`]: where the closed loop's wall time goes (`endotwin bench loop`).
//! * [`depth_eval`]: VDEN against the renderer's truth on held-out views (`endotwin depth-eval`).
//! * [`faults`]: fault injection (`[faults]`) as a wrapper around any plant.
//! * [`safety`]: the supervisor's scenario settings and `endotwin faults` (the fault table).
//! * [`fault_table`]: `endotwin faults`, each fault class in a shortened Task 3 run.
//! * [`guard`]: outputs flushed on every ending (success, failure, error, panic, Ctrl-C).

#![warn(missing_docs)]

// First: its `doc_of!` documents the config structs of the modules below.
#[macro_use]
pub mod field_docs;

pub mod anatomy_scenario;
pub mod bench;
pub mod blind;
pub mod data;
pub mod depth_eval;
pub mod emulate;
pub mod env;
pub mod experiment;
pub mod fault_table;
pub mod faults;
pub mod guard;
pub mod hardware;
pub mod loop_profile;
pub mod metrics;
pub mod phantom_check;
pub mod plots;
pub mod record;
pub mod record_twin;
pub mod robot;
pub mod robot_config;
pub mod runner;
pub mod safety;
pub mod scenario;
pub mod series;
pub mod stats;
pub mod trace;
pub mod twin_run;
pub mod validate_fbg;
