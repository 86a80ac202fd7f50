//! Depth maps and the estimators that produce them from a camera frame.

use endotwin_hal::{CameraFrame, Stamp};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// What the values of a [`DepthMap`] mean. In every kind, larger means farther.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthKind {
    /// Metric distance along each pixel's ray, in metres (the renderer's truth).
    MetricRay,
    /// Relative depth, up to an unknown positive scale and shift (a monocular network).
    Relative,
}

/// A dense depth map, row-major, top row first. Pixels with no estimate (outside the lens's
/// image circle, or invalid) are NaN.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepthMap {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Depth values, `width * height` of them; larger is farther; NaN = no value.
    pub values: Vec<f32>,
    /// What the values mean.
    pub kind: DepthKind,
}

impl DepthMap {
    /// The value at column `x`, row `y`.
    pub fn at(&self, x: u32, y: u32) -> f32 {
        self.values[y as usize * self.width as usize + x as usize]
    }

    /// Checks that the buffer has `width * height` values.
    pub fn validate(&self) -> Result<(), DepthError> {
        if self.values.len() != self.width as usize * self.height as usize {
            return Err(DepthError::Shape(format!(
                "depth map {}x{} needs {} values, got {}",
                self.width,
                self.height,
                self.width as usize * self.height as usize,
                self.values.len()
            )));
        }
        Ok(())
    }
}

/// Why a depth estimate could not be produced.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum DepthError {
    /// The input or output has the wrong shape.
    #[error("depth: wrong shape: {0}")]
    Shape(String),
    /// The model or its runtime could not be loaded.
    #[error("depth model: {0}")]
    Model(String),
    /// Inference failed.
    #[error("depth inference: {0}")]
    Inference(String),
    /// The estimator has no estimate for this frame (e.g. the oracle lacks the frame's truth).
    #[error("depth: no estimate for frame {0}")]
    Missing(u64),
}

/// Depth the caller already knows for one camera frame (in the twin, the renderer's truth),
/// handed to the depth source beside that frame by [`crate::Navigator::step_given`]. It is an
/// explicit input of one step: the depth source shares no state with the plant.
#[derive(Debug, Clone, Copy)]
pub struct GivenDepth<'a> {
    /// Stamp of the frame it belongs to.
    pub stamp: Stamp,
    /// Distance along each pixel's ray, in metres, row-major, the frame's size.
    pub ray_m: &'a [f32],
}

/// Anything that turns a camera frame into a depth map (VDEN, an oracle, a stereo rig...).
pub trait DepthEstimator {
    /// A short name for outputs; an oracle's name must say `oracle`.
    fn name(&self) -> &str;
    /// Estimates depth for one frame. The map's size may differ from the frame's; the ROI
    /// is computed in the map's pixels and scaled to the frame's.
    fn estimate(&mut self, frame: &CameraFrame) -> Result<DepthMap, DepthError>;
    /// Estimates depth for one frame with the depth the caller knows for a frame, if any.
    /// Estimators that compute their own ignore `given` (the default); an oracle returns it
    /// when it belongs to `frame`. A wrapper must forward it.
    fn estimate_given(
        &mut self,
        frame: &CameraFrame,
        given: Option<GivenDepth<'_>>,
    ) -> Result<DepthMap, DepthError> {
        let _ = given;
        self.estimate(frame)
    }
}
