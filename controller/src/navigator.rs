//! The [`Navigator`]: one control step per [`SensorFrame`].
//!
//! Pipeline of a step (paper Fig. 1):
//!
//! 1. camera frame → depth ([`DepthEstimator`]) → ROI Omega and feature y ([`crate::roi`]);
//! 2. image flow error (eq. esti_visFlowE) between consecutive frames and one step of the
//!    composite adaptation law (eq. adaptive) of the image-Jacobian networks
//!    ([`crate::adaptive`]);
//! 3. FBG sample → [`ShapeSensor`] → [`ShapeEstimate`] → shape predictor: shape flow error,
//!    J_s adaptation, Kalman filter ([`crate::shape_predict`]);
//! 4. the insertion bound: in the default `optimised` mode ([`crate::InsertionMode`]) the
//!    MPC decides q3dot in [0, q3dot_max] with q3dot_max = `insertion.max_speed_m_s`; in the
//!    `shared-policy` mode every method inserts at (at most) the shared
//!    [`crate::params::InsertionPolicy`]'s speed;
//! 5. the law, by [`crate::ControlMethod`]: `planning` = the combined MPC ([`crate::mpc`],
//!    eqs. visOpti, visCons1, fbgCons1-3); `visual-mpc` = the same solver with lambda_k = 0
//!    (eq. visOpti); `velocity-law` = qdot = -mu_c J_c^+ e on all three axes; `centroid` and
//!    `blind` ([`crate::laws`]). While the learned deflection Jacobian is near-singular (zero
//!    initial weights) the adaptive laws explore with a deterministic dither and do not
//!    insert, by default until the estimate has also converged ([`ExploreStop`]). If the MPC fails (solver status, NaN) the velocity law is used and the step is
//!    flagged (`Telemetry::fallback`);
//! 6. motor limits ([`MotorLimits::clamp`], and qdot_3 >= 0) → [`MotorCommand`]. A lost lumen,
//!    a motor fault or a non-finite reading stops the motors. The command is always finite.
//!
//! With `reduction.enabled` (beyond the paper; off by default) the loop-reduction supervisor
//! ([`crate::reduction`]) watches the FBG shape and the encoder before step 4: while it
//! withdraws, the law runs with q3dot_max = 0 (it steers q1, q2 only, keeping the lumen
//! centred) and q3dot = -`reduction.withdraw_speed_m_s` replaces its insertion (the one case
//! where qdot_3 < 0 leaves the navigator). A lost lumen or a fault still stops every axis.
//!
//! With `held_tip.enabled` (beyond the paper; off by default) the held-tip guard
//! ([`crate::held_tip`]) compares the FBG curvature of the active section with the tendon
//! drive's calibration after step 5: while the tip does not follow, a deflection command that
//! would increase |q1| or |q2| is zeroed (never during an exploration: its dither is the
//! identification's excitation).
//!
//! ## Units
//!
//! y, y_d and e are reported in camera pixels (`Telemetry::e_px`); internally the servo works
//! on e_n = e / (W / 2) (image half-widths) and on normalised motor speeds u = qdot / qdot_max
//! (see [`crate::adaptive`]). The image flow error is reported in both (half-widths/s and px/s).
//!
//! ## Connecting the FBG shape sensing (the seam)
//!
//! Shape information enters through the [`ShapeSensor`] trait: implement it for the FBG
//! reconstruction (`fn update(&mut self, sample: &FbgSample) -> Option<ShapeEstimate>`) and
//! pass it with the elastic model to [`Navigator::with_shape_sensor`]; [`Navigator::step`]
//! then calls it whenever a frame carries an FBG sample. Alternatively call
//! [`Navigator::step_with_shape`] with an estimate computed elsewhere (the sensor is then not
//! called). Without an elastic model or shape, `planning` runs as the visual MPC and the
//! telemetry's energies stay `None`.
//!
//! The state ([`NavigatorState`]) is plain serialisable data, so a run can be saved and
//! replayed; the depth estimator and the shape sensor are not state and are passed in.

use endotwin_hal::{FbgSample, MotorCommand, MotorLimits, MotorState, SensorFrame, Stamp};
use nalgebra::Matrix2x3;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::adaptive::{self, ImageJacobianNet};
use crate::depth::{DepthEstimator, DepthMap, GivenDepth};
use crate::laws;
use crate::mpc::{self, MpcProblem, ShapeTerm};
use crate::params::{ControlMethod, ExploreStop, InsertionMode, NavigatorParams};
use crate::rbf::RbfBasis;
use crate::reduction::{LoopReduction, ReductionCommand, ReductionTelemetry};
use crate::roi::{self, Roi, RoiTracker, TrackEvent};
use crate::shape::{ElasticModel, ShapeEstimate};
use crate::shape_predict::{ShapePredictor, ShapeProfile};

/// Why a navigator could not be built.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum NavigatorError {
    /// A parameter is out of range (the message names it).
    #[error("invalid controller parameters: {0}")]
    Params(String),
    /// The motor limits are unusable (the message names the field).
    #[error("invalid motor limits: {0}")]
    Limits(String),
}

/// The seam to the FBG shape sensing: turns interrogator samples into shape estimates.
pub trait ShapeSensor {
    /// Processes one sample; `None` when no estimate could be made from it.
    fn update(&mut self, sample: &FbgSample) -> Option<ShapeEstimate>;

    /// Processes every sample in order and returns the newest estimate (`None` if none could
    /// be made). The default calls [`ShapeSensor::update`] on each; a sensor whose estimate is
    /// costlier than its filtering builds it once.
    fn update_all(&mut self, samples: &[FbgSample]) -> Option<ShapeEstimate> {
        samples
            .iter()
            .fold(None, |last, sample| self.update(sample).or(last))
    }
}

/// One camera frame's feature measurement (what perception hands to the control core).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FeatureObservation {
    /// Time of the camera frame.
    pub stamp: Stamp,
    /// The ROI centre of mass p in camera pixels, `None` if no lumen was found.
    pub p_px: Option<[f64; 2]>,
    /// Image width, in pixels.
    pub width: u32,
    /// Image height, in pixels.
    pub height: u32,
}

/// Which law produced the command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Law {
    /// Motors stopped (no lumen, fault, bad reading).
    #[default]
    Stop,
    /// Exploration dither plus the velocity law (Jacobian not yet usable; no insertion).
    Explore,
    /// The adaptive velocity law.
    VelocityLaw,
    /// The MPC (visual or combined).
    Mpc,
    /// The velocity law after an MPC failure.
    Fallback,
    /// The `blind` law (insertion, tip straight).
    Blind,
    /// The `centroid` law (proportional steering toward the darkest region).
    Centroid,
}

/// The last camera frame used for the image flow.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameMemo {
    /// y_n at that frame.
    pub y_n: [f64; 2],
    /// Motor position then.
    pub q: [f64; 3],
    /// Frame time, in ns.
    pub t_ns: u64,
}

/// The navigator's internal state: plain data.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NavigatorState {
    /// Steps taken.
    pub steps: u64,
    /// Time of the previous step.
    pub last_stamp: Option<Stamp>,
    /// The image-feature tracker.
    pub tracker: RoiTracker,
    /// The last command sent.
    pub last_command: [f64; 3],
    /// Image width of the last frame, in pixels.
    pub image_width: u32,
    /// Image height of the last frame, in pixels.
    pub image_height: u32,
    /// The image-Jacobian networks (created by [`Navigator::new`]).
    pub image_net: Option<ImageJacobianNet>,
    /// The shape predictor (created on the first shape estimate).
    pub shape: Option<ShapePredictor>,
    /// The previous MPC solution shifted by one stage (the warm start).
    pub warm: Vec<[f64; 3]>,
    /// The last frame with a feature, for the image flow.
    pub last_frame: Option<FrameMemo>,
    /// E(t+1) predicted at the previous step, in J.
    pub predicted_energy_next_j: Option<f64>,
    /// The exploration's progress (see [`crate::params::ExploreStop`]).
    #[serde(default)]
    pub explore: ExploreState,
    /// The loop-reduction supervisor (idle unless `reduction.enabled`).
    #[serde(default)]
    pub reduction: LoopReduction,
    /// The held-tip guard (idle unless `held_tip.enabled`).
    #[serde(default)]
    pub held_tip: crate::held_tip::HeldTipGuard,
}

