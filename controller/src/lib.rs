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
//! * [`shading_depth`]: depth from the tip light's inverse-square falloff (classical, robot-ready).
//! * [`vden`]: the VDEN network through ONNX Runtime (preprocessing, model card, inference).
//! * [`roi`]: the region of interest Omega, the largest 8-connected component of the deepest
//!   5 % of pixels, its centre of mass p and the continuous image feature y (section II.A).
//! * [`rbf`]: the Gaussian RBF basis theta(q) of the adaptive networks.
//! * [`adaptive`]: the image-Jacobian networks (eqs. visJnn, esti_visFlowE, adaptive) and the
//!   velocity law with the guarded pseudo-inverse.
//! * [`shape_predict`]: shape Jacobian networks, follow-the-leader and Kalman prediction, and
//!   the energy prediction (eqs. fbgCons1-3).
//! * [`mpc`]: the visual and combined MPC (eq. visOpti, section III.C) on clarabel.
//! * [`laws`]: the non-MPC laws (`blind`, `centroid`, the velocity law on three axes).
//! * [`navigator`]: the [`Navigator`] that runs one control step per [`endotwin_hal::SensorFrame`].
//! * [`params`]: the controller's parameters with the paper's defaults.
//! * [`shape`]: the shape estimate (from the FBG fibre) and elastic energy.
//! * [`fbg`]: FBG proprioception: wavelengths to curvature, torsion, 3-D shape and energy.
//! * [`reduction`]: loop reduction (beyond the paper, opt-in): withdraw the shaft when the
//!   FBG follow-the-leader detector sees it loop, with the image servo keeping the lumen.
//! * [`held_tip`]: the held-tip guard (beyond the paper, opt-in): no deeper deflection while
//!   the FBG shows the bending section held straight by the wall.
//! * [`supervisor`]: the safety supervisor between the devices and the navigator: input
//!   screening (non-finite values, dropped, frozen, black or saturated frames, FBG bursts,
//!   encoder glitches) and the defined response to each fault and limit.

#![warn(missing_docs)]

pub mod adaptive;
pub mod depth;
pub mod fbg;
pub mod held_tip;
pub mod laws;
pub mod loops;
pub mod mpc;
pub mod navigator;
pub mod params;
pub mod rbf;
pub mod reduction;
pub mod roi;
pub mod shading_depth;
pub mod shape;
pub mod shape_predict;
pub mod supervisor;
pub mod vden;

pub use adaptive::AdaptLaw;
pub use depth::{DepthError, DepthEstimator, DepthMap, GivenDepth};
pub use navigator::{
    FeatureObservation, Law, Navigator, NavigatorError, NavigatorState, ShapeSensor, Step,
    Telemetry,
};
pub use params::{
    ControlMethod, ExploreStop, InsertionMode, InsertionPolicy, Method, NavigatorParams,
};
pub use reduction::{LoopReduction, ReductionParams, ReductionPhase, ReductionTelemetry};
pub use roi::{Roi, RoiParams, RoiTracker};
pub use supervisor::{
    Detection, Mode, SafetyLimits, Supervisor, SupervisorParams, SupervisorReport,
};
