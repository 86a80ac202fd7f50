//! [`SensorFrame`]: what one controller step sees.

use serde::{Deserialize, Serialize};

use crate::{CameraFrame, FbgSample, MotorState, Stamp};

/// Everything the controller receives in one step. Sensors that produced nothing new since
/// the last step are `None` (or empty); the motor state is always present.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorFrame {
    /// The step's time (the runner's clock).
    pub stamp: Stamp,
    /// A new camera image, if one arrived.
    pub camera: Option<CameraFrame>,
    /// The FBG samples that arrived since the last step, oldest first (an interrogator
    /// streams faster than the camera: 100 Hz to several kHz against 30 Hz). Empty if none.
    pub fbg: Vec<FbgSample>,
    /// The motors' state read this step.
    pub motors: MotorState,
}