/// Where the exploration of the adaptive laws stands (plain data, part of the state).
///
/// An exploration starts when sigma_min of the learned deflection block is below
/// `explore_sigma` (zero initial weights); an a-priori Jacobian that is invertible is trusted
/// and not explored. An estimate that collapses after it has been learned is explored again
/// only with `explore_again` (see [`NavigatorParams::explore_again`] for why not by
/// default). With the `converged` rule ([`ExploreStop`]) an exploration lasts until
/// sigma_min >= `explore_sigma` and the estimate, averaged over whole dither patterns, has
/// settled (or `explore_max_s` has passed); the networks then take that average (see
/// [`ExploreStop::Converged`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ExploreState {
    /// An exploration is under way.
    pub active: bool,
    /// When it began, in ns.
    pub since_ns: Option<u64>,
    /// Start of the current block (a quarter of the dither pattern, `explore_period_s` / 2),
    /// in ns.
    pub block_start_ns: Option<u64>,
    /// Sum of the network weights over the current block's steps.
    pub block_sum: [Vec<f64>; 2],
    /// Steps summed in the current block.
    pub block_steps: u32,
    /// Mean weights of the last completed blocks (at most [`ExploreState::BLOCKS`], oldest
    /// first).
    pub blocks: Vec<[Vec<f64>; 2]>,
    /// The relative change between the last two pattern averages, at the last block end.
    pub last_change: Option<f64>,
    /// The Jacobian has been usable once: an exploration has ended, or the estimate was
    /// invertible without one. A later collapse starts an exploration only with
    /// `explore_again`.
    #[serde(default)]
    pub learned: bool,
}

impl ExploreState {
    /// Blocks per dither pattern: u = a [sin(2 pi t / T), cos(3 pi t / T)] repeats after 2 T,
    /// four blocks of T / 2.
    pub const PATTERN_BLOCKS: usize = 4;
    /// Blocks kept: two patterns, the last and the one before it.
    pub const BLOCKS: usize = 2 * Self::PATTERN_BLOCKS;

    /// Whether a collapsed estimate may start an exploration: before the Jacobian has been
    /// learned, or with `explore_again`.
    fn may_start(&self, p: &NavigatorParams) -> bool {
        !self.learned || p.explore_again
    }

    fn mean(blocks: &[[Vec<f64>; 2]]) -> [Vec<f64>; 2] {
        let n = blocks.len().max(1) as f64;
        let mut m = [vec![0.0; blocks[0][0].len()], vec![0.0; blocks[0][1].len()]];
        for b in blocks {
            for (mi, bi) in m.iter_mut().zip(b) {
                mi.iter_mut().zip(bi).for_each(|(x, y)| *x += y / n);
            }
        }
        m
    }

    /// Whether to explore this step under the `converged` rule of [`ExploreStop`]. Accumulates
    /// the weights of `net`; at the end of each block compares the mean over the last pattern
    /// with the mean over the pattern before, as Ĵ at q'; when exploration ends on that test
    /// the networks are set to the last pattern's mean.
    fn update(
        &mut self,
        net: &mut ImageJacobianNet,
        q: [f64; 2],
        t_ns: u64,
        sigma_ok: bool,
        p: &NavigatorParams,
    ) -> bool {
        if !self.active {
            if sigma_ok {
                self.learned = true;
                return false;
            }
            if !self.may_start(p) {
                return false;
            }
            *self = ExploreState {
                active: true,
                since_ns: Some(t_ns),
                learned: self.learned,
                ..ExploreState::default()
            };
        }
        let since = self.since_ns.unwrap_or(t_ns);
        let start = *self.block_start_ns.get_or_insert(t_ns);
        let block_ns = Stamp::ns_from_seconds(0.5 * p.explore_period_s).max(1);
        let mut settled = None;
        if t_ns >= start.saturating_add(block_ns) && self.block_steps > 0 {
            let k = 1.0 / self.block_steps as f64;
            let mean = [0, 1].map(|i| self.block_sum[i].iter().map(|x| x * k).collect());
            self.blocks.push(mean);
            if self.blocks.len() > Self::BLOCKS {
                self.blocks.remove(0);
            }
            self.block_start_ns = Some(t_ns);
            self.block_sum = [Vec::new(), Vec::new()];
            self.block_steps = 0;
            if self.blocks.len() == Self::BLOCKS {
                let (a, b) = self.blocks.split_at(Self::PATTERN_BLOCKS);
                let (wa, wb) = (Self::mean(a), Self::mean(b));
                let block = |w: &[Vec<f64>; 2]| {
                    let mut n = net.clone();
                    n.weights = w.clone();
                    let j = n.jacobian(q);
                    nalgebra::Matrix2::new(j[(0, 0)], j[(0, 1)], j[(1, 0)], j[(1, 1)])
                };
                let (ja, jb) = (block(&wa), block(&wb));
                let n = jb.norm();
                let change = if n > 0.0 {
                    (jb - ja).norm() / n
                } else {
                    f64::INFINITY
                };
                self.last_change = Some(change);
                if change < p.explore_tolerance {
                    settled = Some(wb);
                }
            }
        }
        let timed_out = t_ns >= since.saturating_add(Stamp::ns_from_seconds(p.explore_max_s));
        if sigma_ok && (settled.is_some() || timed_out) {
            if let Some(w) = settled {
                net.weights = w;
            }
            *self = ExploreState {
                last_change: self.last_change,
                learned: true,
                ..ExploreState::default()
            };
            return false;
        }
        for (sum, w) in self.block_sum.iter_mut().zip(&net.weights) {
            if sum.len() != w.len() {
                *sum = vec![0.0; w.len()];
            }
            sum.iter_mut().zip(w).for_each(|(x, y)| *x += y);
        }
        self.block_steps += 1;
        true
    }
}

/// Per-step telemetry (ViSP style: the error and what produced the command).
///
/// Every field is deterministic given the inputs except `solve_time_s` (wall time): exclude
/// it from byte-identical traces (see [`Telemetry::deterministic`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    /// Image feature y (camera-frame pixels), if the lumen has been seen.
    pub y: Option<[f64; 2]>,
    /// Desired feature y_d (pixels).
    pub y_d: [f64; 2],
    /// Image error e = y - y_d (pixels).
    pub e_px: Option<[f64; 2]>,
    /// Normalised image error e / (width / 2) (dimensionless).
    pub e_norm: Option<[f64; 2]>,
    /// Image flow error ydot - J_c qdot (eq. esti_visFlowE) in half-widths per second, when a
    /// new frame gave a flow.
    pub image_flow_error: Option<[f64; 2]>,
    /// The same in pixels per second.
    pub image_flow_error_px_s: Option<[f64; 2]>,
    /// |sdot~_a|, the shape flow prediction error, in 1/(m s), when a new shape gave a flow.
    pub shape_flow_error: Option<f64>,
    /// Energy of the measured shape on the predictor's grid (eq. fbgCons3 at k = 0), in J.
    pub energy_measured_j: Option<f64>,
    /// Energy reported by the FBG reconstruction itself, in J.
    pub energy_fbg_j: Option<f64>,
    /// E(t) as predicted one step earlier, in J.
    pub energy_predicted_j: Option<f64>,
    /// Predicted energy flow sum_k |E(t+k+1) - E(t+k)| over the horizon, in J.
    pub energy_flow_predicted_j: Option<f64>,
    /// MPC cost (image + energy-flow terms) at the solution.
    pub mpc_cost: Option<f64>,
    /// Image part of the MPC cost.
    pub mpc_image_cost: Option<f64>,
    /// Energy-flow part of the MPC cost.
    pub mpc_energy_cost: Option<f64>,
    /// Interior-point iterations of the step's QPs.
    pub mpc_iterations: u32,
    /// QPs solved this step.
    pub mpc_qps: u32,
    /// Wall time of the MPC, in s. NOT deterministic: exclude from traces.
    pub solve_time_s: Option<f64>,
    /// Why the MPC fell back to the velocity law, if it did.
    pub fallback: Option<String>,
    /// The law that produced the command.
    pub law: Law,
    /// The learned image Jacobian J_n(q) (normalised units, see [`crate::adaptive`]).
    pub jacobian_n: [[f64; 3]; 2],
    /// Smallest singular value of its deflection columns.
    pub jacobian_sigma_min: f64,
    /// While exploring with the `converged` rule: the relative change between the learned
    /// deflection Jacobian averaged over the last dither pattern and over the one before, at
    /// the last block end (dimensionless; see [`crate::params::ExploreStop`]).
    pub explore_change: Option<f64>,
    /// Frobenius norm of the image network weights.
    pub weight_norm: f64,
    /// Whether the lumen was found in this step's frame (None = no new frame).
    pub roi_found: Option<bool>,
    /// What the feature tracker did.
    pub track_event: Option<TrackEvent>,
    /// Insertion speed scale from the insertion policy, in [0, 1].
    pub insertion_scale: f64,
    /// The depth estimator's name (`oracle` when the truth was used).
    pub depth_source: String,
    /// A depth estimation error message, if one occurred this step.
    pub depth_error: Option<String>,
    /// Whether the command had to be clamped to the motor limits.
    pub clamped: bool,
    /// The loop-reduction supervisor after this step (`None` unless `reduction.enabled`).
    pub reduction: Option<ReductionTelemetry>,
    /// Whether the held-tip guard held the deflection this step (`None` unless
    /// `held_tip.enabled`).
    pub held_tip: Option<bool>,
}

impl Telemetry {
    /// A copy without the non-deterministic fields (wall time), for byte-identical traces.
    pub fn deterministic(&self) -> Telemetry {
        Telemetry {
            solve_time_s: None,
            ..self.clone()
        }
    }
}

