//! Device capability traits: [`Camera`], [`FbgInterrogator`], [`Motors`].
//!
//! Small traits in the style of embedded-hal: each has its own associated error type whose
//! [`DeviceError::kind`] says what class of failure it was, so a runner can decide a policy
//! (retry, degrade, halt) without knowing the driver. The twin implements them in
//! `endotwin-sim`; drivers for the physical robot implement them too.
//!
//! Lifecycle (after ros2_control): a driver is constructed (init), connected/configured by
//! its own constructor or `connect` function, and then used in a hot loop of
//! read ([`Camera::grab`], [`FbgInterrogator::read`], [`Motors::state`]) → controller update →
//! write ([`Motors::command`]). [`Motors::halt`] stops all motion and must be safe to call at
//! any time, including after an error.

use crate::{CameraFrame, FbgSample, MotorCommand, MotorState, Stamp};

/// What class of failure a device error is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorKind {
    /// The device did not answer in time.
    Timeout,
    /// The connection was lost (it may come back).
    Disconnected,
    /// The device answered with bytes that do not parse (bad framing, CRC, length).
    Protocol,
    /// The device reported a hardware fault (overload, overheating, ...).
    Hardware,
    /// A value was out of range or not finite.
    InvalidData,
    /// The device is not configured for this request.
    Configuration,
    /// Anything else.
    Other,
}

/// Common interface of every device error.
pub trait DeviceError: std::error::Error + Send + Sync + 'static {
    /// The class of failure.
    fn kind(&self) -> ErrorKind;
    /// The device that failed, as a user would name it (e.g. `"hyperion 10.0.0.55:51971"`).
    fn device(&self) -> &str;
}

/// The endoscope camera.
pub trait Camera {
    /// The driver's error type.
    type Error: DeviceError;
    /// Returns the newest frame not returned before, or `None` if no new frame is ready at
    /// `now`. Never blocks longer than the driver's configured timeout.
    fn grab(&mut self, now: Stamp) -> Result<Option<CameraFrame>, Self::Error>;
}

/// The FBG interrogator.
pub trait FbgInterrogator {
    /// The driver's error type.
    type Error: DeviceError;
    /// Returns the oldest spectrum peaks not returned before (the interrogator's stream, in
    /// order), or `None` if none is ready. The runner drains it once per control step.
    fn read(&mut self, now: Stamp) -> Result<Option<FbgSample>, Self::Error>;
}

/// The three motors q = [q1, q2, q3].
pub trait Motors {
    /// The driver's error type.
    type Error: DeviceError;
    /// Reads positions, velocities and fault flags.
    fn state(&mut self) -> Result<MotorState, Self::Error>;
    /// Sends a velocity command. Drivers reject non-finite commands with
    /// [`ErrorKind::InvalidData`] and never forward them.
    fn command(&mut self, cmd: &MotorCommand) -> Result<(), Self::Error>;
    /// Stops all motion (zero velocity, holding position). Safe to call at any time.
    fn halt(&mut self) -> Result<(), Self::Error>;
}
