//! # endotwin-hal: the hardware contracts
//!
//! Typed data that crosses the boundary between a plant (the digital twin in `endotwin-sim`,
//! or the physical robot through drivers) and the controller (`endotwin-controller`).
//!
//! * [`Stamp`]: monotonic integer-nanosecond time plus a sequence number.
//! * [`CameraFrame`] with [`CameraIntrinsics`] and a [`LensModel`].
//! * [`FbgSample`] with the fibre's [`FbgCalibration`].
//! * [`MotorState`], [`MotorCommand`] and [`MotorLimits`] for q = [q1, q2, q3].
//! * The device traits [`Camera`], [`FbgInterrogator`], [`Motors`], each with its own error type
//!   whose [`DeviceError::kind`] is a `#[non_exhaustive]` [`ErrorKind`] (embedded-hal style).
//! * [`SensorFrame`]: everything one controller step sees.
//! * [`drivers`]: protocol drivers for the physical robot: the Luna / Micron Optics Hyperion
//!   FBG interrogator (TCP), ROBOTIS Dynamixel Protocol 2.0 motors (serial), and an
//!   MJPEG-over-HTTP camera, and V4L2 capture (YUYV, MJPEG) behind the `v4l2` feature.
//! * [`emulator`]: protocol-faithful device servers (Hyperion TCP server, Dynamixel servo
//!   bus device, MJPEG HTTP server), generic over backend traits so the twin can drive them.
//!
//! There is no ground truth in this crate, and no simulator or viewer dependency: the same
//! types are produced by the twin and by the robot's drivers.
//!
//! Units are SI everywhere (m, rad, s, N, J), except where a field's name says otherwise
//! (`wavelength_nm`, `t_ns`).

#![warn(missing_docs)]

pub mod camera;
pub mod device;
pub mod drivers;
pub mod emulator;
pub mod fbg;
pub mod frame;
pub mod motors;
pub mod time;

pub use camera::{CameraFrame, CameraIntrinsics, LensModel};
pub use device::{Camera, DeviceError, ErrorKind, FbgInterrogator, Motors};
pub use fbg::{CoreSpec, FbgCalibration, FbgSample, FbgSampleError};
pub use frame::SensorFrame;
pub use motors::{Axis, MotorCommand, MotorFaults, MotorLimits, MotorState, AXES};
pub use time::Stamp;