/// What one step returns: the command plus everything needed to inspect it.
#[derive(Debug, Clone)]
pub struct Step {
    /// The motor command to send.
    pub command: MotorCommand,
    /// Telemetry of the step.
    pub telemetry: Telemetry,
    /// The region of interest found this step, if any.
    pub roi: Option<Roi>,
    /// The depth map estimated this step, if any.
    pub depth: Option<DepthMap>,
    /// The shape estimate used this step (the FBG reconstruction, or the caller's), if any.
    pub shape: Option<ShapeEstimate>,
}

/// The navigation controller.
pub struct Navigator {
    params: NavigatorParams,
    limits: MotorLimits,
    depth: Box<dyn DepthEstimator>,
    shape_sensor: Option<Box<dyn ShapeSensor>>,
    elastic: Option<ElasticModel>,
    state: NavigatorState,
    /// The MPC's clarabel solver, kept between steps (not state: a restored run starts a new
    /// one).
    mpc_ws: mpc::MpcWorkspace,
    /// The caller's monotonic clock, for the telemetry's solve time only.
    stopwatch: Option<Stopwatch>,
}

/// A monotonic clock in seconds (any origin), injected by the caller: the controller reads no
/// clock of its own, so its commands depend on its inputs alone, on the twin and on the robot.
/// It only times the MPC solve for [`Telemetry::solve_time_s`].
pub type Stopwatch = Box<dyn Fn() -> f64>;

impl Navigator {
    /// Builds a navigator. The image-Jacobian networks start from
    /// `params.initial_jacobian` (or zero), over q1, q2 in +-`params.rbf_half_range_rad`
    /// within `limits`.
    pub fn new(
        params: NavigatorParams,
        limits: MotorLimits,
        depth: Box<dyn DepthEstimator>,
    ) -> Result<Self, NavigatorError> {
        params.validate().map_err(NavigatorError::Params)?;
        for i in 0..3 {
            if !(limits.velocity_max[i].is_finite() && limits.velocity_max[i] > 0.0) {
                return Err(NavigatorError::Limits(format!(
                    "velocity_max[{i}] must be positive and finite, got {}",
                    limits.velocity_max[i]
                )));
            }
            if !(limits.position_min[i].is_finite()
                && limits.position_max[i].is_finite()
                && limits.position_max[i] > limits.position_min[i])
            {
                return Err(NavigatorError::Limits(format!(
                    "position_min[{i}] < position_max[{i}] required (finite)"
                )));
            }
        }
        let basis = Self::basis(&params, &limits);
        let state = NavigatorState {
            image_net: Some(ImageJacobianNet::new(basis, params.initial_jacobian)),
            ..Default::default()
        };
        Ok(Self {
            params,
            limits,
            depth,
            shape_sensor: None,
            elastic: None,
            state,
            mpc_ws: mpc::MpcWorkspace::default(),
            stopwatch: None,
        })
    }

    fn basis(params: &NavigatorParams, limits: &MotorLimits) -> RbfBasis {
        let r = params.rbf_half_range_rad;
        let lo = [
            (-r).max(limits.position_min[0]),
            (-r).max(limits.position_min[1]),
        ];
        let hi = [r.min(limits.position_max[0]), r.min(limits.position_max[1])];
        RbfBasis::new(params.neurons, params.rbf_width, lo, hi)
    }

    /// Times the MPC solve with `clock` (reported in [`Telemetry::solve_time_s`]; without a
    /// stopwatch that field stays `None`).
    pub fn with_stopwatch(mut self, clock: Stopwatch) -> Self {
        self.stopwatch = Some(clock);
        self
    }

    /// Attaches the FBG shape sensing and the elastic model used for energies.
    pub fn with_shape_sensor(
        mut self,
        sensor: Box<dyn ShapeSensor>,
        elastic: ElasticModel,
    ) -> Self {
        self.shape_sensor = Some(sensor);
        self.elastic = Some(elastic);
        self
    }

    /// Sets the elastic model (needed for energies with [`Navigator::step_with_shape`]).
    pub fn set_elastic_model(&mut self, elastic: ElasticModel) {
        self.elastic = Some(elastic);
    }

    /// The parameters.
    pub fn params(&self) -> &NavigatorParams {
        &self.params
    }

    /// The motor limits.
    pub fn limits(&self) -> &MotorLimits {
        &self.limits
    }

    /// The internal state (serialisable).
    pub fn state(&self) -> &NavigatorState {
        &self.state
    }

    /// Replaces the internal state (to resume a saved run). A state without networks gets
    /// fresh ones.
    pub fn restore(&mut self, state: NavigatorState) {
        self.state = state;
        self.mpc_ws.clear();
        if self.state.image_net.is_none() {
            self.state.image_net = Some(ImageJacobianNet::new(
                Self::basis(&self.params, &self.limits),
                self.params.initial_jacobian,
            ));
        }
    }

    /// Runs one control step; the shape sensor (if attached) is fed the frame's FBG sample.
    pub fn step(&mut self, frame: &SensorFrame) -> Step {
        self.step_given(frame, None)
    }

    /// [`Navigator::step`] with the depth the caller knows for the frame's camera image
    /// (`given`, e.g. the twin's rendered truth), passed to the depth source with it
    /// ([`DepthEstimator::estimate_given`]): only an oracle reads it.
    pub fn step_given(&mut self, frame: &SensorFrame, given: Option<GivenDepth<'_>>) -> Step {
        // Every sample since the last step goes through the filter, in order; the newest
        // estimate is used.
        let shape = match self.shape_sensor.as_mut() {
            Some(sensor) => sensor.update_all(&frame.fbg),
            None => None,
        };
        self.perceive_and_control(frame, shape.as_ref(), given)
    }

    /// Runs one control step with a shape estimate supplied by the caller (the shape sensor is
    /// not called).
    pub fn step_with_shape(&mut self, frame: &SensorFrame, shape: Option<&ShapeEstimate>) -> Step {
        self.perceive_and_control(frame, shape, None)
    }

    fn perceive_and_control(
        &mut self,
        frame: &SensorFrame,
        shape: Option<&ShapeEstimate>,
        given: Option<GivenDepth<'_>>,
    ) -> Step {
        let mut tel = Telemetry {
            depth_source: self.depth_source_name().to_string(),
            ..Default::default()
        };
        let mut roi_out = None;
        let mut depth_out = None;
        let mut obs = None;
        if let Some(cam) = &frame.camera {
            let mut p = None;
            let centroid = self.params.method == ControlMethod::Centroid;
            if centroid {
                tel.depth_source = "darkness".into();
            }
            let estimate = |depth: &mut Box<dyn DepthEstimator>| {
                if centroid {
                    Ok(DepthMap {
                        width: cam.width,
                        height: cam.height,
                        values: laws::darkness_map(cam.width, cam.height, &cam.rgb),
                        kind: crate::depth::DepthKind::Relative,
                    })
                } else {
                    depth.estimate_given(cam, given)
                }
            };
            match cam
                .validate()
                .map_err(crate::depth::DepthError::Shape)
                .and_then(|_| estimate(&mut self.depth))
            {
                Ok(depth) => {
                    let sx = cam.width as f64 / depth.width.max(1) as f64;
                    let sy = cam.height as f64 / depth.height.max(1) as f64;
                    let prev = self.state.tracker.y.map(|y| [y[0] / sx, y[1] / sy]);
                    let roi = roi::extract(&depth, &self.params.roi, prev);
                    p = roi
                        .as_ref()
                        .map(|r| [r.centroid[0] * sx, r.centroid[1] * sy]);
                    roi_out = roi;
                    depth_out = Some(depth);
                }
                Err(err) => tel.depth_error = Some(err.to_string()),
            }
            obs = Some(FeatureObservation {
                stamp: cam.stamp,
                p_px: p,
                width: cam.width,
                height: cam.height,
            });
        }
        let mut step = self.control(frame.stamp, &frame.motors, obs, shape, tel);
        step.roi = roi_out;
        step.depth = depth_out;
        step.shape = shape.cloned();
        step
    }

    /// The control core without perception: one step from a feature measurement (or none, when
    /// no new frame arrived), the motor state and an optional shape estimate. For tests on
    /// synthetic plants and for feature sources other than the depth ROI.
    pub fn step_feature(
        &mut self,
        stamp: Stamp,
        motors: &MotorState,
        obs: Option<FeatureObservation>,
        shape: Option<&ShapeEstimate>,
    ) -> Step {
        let tel = Telemetry {
            depth_source: self.depth_source_name().to_string(),
            ..Default::default()
        };
        let mut step = self.control(stamp, motors, obs, shape, tel);
        step.shape = shape.cloned();
        step
    }

