//! Device drivers for the physical robot.
//!
//! * [`hyperion`]: Luna / Micron Optics Hyperion FBG interrogator over TCP (codec, command and
//!   streaming clients, the [`crate::FbgInterrogator`] driver [`hyperion::HyperionFbg`]).
//! * [`dynamixel`]: ROBOTIS Dynamixel Protocol 2.0 (packets, CRC, stuffing, bus master, unit
//!   conversions, the [`crate::Motors`] driver [`dynamixel::DynamixelMotors`]).
//! * [`serial`]: byte transports for the Dynamixel bus (in-memory pipe; serial port and
//!   pseudo-terminal on Unix).
//! * [`mjpeg`]: MJPEG-over-HTTP camera ([`mjpeg::MjpegCamera`]), multipart parser, JPEG codec
//!   and V4L2 pixel conversions.
//! * `v4l2` (feature `v4l2`, Linux): V4L2 memory-mapped capture in YUYV or MJPEG
//!   (`v4l2::V4l2Camera`).
//!
//! None of these needs a system library beyond the C library.

pub mod dynamixel;
pub mod hyperion;
pub mod mjpeg;
pub mod serial;
#[cfg(all(feature = "v4l2", target_os = "linux"))]
pub mod v4l2;
