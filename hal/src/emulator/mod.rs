//! Device emulators that speak the real protocols, generic over backend traits so that the
//! twin (or a test) provides the physics:
//!
//! * [`hyperion_server::HyperionServer`] over a [`hyperion_server::PeakSource`],
//! * [`dynamixel_device::DynamixelDevice`] over a [`dynamixel_device::ServoBackend`],
//! * [`mjpeg_server::MjpegServer`] over a [`mjpeg_server::FrameSource`].

pub mod dynamixel_device;
pub mod hyperion_server;
pub mod mjpeg_server;