    /// One control step from a feature measurement: the stages of the paper's loop (Fig. 1),
    /// each a named function below documented with the equation it implements.
    ///
    /// 1. [`Navigator::feature_error`]: e = y - y_d (section II.B);
    /// 2. [`Navigator::adapt_image_jacobian`]: ydot~ (eq. esti_visFlowE) and W^dot
    ///    (eq. adaptive); [`jacobian_telemetry`]: J^(q) (eq. visJnn);
    /// 3. [`Navigator::observe_shape`]: the shape flow error, J_s, the Kalman filter and E
    ///    (eqs. fbgCons1-3);
    /// 4. [`Navigator::loop_reduction`] (opt-in) and, in [`Navigator::law`], the insertion
    ///    bound q3dot_max ([`InsertionBound`]);
    /// 5. the law ([`Navigator::blind_law`], [`Navigator::servo_law`]: velocity law,
    ///    exploration, centroid or [`Navigator::mpc_law`], eqs. visOpti, visCons1, fbgCons1-3);
    /// 6. [`Navigator::limit_command`]: the motor limits.
    fn control(
        &mut self,
        stamp: Stamp,
        motors: &MotorState,
        obs: Option<FeatureObservation>,
        shape: Option<&ShapeEstimate>,
        mut tel: Telemetry,
    ) -> Step {
        let inp = self.step_inputs(stamp, motors);
        // Gamma_W^-1 as of the last step (before this step's exploration update).
        let gains = self.adapt_gains();

        // 1. The feature tracker and the image error.
        let feat = self.feature_error(obs.as_ref(), &mut tel);

        // 2. Image flow error and adaptation (eq. esti_visFlowE, eq. adaptive). The networks
        // are taken out of the state for the step and put back before it ends.
        let mut net = self.state.image_net.take().unwrap_or_else(|| {
            ImageJacobianNet::new(
                Self::basis(&self.params, &self.limits),
                self.params.initial_jacobian,
            )
        });
        if feat.new_frame {
            self.adapt_image_jacobian(&mut net, obs, &feat, &inp, &gains, &mut tel);
        }
        let (jn, smin) = jacobian_telemetry(&net, inp.q, &mut tel);

        // 3. Shape: flow error, J_s adaptation, Kalman filter, measured energy.
        self.observe_shape(shape, &inp, &mut tel);

        // Loop reduction (opt-in): the supervisor may take q3 over.
        let withdraw_u3 = self.loop_reduction(shape, &inp, &mut tel);

        // 4-5. Insertion bound and the law (see `crate::laws` and `crate::mpc`).
        let law_in = LawInputs {
            inp: &inp,
            faulted: motors.faults.iter().any(|f| f.any()) || !inp.q_ok,
            feat: &feat,
            jn: &jn,
            sigma_min: smin,
            withdrawing: withdraw_u3.is_some(),
        };
        let mut u = self.law(&mut net, &law_in, &mut tel);
        self.state.image_net = Some(net);
        self.held_tip(shape, &inp, &mut u, &mut tel);
        // The loop reduction's withdrawal replaces the law's insertion (not a stop's zero).
        let withdrawing = match withdraw_u3 {
            Some(u3) if tel.law != Law::Stop => {
                u[2] = u3;
                true
            }
            _ => false,
        };

        // 6. Limits.
        let clamped = self.limit_command(&inp, u, withdrawing, &mut tel);
        self.state.last_command = clamped;
        self.state.last_stamp = Some(stamp);
        self.state.steps += 1;
        Step {
            command: MotorCommand {
                stamp,
                velocity: clamped,
            },
            telemetry: tel,
            roi: None,
            depth: None,
            shape: None,
        }
    }

    /// Gamma_W^-1 of eq. adaptive: the exploration's while one is under way, else the
    /// servo's.
    fn adapt_gains(&self) -> adaptive::AdaptGains {
        if self.state.explore.active {
            self.params.gains()
        } else {
            self.params.servo_gains()
        }
    }

    /// The step's time and motor reading: dt (the period since the last step, clamped to
    /// [1 ms, 0.5 s] for the prediction; `default_dt_s` on the first step), q, qdot_max.
    fn step_inputs(&self, stamp: Stamp, motors: &MotorState) -> StepInputs {
        let dt = match self.state.last_stamp {
            Some(prev) if stamp.t_ns > prev.t_ns => (stamp.t_ns - prev.t_ns) as f64 * 1e-9,
            _ => 0.0,
        };
        let dt_pred = if dt > 0.0 {
            dt.clamp(1e-3, 0.5)
        } else {
            self.params.default_dt_s
        };
        StepInputs {
            stamp,
            q: motors.position,
            q_ok: motors.is_finite(),
            vmax: self.limits.velocity_max,
            dt_pred,
        }
    }

    /// Stage 1, the image error (section II.B): the tracker's feature y (the low-passed centre
    /// of mass p of Omega), the desired feature y_d = p_d (the image centre by default) and
    /// e = y - y_d, in pixels and normalised, e_n = e / (W / 2).
    fn feature_error(
        &mut self,
        obs: Option<&FeatureObservation>,
        tel: &mut Telemetry,
    ) -> FeatureError {
        let mut new_frame = false;
        if let Some(o) = obs {
            self.state.image_width = o.width;
            self.state.image_height = o.height;
            tel.roi_found = Some(o.p_px.is_some());
            let ev = self
                .state
                .tracker
                .update(o.p_px, o.width as f64, &self.params.roi);
            tel.track_event = Some(ev);
            new_frame = true;
        }
        let (w, h) = (
            self.state.image_width as f64,
            self.state.image_height as f64,
        );
        let half = (w * 0.5).max(1.0);
        let y_d = [
            self.params.roi.desired[0] * w,
            self.params.roi.desired[1] * h,
        ];
        tel.y_d = y_d;
        tel.y = self.state.tracker.y;
        let lost = self.state.tracker.y.is_none() || self.state.tracker.lost_frames > 0 || w < 1.0;
        let e_n = self
            .state
            .tracker
            .y
            .map(|y| [(y[0] - y_d[0]) / half, (y[1] - y_d[1]) / half]);
        if let (Some(y), Some(en)) = (self.state.tracker.y, e_n) {
            tel.e_px = Some([y[0] - y_d[0], y[1] - y_d[1]]);
            tel.e_norm = Some(en);
        }
        FeatureError {
            new_frame,
            half,
            y_d,
            lost,
            e_n,
        }
    }

    /// Stage 2, on a new frame: the image flow error (eq. esti_visFlowE)
    /// ydot~ = ydot - J^(q') qdot, with ydot and qdot by finite difference since the last frame
    /// with a feature (q' its motor position), and one step of the composite adaptation law
    /// (eq. adaptive) W^dot = Gamma_W^-1 [mu_e Q Theta e + mu_y Q Theta ydot~]
    /// ([`ImageJacobianNet::adapt`]). A jump of the tracker, a lost lumen or a non-finite
    /// reading breaks the chain of frames.
    fn adapt_image_jacobian(
        &mut self,
        net: &mut ImageJacobianNet,
        obs: Option<FeatureObservation>,
        feat: &FeatureError,
        inp: &StepInputs,
        gains: &adaptive::AdaptGains,
        tel: &mut Telemetry,
    ) {
        let (q, vmax, half) = (inp.q, inp.vmax, feat.half);
        let jumped = matches!(
            tel.track_event,
            Some(TrackEvent::JumpAccepted | TrackEvent::Acquired)
        );
        match (obs, feat.e_n) {
            (Some(o), Some(en)) if !feat.lost && inp.q_ok => {
                let y = self.state.tracker.y.unwrap_or(feat.y_d);
                let y_n = [y[0] / half, y[1] / half];
                if let Some(prev) = self.state.last_frame.filter(|_| !jumped) {
                    if o.stamp.t_ns > prev.t_ns {
                        let dtf = (o.stamp.t_ns - prev.t_ns) as f64 * 1e-9;
                        let ydot = [(y_n[0] - prev.y_n[0]) / dtf, (y_n[1] - prev.y_n[1]) / dtf];
                        let u = [0, 1, 2].map(|a| (q[a] - prev.q[a]) / dtf / vmax[a]);
                        let qp = [prev.q[0], prev.q[1]];
                        let fe = net.flow_error(qp, u, ydot);
                        net.adapt(qp, u, en, fe, gains, dtf);
                        tel.image_flow_error = Some(fe);
                        tel.image_flow_error_px_s = Some([fe[0] * half, fe[1] * half]);
                    }
                }
                self.state.last_frame = Some(FrameMemo {
                    y_n,
                    q,
                    t_ns: o.stamp.t_ns,
                });
            }
            _ => self.state.last_frame = None,
        }
    }

