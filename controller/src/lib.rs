//! # endotwin-controller: the navigation controller
//!
//! The same crate runs in the twin and on the physical robot: it sees only the hardware
//! contracts of `endotwin-hal` ([`endotwin_hal::SensorFrame`] in, [`endotwin_hal::MotorCommand`] out)
//! and depends on no simulator or viewer.
//!
//! The algorithm is Lu, Wei et al., "Autonomous Intelligent Navigation for Flexible Endoscopy
//! Using Monocular Depth Guidance and 3-D Shape Planning" (the paper; equation labels below
//! are the paper's):
//!
//! * [`depth`]: a depth map from the endoscope image (VDEN through ONNX Runtime, or an oracle).
//! * [`roi`]: the region of interest Omega, the largest 8-connected component of the deepest
//!   5 % of pixels, its centre of mass p and the continuous image feature y (section II.A).
//! * [`navigator`]: the [`Navigator`] that runs one control step per [`endotwin_hal::SensorFrame`].
//! * [`params`]: the controller's parameters with the paper's defaults.
//! * [`shape`]: the shape estimate (from the FBG fibre) and elastic energy.
//! * [`fbg`]: FBG proprioception: wavelengths to curvature, torsion, 3-D shape and energy.

#![warn(missing_docs)]

pub mod depth;
pub mod fbg;
pub mod navigator;
pub mod params;
pub mod roi;
pub mod shape;

pub use depth::{DepthError, DepthEstimator, DepthMap};
pub use navigator::{Navigator, NavigatorError, NavigatorState, Step, Telemetry};
pub use params::{InsertionPolicy, Method, NavigatorParams};
pub use roi::{Roi, RoiParams, RoiTracker};