    /// Stage 3: the shape sensing of section III.A-B. The FBG estimate becomes the predictor's
    /// profile s_a, s_p; [`ShapePredictor::observe`] computes the shape flow error
    /// sdot~_a = sdot_a - J_s(q') q'dot, adapts J_s (the m_a networks of eq. fbgCons1), runs the
    /// passive body's Kalman filter and the measured energy E (eq. fbgCons3 at k = 0). The
    /// first estimate creates the predictor.
    fn observe_shape(
        &mut self,
        shape: Option<&ShapeEstimate>,
        inp: &StepInputs,
        tel: &mut Telemetry,
    ) {
        tel.energy_predicted_j = self.state.predicted_energy_next_j.take();
        let (Some(est), Some(el)) = (shape, self.elastic.as_ref()) else {
            return;
        };
        tel.energy_fbg_j = Some(est.energy.total()).filter(|v| v.is_finite());
        let Some(profile) = ShapeProfile::from_estimate(est, el, self.params.shape_cell_m) else {
            return;
        };
        if !inp.q_ok {
            return;
        }
        match self.state.shape.as_mut() {
            Some(sp) => {
                let shape_gains = self.params.shape_gains();
                let ob = sp.observe(profile, inp.q, est.stamp.t_ns, inp.vmax, &shape_gains);
                tel.shape_flow_error = ob.flow_error_norm;
                tel.energy_measured_j = Some(ob.energy_j);
            }
            None => {
                tel.energy_measured_j = Some(profile.energy());
                let basis = Self::basis(&self.params, &self.limits);
                self.state.shape = Some(ShapePredictor::new(
                    profile,
                    basis,
                    inp.q,
                    est.stamp.t_ns,
                    self.params.shape_process_var,
                    self.params.shape_measurement_var,
                ));
            }
        }
    }

    /// The held-tip guard (beyond the paper; opt-in, [`crate::held_tip`]): while the FBG shows
    /// the active section not following the deflection motors, no deflection command deepens
    /// |q1| or |q2|.
    fn held_tip(
        &mut self,
        shape: Option<&ShapeEstimate>,
        inp: &StepInputs,
        u: &mut [f64; 3],
        tel: &mut Telemetry,
    ) {
        let p = &self.params.held_tip;
        if !p.enabled || !inp.q_ok {
            return;
        }
        if self.state.explore.active {
            // The exploration's dither is the identification's excitation: holding the half of
            // it that deepens the deflection biases the learned Jacobian. With the guard on
            // through the exploration, the benchmark's MPCs lost their anal-canal stops but
            // stopped more often in the sigmoid (docs/benchmark.md, seventeenth session).
            self.state.held_tip = Default::default();
            tel.held_tip = Some(false);
            return;
        }
        let q = [inp.q[0], inp.q[1]];
        let held = self.state.held_tip.update(p, q, shape, inp.stamp.seconds());
        if held {
            crate::held_tip::hold_deflection(q, u);
        }
        tel.held_tip = Some(held);
    }

    /// The loop-reduction supervisor (beyond the paper; opt-in, [`crate::reduction`]): while it
    /// withdraws, the normalised insertion u3 = -v_withdraw / q3dot_max that replaces the law's.
    fn loop_reduction(
        &mut self,
        shape: Option<&ShapeEstimate>,
        inp: &StepInputs,
        tel: &mut Telemetry,
    ) -> Option<f64> {
        if !self.params.reduction.enabled {
            return None;
        }
        let cmd = self.state.reduction.update(
            &self.params.reduction,
            shape,
            inp.q[2],
            self.limits.position_min[2],
        );
        tel.reduction = Some(self.state.reduction.telemetry());
        match cmd {
            ReductionCommand::Withdraw { speed_m_s } => {
                Some(-(speed_m_s / inp.vmax[2]).clamp(0.0, 1.0))
            }
            ReductionCommand::Follow => None,
        }
    }

    /// Stages 4-5: the insertion bound q3dot_max (0 while the loop reduction withdraws: the
    /// law then steers only) and the law: [`Navigator::blind_law`] for `blind`,
    /// [`Navigator::servo_law`] with a usable image error, else a stop (no lumen, a motor
    /// fault or a non-finite reading).
    fn law(
        &mut self,
        net: &mut ImageJacobianNet,
        l: &LawInputs<'_>,
        tel: &mut Telemetry,
    ) -> [f64; 3] {
        // q3dot_max as a fraction of the drive's limit: the MPC's bound in every mode.
        let u3_cap = if l.withdrawing {
            0.0
        } else {
            (self.params.insertion.max_speed_m_s / l.inp.vmax[2]).clamp(0.0, 1.0)
        };
        match l.feat.e_n {
            _ if self.params.method == ControlMethod::Blind && !l.faulted => {
                self.blind_law(l.inp, u3_cap, tel)
            }
            Some(en) if !l.feat.lost && !l.faulted && en.iter().all(|v| v.is_finite()) => {
                let servo = ServoInputs {
                    e_n: en,
                    jn: l.jn,
                    sigma_min: l.sigma_min,
                    u3_cap,
                };
                self.servo_law(net, l.inp, &servo, tel)
            }
            _ => {
                tel.law = Law::Stop;
                self.state.warm.clear();
                [0.0; 3]
            }
        }
    }

    /// The `blind` law ([`laws::blind`]): insertion at q3dot_max, q1, q2 pulled to 0. It needs
    /// no image feature.
    fn blind_law(&mut self, inp: &StepInputs, u3_cap: f64, tel: &mut Telemetry) -> [f64; 3] {
        tel.insertion_scale = 1.0;
        tel.law = Law::Blind;
        self.state.warm.clear();
        laws::blind(inp.q, inp.vmax, self.params.blind_straighten_gain, u3_cap)
    }

    /// Stage 5 with a usable image error: the law of the method. All start from the adaptive
    /// velocity law u_vl = -mu_c J_n^+ e_n (section II.C); while the learned deflection
    /// Jacobian is being explored ([`Navigator::exploring`]) the dither replaces the law
    /// ([`Navigator::explore_dither`]); `centroid` is [`laws::centroid`]; the MPCs are
    /// [`Navigator::mpc_law`] (eq. visOpti, and with the shape eqs. fbgCons1-3).
    fn servo_law(
        &mut self,
        net: &mut ImageJacobianNet,
        inp: &StepInputs,
        servo: &ServoInputs<'_>,
        tel: &mut Telemetry,
    ) -> [f64; 3] {
        let method = self.params.method;
        let exploring = method.is_adaptive() && self.exploring(net, inp, servo.sigma_min, tel);
        let bound = InsertionBound::new(&self.params, servo.e_n, exploring, servo.u3_cap);
        tel.insertion_scale = bound.telemetry_scale(method);
        let u_vl = bound.velocity_law(&self.params, servo.jn, servo.e_n);
        if method == ControlMethod::Centroid {
            tel.law = Law::Centroid;
            self.state.warm.clear();
            laws::centroid(
                servo.e_n,
                self.params.centroid_jacobian,
                self.params.centroid_gain,
                bound.u3_policy,
                self.params.pinv_sigma_min,
            )
        } else if exploring {
            tel.law = Law::Explore;
            self.state.warm.clear();
            self.explore_dither(inp.stamp, u_vl)
        } else if method.is_mpc() {
            self.mpc_law(net, inp, servo.e_n, &bound, u_vl, tel)
        } else {
            tel.law = Law::VelocityLaw;
            u_vl
        }
    }

    /// Whether the adaptive laws explore this step: with the `sigma` rule while
    /// sigma_min(J') < `explore_sigma` (J' the learned deflection block), with the `converged`
    /// rule until the pattern-averaged estimate has also settled ([`ExploreState`]); once the
    /// Jacobian has been learned, only with `explore_again`.
    fn exploring(
        &mut self,
        net: &mut ImageJacobianNet,
        inp: &StepInputs,
        sigma_min: f64,
        tel: &mut Telemetry,
    ) -> bool {
        let sigma_low = sigma_min < self.params.explore_sigma;
        let sigma_ok = !sigma_low;
        match self.params.explore_stop {
            ExploreStop::Sigma => {
                let e = &mut self.state.explore;
                let x = !sigma_ok && (e.active || e.may_start(&self.params));
                e.active = x;
                e.learned |= sigma_ok;
                x
            }
            ExploreStop::Converged => {
                let q = [inp.q[0], inp.q[1]];
                let x = self
                    .state
                    .explore
                    .update(net, q, inp.stamp.t_ns, sigma_ok, &self.params);
                tel.explore_change = self.state.explore.last_change.filter(|_| x);
                x
            }
        }
    }

    /// The exploration dither (ours; the paper starts from zero weights without saying how
    /// the Jacobian becomes usable): u = u_vl + a [sin(2 pi t / T), cos(3 pi t / T), 0], with
    /// a = `explore_amplitude` and T = `explore_period_s`; no insertion while
    /// `insertion.require_jacobian`.
    fn explore_dither(&self, stamp: Stamp, u_vl: [f64; 3]) -> [f64; 3] {
        let t = stamp.t_ns as f64 * 1e-9;
        let ph = std::f64::consts::TAU * t / self.params.explore_period_s;
        let a = self.params.explore_amplitude;
        let u3 = if self.params.insertion.require_jacobian {
            0.0
        } else {
            u_vl[2]
        };
        [u_vl[0] + a * ph.sin(), u_vl[1] + a * (1.5 * ph).cos(), u3]
    }

    /// The MPCs ([`mpc::solve_with`]): eq. visOpti
    /// argmin sum_k eta_k ||y(t+k+1) - y_d||^2 s.t. eq. visCons1
    /// y(t+k+1) = y(t+k) + J^(q(t+k)) qdot(t+k) dt and 0 <= q3dot <= q3dot_max; for `planning`
    /// with a shape, plus sum_k lambda_k ||E(t+k+1) - E(t+k)||^2 s.t. eqs. fbgCons1-3
    /// (`visual-mpc` sets lambda_k = 0). Warm-started from the previous solution shifted by one
    /// stage; a failure falls back to the velocity law u_vl ([`Law::Fallback`]).
    fn mpc_law(
        &mut self,
        net: &ImageJacobianNet,
        inp: &StepInputs,
        e_n: [f64; 2],
        bound: &InsertionBound,
        u_vl: [f64; 3],
        tel: &mut Telemetry,
    ) -> [f64; 3] {
        let vmax = inp.vmax;
        let mut mp = self.params.mpc();
        if self.params.method == ControlMethod::VisualMpc {
            mp.lambda_scale = 0.0;
        }
        let s_a = self.state.shape.as_ref().map(|s| s.profile.active_vec());
        let shape_term = match (&self.state.shape, &s_a) {
            (Some(sp), Some(sa)) => Some(ShapeTerm {
                net: &sp.net,
                energy: sp.model(),
                s_a: sa,
            }),
            _ => None,
        };
        let u_prev = [0, 1, 2].map(|a| self.state.last_command[a] / vmax[a]);
        let problem = MpcProblem {
            dt_s: inp.dt_pred,
            e_n,
            q: inp.q,
            vmax,
            qmin: self.limits.position_min,
            qmax: self.limits.position_max,
            u3_max: bound.u3_max,
            u3_ref: bound.u3_ref,
            u_prev,
            image: net,
            shape: shape_term,
        };
        let warm = if self.state.warm.is_empty() {
            None
        } else {
            Some(self.state.warm.as_slice())
        };
        let t0 = self.stopwatch.as_ref().map(|c| c());
        let res = mpc::solve_with(&mut self.mpc_ws, &problem, &mp, warm, u_vl);
        tel.solve_time_s = self.stopwatch.as_ref().zip(t0).map(|(c, t0)| c() - t0);
        self.accept_mpc(res, u_vl, tel)
    }

    /// The MPC's first input u_0 when the solve succeeded with a finite one (its telemetry, the
    /// predicted E(t+1) and the shifted warm start kept), else the velocity law u_vl.
    fn accept_mpc(
        &mut self,
        res: Result<mpc::MpcSolution, mpc::MpcError>,
        u_vl: [f64; 3],
        tel: &mut Telemetry,
    ) -> [f64; 3] {
        let reason = match res {
            Ok(sol)
                if sol
                    .u
                    .first()
                    .is_some_and(|u0| u0.iter().all(|v| v.is_finite())) =>
            {
                tel.mpc_cost = Some(sol.cost);
                tel.mpc_image_cost = Some(sol.image_cost);
                tel.mpc_energy_cost = Some(sol.energy_cost);
                tel.mpc_iterations = sol.iterations;
                tel.mpc_qps = sol.qps as u32;
                if !sol.predicted_energy_j.is_empty() {
                    tel.energy_flow_predicted_j = Some(sol.energy_flow_j());
                    self.state.predicted_energy_next_j = sol.predicted_energy_j.get(1).copied();
                }
                self.state.warm = sol.u[1..].to_vec();
                tel.law = Law::Mpc;
                return sol.u[0];
            }
            Ok(_) => "mpc: non-finite solution".to_string(),
            Err(err) => err.to_string(),
        };
        tel.fallback = Some(reason);
        tel.law = Law::Fallback;
        self.state.warm.clear();
        u_vl
    }

    /// Stage 6, the motor limits: qdot = u qdot_max, clamped to the speed limits and to the
    /// position range over the next period ([`MotorLimits::clamp`]), qdot_3 >= 0 (but while
    /// the loop reduction withdraws), and finite (a non-finite command stops the motors).
    fn limit_command(
        &self,
        inp: &StepInputs,
        u: [f64; 3],
        withdrawing: bool,
        tel: &mut Telemetry,
    ) -> [f64; 3] {
        let vmax = inp.vmax;
        let u3 = u[2] * vmax[2];
        let mut qdot = [
            u[0] * vmax[0],
            u[1] * vmax[1],
            if withdrawing { u3 } else { u3.max(0.0) },
        ];
        if !qdot.iter().all(|v| v.is_finite()) {
            qdot = [0.0; 3];
            tel.law = Law::Stop;
        }
        let pos = if inp.q_ok { inp.q } else { [0.0; 3] };
        let mut clamped = if inp.q_ok {
            self.limits.clamp(&pos, qdot, inp.dt_pred)
        } else {
            [0.0; 3]
        };
        if !withdrawing {
            clamped[2] = clamped[2].max(0.0);
        }
        for v in clamped.iter_mut() {
            if !v.is_finite() {
                *v = 0.0;
            }
        }
        tel.clamped = clamped != qdot;
        clamped
    }

    /// The name of the image source the feature comes from: `darkness` for `centroid` (the
    /// image itself), otherwise the depth estimator's name (`blind` computes the feature for
    /// the metrics only).
    pub fn depth_source_name(&self) -> &str {
        match self.params.method {
            ControlMethod::Centroid => "darkness",
            _ => self.depth.name(),
        }
    }

    /// The insertion policy's speed scale g(|e_n|) (see [`crate::params::InsertionPolicy`]).
    pub fn insertion_scale(&self, e_norm: f64) -> f64 {
        insertion_scale(&self.params.insertion, e_norm)
    }
}

/// g(|e_n|) of the insertion policy.
fn insertion_scale(p: &crate::params::InsertionPolicy, e_norm: f64) -> f64 {
    if !e_norm.is_finite() {
        return 0.0;
    }
    ((p.stop_error - e_norm) / (p.stop_error - p.centred_error)).clamp(0.0, 1.0)
}

/// What every stage of a step reads: its time, the motor reading and the prediction period.
#[derive(Debug, Clone, Copy)]
struct StepInputs {
    /// The step's time.
    stamp: Stamp,
    /// Motor position q = [q1, q2, q3].
    q: [f64; 3],
    /// Whether q and qdot are finite.
    q_ok: bool,
    /// qdot_max per axis (the normalisation of u = qdot / qdot_max).
    vmax: [f64; 3],
    /// dt of the prediction (the measured period, clamped), in s.
    dt_pred: f64,
}

/// Stage 1's result: the image error (section II.B) and what the later stages need of it.
#[derive(Debug, Clone, Copy)]
struct FeatureError {
    /// A camera frame arrived this step.
    new_frame: bool,
    /// W / 2 (at least 1), the normalisation of e_n, in pixels.
    half: f64,
    /// y_d in pixels.
    y_d: [f64; 2],
    /// No usable feature (none yet, lost frames, or no image size).
    lost: bool,
    /// e_n = (y - y_d) / (W / 2), if there is a feature.
    e_n: Option<[f64; 2]>,
}

/// What stages 4-5 read of the earlier stages.
struct LawInputs<'a> {
    /// The step's inputs.
    inp: &'a StepInputs,
    /// A motor fault or a non-finite motor reading.
    faulted: bool,
    /// Stage 1's image error.
    feat: &'a FeatureError,
    /// The learned image Jacobian J_n(q) (eq. visJnn).
    jn: &'a Matrix2x3<f64>,
    /// sigma_min of its deflection block J'.
    sigma_min: f64,
    /// The loop reduction withdraws this step.
    withdrawing: bool,
}

/// What the servo laws read of stages 1-4.
struct ServoInputs<'a> {
    /// e_n, finite.
    e_n: [f64; 2],
    /// The learned image Jacobian J_n(q) (eq. visJnn).
    jn: &'a Matrix2x3<f64>,
    /// sigma_min of its deflection block J'.
    sigma_min: f64,
    /// q3dot_max / the drive's limit, in [0, 1] (0 while the loop reduction withdraws).
    u3_cap: f64,
}

/// Stage 4, the insertion bound (normalised by the drive's limit). In the `optimised` mode
/// (the paper's) the MPC decides q3dot in [0, q3dot_max] (eq. visOpti's q3dot >= 0) with its
/// progress reference at q3dot_max; in the `shared-policy` mode every method inserts at the
/// policy's g(|e_n|) q3dot_max. While exploring with `require_jacobian`, nothing inserts.
#[derive(Debug, Clone, Copy)]
struct InsertionBound {
    /// The `shared-policy` mode.
    shared: bool,
    /// g(|e_n|) of the insertion policy (0 while exploring with `require_jacobian`).
    scale: f64,
    /// q3dot_max / the drive's limit.
    u3_cap: f64,
    /// The shared policy's speed g(|e_n|) u3_cap (`centroid`'s, and every method's in the
    /// `shared-policy` mode).
    u3_policy: f64,
    /// The MPC's (and the velocity law's) bound on u3.
    u3_max: f64,
    /// The MPC's progress reference.
    u3_ref: f64,
}

impl InsertionBound {
    fn new(p: &NavigatorParams, e_n: [f64; 2], exploring: bool, u3_cap: f64) -> Self {
        let hold = exploring && p.insertion.require_jacobian;
        let mut scale = insertion_scale(&p.insertion, e_n[0].hypot(e_n[1]));
        if hold {
            scale = 0.0;
        }
        let shared = p.insertion_mode == InsertionMode::SharedPolicy;
        let u3_policy = scale * u3_cap;
        let (u3_max, u3_ref) = match (shared, hold) {
            (true, _) => (u3_policy, u3_policy),
            (false, true) => (0.0, 0.0),
            (false, false) => (u3_cap, u3_cap),
        };
        Self {
            shared,
            scale,
            u3_cap,
            u3_policy,
            u3_max,
            u3_ref,
        }
    }

    /// The insertion scale reported in the telemetry: the policy's g for `centroid` and in
    /// the `shared-policy` mode, else u3_max / u3_cap.
    fn telemetry_scale(&self, method: ControlMethod) -> f64 {
        if self.shared || method == ControlMethod::Centroid {
            self.scale
        } else if self.u3_cap > 0.0 {
            self.u3_max / self.u3_cap
        } else {
            0.0
        }
    }

    /// The adaptive velocity law (section II.C) u = -mu_c J_n^+ e_n, bounded: in the
    /// `optimised` mode [`laws::velocity_law`] (0 <= u3 <= u3_max), in the `shared-policy`
    /// mode the deflection solving J' u' = -mu_c e_n - J_3 u3 at the policy's u3
    /// ([`adaptive::velocity_law_with_insertion`]).
    fn velocity_law(&self, p: &NavigatorParams, jn: &Matrix2x3<f64>, e_n: [f64; 2]) -> [f64; 3] {
        if self.shared {
            let v = adaptive::velocity_law_with_insertion(
                jn,
                e_n,
                p.mu_c,
                self.u3_policy,
                p.pinv_sigma_min,
            );
            [
                v[0].clamp(-1.0, 1.0),
                v[1].clamp(-1.0, 1.0),
                v[2].clamp(0.0, 1.0),
            ]
        } else {
            laws::velocity_law(jn, e_n, p.mu_c, self.u3_max, p.pinv_sigma_min)
        }
    }
}

/// J^(q) of eq. visJnn at the step's q (normalised, [`ImageJacobianNet::jacobian`]) and
/// sigma_min of its deflection block J' (the columns of q1, q2), into the telemetry.
fn jacobian_telemetry(
    net: &ImageJacobianNet,
    q: [f64; 3],
    tel: &mut Telemetry,
) -> (Matrix2x3<f64>, f64) {
    let jn = net.jacobian([q[0], q[1]]);
    let jd = Matrix2x3::new(jn[(0, 0)], jn[(0, 1)], 0.0, jn[(1, 0)], jn[(1, 1)], 0.0);
    let smin = adaptive::sigma_min(&jd);
    tel.jacobian_n = [
        [jn[(0, 0)], jn[(0, 1)], jn[(0, 2)]],
        [jn[(1, 0)], jn[(1, 1)], jn[(1, 2)]],
    ];
    tel.jacobian_sigma_min = smin;
    tel.weight_norm = net.weight_norm();
    (jn, smin)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::{DepthError, DepthKind};
    use endotwin_hal::{CameraFrame, CameraIntrinsics, MotorState};

    /// A depth "estimator" that places a deep blob at a fixed pixel, for testing the seam.
    struct Blob(u32, u32);
    impl DepthEstimator for Blob {
        fn name(&self) -> &str {
            "test-blob"
        }
        fn estimate(&mut self, f: &CameraFrame) -> Result<DepthMap, DepthError> {
            let mut v = vec![1.0f32; (f.width * f.height) as usize];
            for y in 0..f.height {
                for x in 0..f.width {
                    let d = ((x as f32 - self.0 as f32).powi(2)
                        + (y as f32 - self.1 as f32).powi(2))
                    .sqrt();
                    v[(y * f.width + x) as usize] = 10.0 / (1.0 + d);
                }
            }
            Ok(DepthMap {
                width: f.width,
                height: f.height,
                values: v,
                kind: DepthKind::Relative,
            })
        }
    }

    /// J_n with the image u axis driven by q2 and v by q1 (the old proportional seam's signs).
    fn params() -> NavigatorParams {
        NavigatorParams {
            initial_jacobian: Some([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
            ..Default::default()
        }
    }

    fn limits() -> MotorLimits {
        MotorLimits {
            position_min: [-3.0, -3.0, 0.0],
            position_max: [3.0, 3.0, 1.0],
            velocity_max: [1.0, 1.0, 0.02],
        }
    }

    fn frame(t: u64, w: u32) -> SensorFrame {
        let k = CameraIntrinsics::equidistant(w, w, 2.4);
        SensorFrame {
            stamp: Stamp::new(t, t),
            camera: Some(CameraFrame {
                stamp: Stamp::new(t, t),
                width: w,
                height: w,
                rgb: vec![0; (3 * w * w) as usize],
                intrinsics: k,
            }),
            fbg: Vec::new(),
            motors: MotorState::at_rest(Stamp::new(t, t), [0.0, 0.0, 0.1]),
        }
    }

    #[test]
    fn lumen_right_of_centre_commands_q2_and_slows_insertion() {
        // The shared policy stops insertion at |e_n| = stop_error; the MPC of the default mode
        // decides insertion itself.
        let mut nav = Navigator::new(params(), limits(), Box::new(Blob(48, 32))).unwrap();
        let s = nav.step(&frame(0, 64));
        assert!(s.command.velocity[1] < 0.0);
        assert!(
            s.command.velocity[2] > 0.0 && s.command.velocity[2] <= 0.01 + 1e-12,
            "{:?}",
            s.command.velocity
        );
        let shared = NavigatorParams {
            insertion_mode: InsertionMode::SharedPolicy,
            ..params()
        };
        let mut nav = Navigator::new(shared, limits(), Box::new(Blob(48, 32))).unwrap();
        let s = nav.step(&frame(0, 64));
        let e = s.telemetry.e_px.unwrap();
        assert!((e[0] - 16.0).abs() < 1.0 && e[1].abs() < 1.0, "{e:?}");
        assert!(s.command.velocity[1] < 0.0);
        // visOpti with regularisation-level extra weights is dead-beat: q1 nulls the small v
        // error within the first step (|u1| = |e_v| / dt), q2 runs at its limit.
        let (ev, half) = (e[1] / 32.0, 32.0);
        assert!(
            s.command.velocity[0] * ev <= 0.0
                && (s.command.velocity[0].abs() - ev.abs() * 30.0).abs() < 0.05 + 1.0 / half,
            "{:?}",
            s.command.velocity
        );
        // |e_n| = 0.5 = stop_error: insertion stopped.
        assert!(s.command.velocity[2].abs() < 1e-3);
        let mut nav = Navigator::new(params(), limits(), Box::new(Blob(32, 32))).unwrap();
        let s = nav.step(&frame(0, 64));
        assert_eq!(s.telemetry.law, Law::Mpc);
        // The progress term pulls the insertion to q3dot_max = 10 mm/s.
        let v3 = s.command.velocity[2];
        assert!(
            v3 > 0.0095 && v3 <= 0.01 + 1e-12,
            "centred lumen inserts at full speed: {:?}",
            s.command.velocity
        );
        let p = NavigatorParams {
            method: ControlMethod::VelocityLaw,
            insertion_mode: InsertionMode::SharedPolicy,
            ..params()
        };
        let mut nav = Navigator::new(p, limits(), Box::new(Blob(32, 32))).unwrap();
        let s = nav.step(&frame(0, 64));
        assert_eq!(s.telemetry.law, Law::VelocityLaw);
        assert!((s.command.velocity[2] - 0.01).abs() < 1e-12);
    }

    /// A source with no depth of its own: it returns the depth it is given (as the twin's
    /// oracle).
    struct Given;
    impl DepthEstimator for Given {
        fn name(&self) -> &str {
            "test-given"
        }
        fn estimate(&mut self, f: &CameraFrame) -> Result<DepthMap, DepthError> {
            Err(DepthError::Missing(f.stamp.seq))
        }
        fn estimate_given(
            &mut self,
            f: &CameraFrame,
            given: Option<GivenDepth<'_>>,
        ) -> Result<DepthMap, DepthError> {
            match given {
                Some(g) => Ok(DepthMap {
                    width: f.width,
                    height: f.height,
                    values: g.ray_m.to_vec(),
                    kind: DepthKind::MetricRay,
                }),
                None => self.estimate(f),
            }
        }
    }

    #[test]
    fn given_depth_reaches_the_depth_source_for_its_step_only() {
        let f = frame(0, 32);
        let blob = Blob(24, 16)
            .estimate(f.camera.as_ref().unwrap())
            .unwrap()
            .values;
        let mut nav = Navigator::new(params(), limits(), Box::new(Given)).unwrap();
        let given = GivenDepth {
            stamp: f.stamp,
            ray_m: &blob,
        };
        let s = nav.step_given(&f, Some(given));
        assert_eq!(s.depth.map(|d| d.values), Some(blob.clone()));
        assert!(s.telemetry.depth_error.is_none());
        assert!(s.roi.is_some());
        // Nothing is kept between steps: without it the next step has no depth.
        let s = nav.step(&frame(33_000_000, 32));
        assert!(s.depth.is_none() && s.telemetry.depth_error.is_some());
        // A source that computes its own depth ignores what it is given.
        let mut nav = Navigator::new(params(), limits(), Box::new(Blob(24, 16))).unwrap();
        let zeros = vec![0.0f32; blob.len()];
        let given = GivenDepth {
            stamp: f.stamp,
            ray_m: &zeros,
        };
        assert_eq!(
            nav.step_given(&f, Some(given)).depth.map(|d| d.values),
            Some(blob)
        );
    }

    #[test]
    fn no_camera_no_lumen_means_stop() {
        let mut nav = Navigator::new(params(), limits(), Box::new(Blob(1, 1))).unwrap();
        let mut f = frame(0, 32);
        f.camera = None;
        let s = nav.step(&f);
        assert_eq!(s.command.velocity, [0.0; 3]);
    }

    #[test]
    fn state_serialises() {
        let mut nav = Navigator::new(params(), limits(), Box::new(Blob(10, 20))).unwrap();
        nav.step(&frame(0, 32));
        let json = serde_json::to_string(nav.state()).unwrap();
        let back: NavigatorState = serde_json::from_str(&json).unwrap();
        assert_eq!(&back, nav.state());
    }

    #[test]
    fn bad_params_rejected() {
        let p = NavigatorParams {
            mu_e: -1.0,
            ..Default::default()
        };
        assert!(Navigator::new(p, limits(), Box::new(Blob(0, 0))).is_err());
        let mut l = limits();
        l.velocity_max[2] = 0.0;
        assert!(matches!(
            Navigator::new(params(), l, Box::new(Blob(0, 0))),
            Err(NavigatorError::Limits(_))
        ));
    }

    /// With the loop reduction on, a shaft pushed against a stalled tip (the FBG shape bows out
    /// while q3 advances) makes the navigator withdraw at the configured speed while the MPC
    /// still steers; with it off (the default) the same inputs never withdraw.
    #[test]
    fn loop_reduction_withdraws_while_the_servo_steers() {
        use crate::reduction::test_shapes::shape;
        let run = |enabled: bool| {
            let mut p = params();
            p.reduction.enabled = enabled;
            let mut nav = Navigator::new(p, limits(), Box::new(Blob(40, 32))).unwrap();
            let mut out = Vec::new();
            for k in 0..80u64 {
                let t = k * 33_333_333;
                let q3 = 0.4 + 0.002 * k as f64;
                let motors = MotorState::at_rest(Stamp::new(t, k), [0.0, 0.0, q3]);
                let obs = FeatureObservation {
                    stamp: Stamp::new(t, k),
                    p_px: Some([40.0, 32.0]),
                    width: 64,
                    height: 64,
                };
                let est = shape(q3, 0.4, q3 - 0.4);
                let s = nav.step_feature(Stamp::new(t, k), &motors, Some(obs), Some(&est));
                out.push((s.command.velocity, s.telemetry.law, s.telemetry.reduction));
            }
            out
        };
        let off = run(false);
        assert!(off
            .iter()
            .all(|(v, _, r)| v[2] >= 0.0 && r.is_none() && v.iter().all(|x| x.is_finite())));
        let on = run(true);
        let k = on
            .iter()
            .position(|(v, _, _)| v[2] < 0.0)
            .expect("the reduction withdraws");
        let (v, law, r) = on[k];
        let r = r.unwrap();
        assert!(r.triggered && r.count == 1, "{r:?}");
        assert!(matches!(r.phase, crate::ReductionPhase::Withdrawing { .. }));
        assert!((v[2] + 0.01).abs() < 1e-12, "withdraws at 10 mm/s: {v:?}");
        assert_eq!(law, Law::Mpc);
        // The lumen sits right of centre: the servo keeps steering q2 as without the reduction.
        assert!(v[1] < 0.0, "{v:?}");
        assert!(on[..k].iter().all(|(v, _, _)| v[2] >= 0.0));
    }

    /// With the held-tip guard on, a tip whose FBG shows no bend while q2 is deep is not bent
    /// further (the servo wants more of q2); off, or while exploring, the command is the law's.
    #[test]
    fn held_tip_guard_stops_deepening_a_deflection_the_tip_does_not_follow() {
        let straight = ShapeEstimate {
            stamp: Stamp::default(),
            s_m: vec![0.0, 0.5, 0.9, 1.0],
            kappa: vec![[0.0, 0.0]; 4],
            tau: vec![0.0; 4],
            points_m: vec![[0.0; 3]; 4],
            active_start: 2,
            energy: Default::default(),
            degraded: false,
        };
        let run = |enabled: bool, initial_jacobian| {
            let mut p = params();
            p.held_tip.enabled = enabled;
            p.held_tip.curvature_per_rad = 16.7;
            if let Some(j) = initial_jacobian {
                p.initial_jacobian = j;
            }
            let mut nav = Navigator::new(p, limits(), Box::new(Blob(40, 32))).unwrap();
            (0..30u64)
                .map(|k| {
                    let t = k * 33_333_333;
                    let motors = MotorState::at_rest(Stamp::new(t, k), [0.0, -0.8, 0.4]);
                    let obs = FeatureObservation {
                        stamp: Stamp::new(t, k),
                        p_px: Some([40.0, 32.0]),
                        width: 64,
                        height: 64,
                    };
                    let s = nav.step_feature(Stamp::new(t, k), &motors, Some(obs), Some(&straight));
                    (s.command.velocity, s.telemetry.law, s.telemetry.held_tip)
                })
                .collect::<Vec<_>>()
        };
        let off = run(false, None);
        assert!(off.iter().all(|(_, _, h)| h.is_none()));
        assert!(off[29].0[1] < 0.0, "the servo deepens q2: {:?}", off[29].0);
        let on = run(true, None);
        // Held once the lag has lasted 0.3 s (step 9 at 30 Hz), then q2 stays where it is.
        assert_eq!(on[5].2, Some(false));
        assert!(on[12..]
            .iter()
            .all(|(v, _, h)| *h == Some(true) && v[1] == 0.0));
        // Insertion is the law's (its MPC warm start differs by the held q2 only).
        assert!((on[29].0[2] - off[29].0[2]).abs() < 1e-6 * off[29].0[2].abs().max(1e-3));
        // Exploring (no prior Jacobian): the dither is left whole.
        let exploring = run(true, Some(None));
        let explore_steps: Vec<_> = exploring
            .iter()
            .filter(|(_, law, _)| *law == Law::Explore)
            .collect();
        assert!(!explore_steps.is_empty());
        assert!(explore_steps.iter().all(|(_, _, h)| *h == Some(false)));
    }

    #[test]
    fn zero_initial_jacobian_explores_without_inserting() {
        let p = NavigatorParams {
            initial_jacobian: None,
            ..Default::default()
        };
        let mut nav = Navigator::new(p, limits(), Box::new(Blob(40, 32))).unwrap();
        let s = nav.step(&frame(250_000_000, 64));
        assert_eq!(s.telemetry.law, Law::Explore);
        assert_eq!(s.command.velocity[2], 0.0);
        assert!(s.command.velocity[0].abs() + s.command.velocity[1].abs() > 0.0);
    }

    /// A learned Jacobian that collapses (a tip held by the wall) is not explored again
    /// unless `explore_again`; under both exploration rules.
    #[test]
    fn collapsed_jacobian_is_explored_again_only_on_request() {
        for stop in [ExploreStop::Sigma, ExploreStop::Converged] {
            for again in [false, true] {
                let p = NavigatorParams {
                    explore_stop: stop,
                    explore_again: again,
                    ..params()
                };
                let mut nav = Navigator::new(p, limits(), Box::new(Blob(40, 32))).unwrap();
                let s = nav.step(&frame(0, 64));
                assert_ne!(
                    s.telemetry.law,
                    Law::Explore,
                    "{stop:?}: prior is invertible"
                );
                assert!(nav.state.explore.learned);
                let net = nav.state.image_net.as_mut().unwrap();
                net.weights.iter_mut().for_each(|w| w.fill(0.0));
                let s = nav.step(&frame(33_000_000, 64));
                let explored = s.telemetry.law == Law::Explore;
                assert_eq!(explored, again, "{stop:?}, explore_again = {again}");
            }
        }
    }
}
