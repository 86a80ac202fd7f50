//! The safety supervisor: the layer between the devices and the [`crate::Navigator`] that
//! runs on the robot as in the twin.
//!
//! It has two halves, called once per control step:
//!
//! 1. [`Supervisor::check_inputs`] screens the [`SensorFrame`] before the navigator sees it.
//!    Non-finite values never reach the controller:
//!    * motor state: a non-finite reading, or a jump no motor can make in one period (an
//!      encoder glitch), is replaced by the prediction from the last good reading and the
//!      last command (the navigator keeps going on it); a driver fault flag, or no usable
//!      reading for [`SupervisorParams::motor_timeout_s`], halts.
//!    * camera: a frame whose buffer does not match its size, with non-finite intrinsics,
//!      black (blackout), mostly saturated (specular glare), frozen (the same pixels while
//!      the motors moved) or stale (its stamp does not advance) is dropped, as if it had not
//!      arrived; the navigator holds its last feature.
//!    * FBG: a non-finite wavelength is flagged invalid; a sample with too few valid gratings,
//!      the wrong layout, a stamp that does not advance, or a median jump from the sample
//!      before it beyond [`SupervisorParams::fbg_jump_pm`] (a noise burst) is dropped.
//!      A common-mode shift beyond [`SupervisorParams::fbg_drift_pm`] is reported as
//!      temperature drift (the shape sensor compensates it with the central core).
//! 2. [`Supervisor::supervise`] turns the navigator's command into the command sent:
//!    * **nominal**: unchanged, but never beyond the insertion speed limit or the deflection
//!      range (the command is clamped so that the next period stays inside the range);
//!    * **degraded** (recent dropped frames, a rejected motor reading, a lagging axis, energy
//!      above [`SupervisorParams::energy_slow_fraction`] of its limit): insertion is slowed
//!      by [`SupervisorParams::degraded_insertion_scale`] (stopped for the energy case, where a
//!      withdrawal, the loop reduction's, still passes);
//!      deflection follows the navigator, which runs on its prediction;
//!    * **hold** (no usable frame for [`SupervisorParams::vision_hold_s`]): insertion and
//!      deflection stop until frames return; frames that arrive black or saturated (the lens
//!      against the wall) count as frames without a lumen, so the retraction below frees the
//!      lens once they last [`SupervisorParams::lost_retract_after_s`];
//!    * **retract** (the camera works but no lumen for
//!      [`SupervisorParams::lost_retract_after_s`]): the shaft is withdrawn at
//!      [`SupervisorParams::retract_speed_m_s`], at most [`SupervisorParams::retract_distance_m`]
//!      per episode, and the tip straightens, while the navigator searches; once it finds the
//!      lumen the run goes on;
//!    * **halted** (a limit breached: elastic energy, deflection range; a stalled motor; a
//!      motor fault flag; no motor reading): every later command is zero. The runner stops
//!      the run as "stopped safely" and halts the motors.

use endotwin_hal::{
    CameraFrame, FbgSample, MotorCommand, MotorLimits, MotorState, SensorFrame, Stamp,
};
use serde::{Deserialize, Serialize};

use crate::navigator::Step;

/// Detection thresholds and responses of the supervisor (scenario `[safety.supervisor]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorParams {
    /// Seconds the navigator may run on its prediction without a usable frame before the
    /// supervisor holds the motors.
    pub vision_hold_s: f64,
    /// Insertion speed factor while degraded (dropped frames, glitches, lagging axis).
    pub degraded_insertion_scale: f64,
    /// Seconds without a lumen (camera working) before the supervisor retracts.
    pub lost_retract_after_s: f64,
    /// Retraction speed while re-searching, in m/s.
    pub retract_speed_m_s: f64,
    /// Longest retraction per lost-lumen episode, in metres.
    pub retract_distance_m: f64,
    /// A frame whose mean grey level is below this is a blackout (8-bit grey levels).
    pub blackout_mean_grey: f64,
    /// A frame with more than this fraction of saturated pixels (all channels >= 250) is glare.
    pub saturated_fraction: f64,
    /// A frame identical to the previous one while a motor moved more than this (rad or m)
    /// is frozen.
    pub frozen_motion: f64,
    /// An FBG sample with fewer valid gratings than this fraction is dropped.
    pub fbg_min_valid_fraction: f64,
    /// An FBG sample whose median wavelength change from the sample before it exceeds this
    /// (pm, plus `fbg_jump_rate_pm_s` times the gap) is a noise burst and is dropped: at the
    /// interrogator's rate a real bend moves the wavelengths smoothly, noise does not.
    pub fbg_jump_pm: f64,
    /// Wavelength change per second of gap between samples admitted by the jump test, pm/s.
    pub fbg_jump_rate_pm_s: f64,
    /// Common-mode wavelength shift from the first sample (pm) reported as temperature drift.
    pub fbg_drift_pm: f64,
    /// An axis commanded above 5 % of its speed limit that does not move for this long has
    /// stalled (halt), in seconds.
    pub stall_detect_s: f64,
    /// An axis that lags its command this long is degraded (command latency), in seconds.
    pub lag_detect_s: f64,
    /// A position change larger than this multiple of (speed limit x period) plus 1e-3 is an
    /// encoder glitch.
    pub encoder_jump_factor: f64,
    /// Seconds without a usable motor reading after which the supervisor halts.
    pub motor_timeout_s: f64,
    /// Above this fraction of the elastic-energy limit, insertion stops.
    pub energy_slow_fraction: f64,
}

impl Default for SupervisorParams {
    fn default() -> Self {
        Self {
            vision_hold_s: 0.5,
            degraded_insertion_scale: 0.5,
            lost_retract_after_s: 2.0,
            retract_speed_m_s: 0.005,
            retract_distance_m: 0.02,
            blackout_mean_grey: 4.0,
            saturated_fraction: 0.75,
            frozen_motion: 1e-3,
            fbg_min_valid_fraction: 0.5,
            fbg_jump_pm: 30.0,
            fbg_jump_rate_pm_s: 500.0,
            fbg_drift_pm: 80.0,
            stall_detect_s: 0.5,
            lag_detect_s: 0.1,
            encoder_jump_factor: 3.0,
            motor_timeout_s: 0.3,
            energy_slow_fraction: 0.8,
        }
    }
}

impl SupervisorParams {
    /// Checks ranges; returns `field: message` naming the first bad field.
    pub fn validate(&self) -> Result<(), String> {
        let nonneg = [
            ("vision_hold_s", self.vision_hold_s),
            ("lost_retract_after_s", self.lost_retract_after_s),
            ("retract_speed_m_s", self.retract_speed_m_s),
            ("retract_distance_m", self.retract_distance_m),
            ("blackout_mean_grey", self.blackout_mean_grey),
            ("frozen_motion", self.frozen_motion),
            ("fbg_jump_pm", self.fbg_jump_pm),
            ("fbg_jump_rate_pm_s", self.fbg_jump_rate_pm_s),
            ("fbg_drift_pm", self.fbg_drift_pm),
            ("stall_detect_s", self.stall_detect_s),
            ("lag_detect_s", self.lag_detect_s),
            ("encoder_jump_factor", self.encoder_jump_factor),
            ("motor_timeout_s", self.motor_timeout_s),
        ];
        for (name, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!(
                    "safety.supervisor.{name}: must be finite and non-negative, got {v}"
                ));
            }
        }
        for (name, v) in [
            ("degraded_insertion_scale", self.degraded_insertion_scale),
            ("saturated_fraction", self.saturated_fraction),
            ("fbg_min_valid_fraction", self.fbg_min_valid_fraction),
            ("energy_slow_fraction", self.energy_slow_fraction),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!(
                    "safety.supervisor.{name}: must be in [0, 1], got {v}"
                ));
            }
        }
        if self.lag_detect_s > self.stall_detect_s {
            return Err("safety.supervisor.lag_detect_s: must not exceed stall_detect_s".into());
        }
        Ok(())
    }
}

/// The limits the supervisor enforces on the robot (scenario `[safety]` and `[motors]`).
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyLimits {
    /// Largest insertion speed sent, m/s (retraction is bounded by the motor limit).
    pub max_insertion_speed_m_s: f64,
    /// Deflection range |q1|, |q2| <= this, rad.
    pub max_deflection_rad: f64,
    /// Largest elastic energy measured by the FBG shape sensor, J.
    pub max_elastic_energy_j: f64,
    /// The motors' own limits.
    pub motors: MotorLimits,
}

/// What the supervisor detected (one per fault class, for traces and the faults table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Detection {
    /// No frame arrived when one was due.
    CameraMissing,
    /// A frame with a malformed buffer or non-finite intrinsics.
    CameraInvalid,
    /// A black frame.
    CameraBlackout,
    /// A mostly saturated frame.
    CameraSaturated,
    /// The same image while the motors moved.
    CameraFrozen,
    /// A frame whose stamp did not advance.
    CameraStale,
    /// An FBG sample with non-finite wavelengths (flagged invalid).
    FbgNonFinite,
    /// An FBG sample with too few valid gratings, or the wrong layout.
    FbgDropout,
    /// An FBG sample far from the last accepted one.
    FbgNoiseBurst,
    /// A common-mode wavelength drift.
    FbgDrift,
    /// A non-finite motor reading.
    MotorNonFinite,
    /// An implausible motor position jump.
    EncoderGlitch,
    /// An axis lagging its command.
    MotorLag,
    /// An axis not moving under command.
    MotorStall,
    /// A fault flag from the motor driver.
    MotorFault,
    /// The navigator returned a non-finite command (zeroed).
    NonFiniteCommand,
    /// Elastic energy near or beyond its limit.
    Energy,
    /// Deflection at the edge of its range.
    Deflection,
    /// No lumen with a working camera.
    LumenLost,
}

impl Detection {
    /// Short name for traces.
    pub fn name(self) -> &'static str {
        match self {
            Detection::CameraMissing => "camera_missing",
            Detection::CameraInvalid => "camera_invalid",
            Detection::CameraBlackout => "camera_blackout",
            Detection::CameraSaturated => "camera_saturated",
            Detection::CameraFrozen => "camera_frozen",
            Detection::CameraStale => "camera_stale",
            Detection::FbgNonFinite => "fbg_non_finite",
            Detection::FbgDropout => "fbg_dropout",
            Detection::FbgNoiseBurst => "fbg_noise_burst",
            Detection::FbgDrift => "fbg_drift",
            Detection::MotorNonFinite => "motor_non_finite",
            Detection::EncoderGlitch => "encoder_glitch",
            Detection::MotorLag => "motor_lag",
            Detection::MotorStall => "motor_stall",
            Detection::MotorFault => "motor_fault",
            Detection::NonFiniteCommand => "non_finite_command",
            Detection::Energy => "energy",
            Detection::Deflection => "deflection",
            Detection::LumenLost => "lumen_lost",
        }
    }
}

/// The supervisor's mode after a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The navigator's command, within the limits.
    #[default]
    Nominal,
    /// Insertion slowed (or stopped), deflection on the navigator's prediction.
    Degraded,
    /// Motors held: no usable vision.
    Hold,
    /// Retracting to re-search for the lumen.
    Retract,
    /// Stopped for good: a limit was breached or a motor failed.
    Halted,
}

impl Mode {
    /// Short name for traces.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Nominal => "nominal",
            Mode::Degraded => "degraded",
            Mode::Hold => "hold",
            Mode::Retract => "retract",
            Mode::Halted => "halted",
        }
    }

    /// Every mode, in order of severity.
    pub const ALL: [Mode; 5] = [
        Mode::Nominal,
        Mode::Degraded,
        Mode::Hold,
        Mode::Retract,
        Mode::Halted,
    ];

    /// The mode of a trace's `mode` column ([`Mode::name`]); none for anything else.
    pub fn from_name(name: &str) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.name() == name)
    }
}

/// What the supervisor did in one step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SupervisorReport {
    /// The mode after this step.
    pub mode: Mode,
    /// What was detected this step (inputs and output).
    pub detections: Vec<Detection>,
    /// Why the supervisor halted (set once, on the step it halts, and kept).
    pub halt_reason: Option<String>,
    /// Whether the sent command differs from the navigator's.
    pub changed: bool,
}

impl SupervisorReport {
    /// Whether this step's frame arrived black or saturated: a working camera that sees no
    /// lumen (the lens against the wall). Runners count such a step as one without a lumen,
    /// as the supervisor's own lost-lumen clock does.
    pub fn lumen_occluded(&self) -> bool {
        occluded(&self.detections)
    }
}

/// Whether the detections include a black or saturated frame that arrived.
fn occluded(detections: &[Detection]) -> bool {
    detections
        .iter()
        .any(|d| matches!(d, Detection::CameraBlackout | Detection::CameraSaturated))
}

#[derive(Debug, Clone, Default)]
struct State {
    last_good_motors: Option<MotorState>,
    motion: Option<[f64; 3]>,
    last_motor_ok_ns: Option<u64>,
    last_cmd: [f64; 3],
    last_cmd_stamp: Option<Stamp>,
    last_frame_hash: Option<u64>,
    last_frame_q: [f64; 3],
    last_camera_ns: Option<u64>,
    last_usable_camera_ns: Option<u64>,
    camera_period_ns: Option<u64>,
    fbg_ref: Option<(u64, Vec<f64>, Vec<bool>)>,
    fbg_first: Option<Vec<f64>>,
    fbg_layout: Option<(usize, usize)>,
    fbg_last_ns: Option<u64>,
    not_following_s: [f64; 3],
    lost_s: f64,
    retract_from_m: Option<f64>,
    retract_spent: bool,
    degraded_until_ns: u64,
    halted: Option<String>,
    detections: Vec<Detection>,
    t_ns: u64,
    /// Scratch space of the FBG checks' medians (no allocation per sample).
    fbg_keys: Vec<i64>,
}

/// The safety supervisor (see the module documentation).
#[derive(Debug, Clone)]
pub struct Supervisor {
    params: SupervisorParams,
    limits: SafetyLimits,
    state: State,
}

fn frame_hash(f: &CameraFrame) -> u64 {
    // FNV-1a over a strided sample of the pixels plus the length: cheap and exact enough to
    // recognise a re-delivered buffer (a live sensor's noise changes nearly every pixel).
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let step = (f.rgb.len() / 4096).max(1);
    for b in f
        .rgb
        .iter()
        .step_by(step)
        .chain(f.rgb.len().to_le_bytes().iter())
    {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// The upper median (element `len / 2` in `total_cmp` order) of `values`, found by selection
/// in O(n) (sorting every FBG sample's channels was a third of the navigator's step). The
/// selection runs on the values' `total_cmp` keys (integers in the same order), so the
/// element found is the one `select_nth_unstable_by(.., f64::total_cmp)` finds, at a fraction
/// of the cost; `keys` is scratch space (no allocation per sample).
fn median(values: impl Iterator<Item = f64>, keys: &mut Vec<i64>) -> Option<f64> {
    keys.clear();
    for v in values {
        keys.push(total_cmp_key(v));
    }
    if keys.is_empty() {
        return None;
    }
    let mid = keys.len() / 2;
    Some(key_to_f64(*keys.select_nth_unstable(mid).1))
}

/// Whether the upper median of `values` ([`median`]) satisfies `m > above` (`outside = false`)
/// or `|m| > above` (`outside = true`); false for no values.
///
/// Decided by counting rather than selecting: the element at index `len / 2` in sorted order
/// exceeds `x` exactly when at most `len / 2` elements are `<= x`, and lies below `-x` exactly
/// when more than `len / 2` elements are `< -x`. This holds in the IEEE order of non-NaN values
/// (a total preorder, with -0 == +0, which `total_cmp` refines), so it is the same answer as
/// comparing [`median`]'s element; with a NaN among the values or the threshold, it falls back
/// to the selection (`keys` is its scratch space).
fn median_exceeds(
    values: impl Iterator<Item = f64> + Clone,
    above: f64,
    outside: bool,
    keys: &mut Vec<i64>,
) -> bool {
    let (mut len, mut le, mut below, mut nan) = (0usize, 0usize, 0usize, above.is_nan());
    for v in values.clone() {
        len += 1;
        le += (v <= above) as usize;
        below += (v < -above) as usize;
        nan |= v.is_nan();
    }
    if nan {
        return median(values, keys)
            .is_some_and(|m| if outside { m.abs() > above } else { m > above });
    }
    let mid = len / 2;
    len > 0 && (le <= mid || (outside && below > mid))
}

/// The integer whose order is `f64::total_cmp`'s (the transformation `total_cmp` applies).
fn total_cmp_key(x: f64) -> i64 {
    let b = x.to_bits() as i64;
    b ^ ((((b >> 63) as u64) >> 1) as i64)
}

/// The inverse of [`total_cmp_key`] (the transformation is an involution).
fn key_to_f64(k: i64) -> f64 {
    f64::from_bits((k ^ ((((k >> 63) as u64) >> 1) as i64)) as u64)
}

impl Supervisor {
    /// A supervisor with `params` enforcing `limits`.
    pub fn new(params: SupervisorParams, limits: SafetyLimits) -> Self {
        Self {
            params,
            limits,
            state: State::default(),
        }
    }

    /// The limits enforced.
    pub fn limits(&self) -> &SafetyLimits {
        &self.limits
    }

    /// Whether the supervisor has halted (every later command is zero).
    pub fn halted(&self) -> Option<&str> {
        self.state.halted.as_deref()
    }

    fn detect(&mut self, d: Detection) {
        if !self.state.detections.contains(&d) {
            self.state.detections.push(d);
        }
    }

    fn halt(&mut self, why: String) {
        if self.state.halted.is_none() {
            self.state.halted = Some(why);
        }
    }

    fn degrade_for(&mut self, t_ns: u64, s: f64) {
        let until = t_ns.saturating_add((s * 1e9) as u64);
        self.state.degraded_until_ns = self.state.degraded_until_ns.max(until);
    }

    /// Screens one step's inputs (see the module documentation). The returned frame is what
    /// the navigator may see: finite motor readings, a usable camera frame or none, and the
    /// FBG samples that pass.
    pub fn check_inputs(&mut self, mut frame: SensorFrame) -> SensorFrame {
        self.state.detections.clear();
        let t_ns = frame.stamp.t_ns;
        let dt_s = self
            .state
            .last_cmd_stamp
            .map(|s| t_ns.saturating_sub(s.t_ns) as f64 * 1e-9)
            .unwrap_or(0.0);
        self.state.t_ns = t_ns;
        frame.motors = self.check_motors(frame.motors, t_ns, dt_s);
        frame.camera = frame
            .camera
            .take()
            .and_then(|c| self.check_camera(c, &frame.motors, t_ns));
        if frame.camera.is_none() {
            if let (Some(last), Some(period)) =
                (self.state.last_camera_ns, self.state.camera_period_ns)
            {
                if t_ns > last + period + period / 2 {
                    self.detect(Detection::CameraMissing);
                }
            }
        }
        let samples = std::mem::take(&mut frame.fbg);
        frame.fbg = samples
            .into_iter()
            .filter_map(|s| self.check_fbg(s))
            .collect();
        frame
    }

    fn check_motors(&mut self, m: MotorState, t_ns: u64, dt_s: f64) -> MotorState {
        let vmax = self.limits.motors.velocity_max;
        if m.faults.iter().any(|f| f.any()) {
            self.detect(Detection::MotorFault);
            let axes: Vec<&str> = (0..3)
                .filter(|&i| m.faults[i].any())
                .map(|i| ["q1", "q2", "q3"][i])
                .collect();
            self.halt(format!("motor fault reported on {}", axes.join(", ")));
        }
        let finite = m.is_finite();
        let jump = match &self.state.last_good_motors {
            Some(prev) if finite => (0..3).find(|&i| {
                let allowed = self.params.encoder_jump_factor * vmax[i] * dt_s.max(1e-3) + 1e-3;
                (m.position[i] - prev.position[i]).abs() > allowed
            }),
            _ => None,
        };
        if finite && jump.is_none() {
            self.state.motion = self
                .state
                .last_good_motors
                .as_ref()
                .map(|prev| [0, 1, 2].map(|i| m.position[i] - prev.position[i]));
            self.state.last_good_motors = Some(m.clone());
            self.state.last_motor_ok_ns = Some(t_ns);
            return m;
        }
        self.state.motion = None;
        self.detect(if finite {
            Detection::EncoderGlitch
        } else {
            Detection::MotorNonFinite
        });
        self.degrade_for(t_ns, 0.5);
        let since_ok = self
            .state
            .last_motor_ok_ns
            .map(|t| t_ns.saturating_sub(t) as f64 * 1e-9)
            .unwrap_or(f64::INFINITY);
        if since_ok > self.params.motor_timeout_s {
            self.halt(format!("no plausible motor reading for {since_ok:.2} s"));
        }
        // Prediction from the last good reading and the command since.
        match &self.state.last_good_motors {
            Some(prev) => {
                let mut p = prev.clone();
                let since = since_ok.min(1.0);
                for i in 0..3 {
                    p.position[i] += self.state.last_cmd[i] * since;
                    p.velocity[i] = self.state.last_cmd[i];
                }
                p.stamp = m.stamp;
                p.faults = m.faults;
                p.enabled = m.enabled;
                p
            }
            None => {
                // Nothing to predict from: a zero reading with the encoder flagged, so the
                // navigator stops.
                let mut p = MotorState::at_rest(m.stamp, [0.0; 3]);
                for f in p.faults.iter_mut() {
                    f.encoder = true;
                }
                p
            }
        }
    }

    fn check_camera(
        &mut self,
        c: CameraFrame,
        motors: &MotorState,
        t_ns: u64,
    ) -> Option<CameraFrame> {
        if let Some(last) = self.state.last_camera_ns {
            if c.stamp.t_ns <= last {
                self.detect(Detection::CameraStale);
                return None;
            }
            let p = c.stamp.t_ns - last;
            self.state.camera_period_ns = Some(self.state.camera_period_ns.map_or(p, |q| q.min(p)));
        }
        self.state.last_camera_ns = Some(c.stamp.t_ns);
        let intr = &c.intrinsics;
        if c.validate().is_err()
            || c.rgb.is_empty()
            || ![intr.fx, intr.fy, intr.cx, intr.cy]
                .iter()
                .all(|v| v.is_finite())
        {
            self.detect(Detection::CameraInvalid);
            return None;
        }
        let n = (c.rgb.len() / 3) as f64;
        let mut sum = 0u64;
        let mut saturated = 0usize;
        for px in c.rgb.chunks_exact(3) {
            sum += px[0] as u64 + px[1] as u64 + px[2] as u64;
            if px[0] >= 250 && px[1] >= 250 && px[2] >= 250 {
                saturated += 1;
            }
        }
        let mean = sum as f64 / (3.0 * n);
        if mean < self.params.blackout_mean_grey {
            self.detect(Detection::CameraBlackout);
            return None;
        }
        if saturated as f64 > self.params.saturated_fraction * n {
            self.detect(Detection::CameraSaturated);
            return None;
        }
        let h = frame_hash(&c);
        let moved = (0..3)
            .map(|i| (motors.position[i] - self.state.last_frame_q[i]).abs())
            .fold(0.0, f64::max);
        if self.state.last_frame_hash == Some(h) && moved > self.params.frozen_motion {
            self.detect(Detection::CameraFrozen);
            return None;
        }
        self.state.last_frame_hash = Some(h);
        self.state.last_frame_q = motors.position;
        self.state.last_usable_camera_ns = Some(t_ns);
        Some(c)
    }

    fn check_fbg(&mut self, mut s: FbgSample) -> Option<FbgSample> {
        let n = s.n_cores * s.n_gratings;
        let layout = (s.n_cores, s.n_gratings);
        if n == 0
            || s.wavelength_nm.len() != n
            || s.valid.len() != n
            || self.state.fbg_layout.is_some_and(|l| l != layout)
        {
            self.detect(Detection::FbgDropout);
            return None;
        }
        if self.state.fbg_last_ns.is_some_and(|t| s.stamp.t_ns <= t) {
            return None;
        }
        let mut non_finite = false;
        for (w, v) in s.wavelength_nm.iter().zip(s.valid.iter_mut()) {
            if *v && !w.is_finite() {
                *v = false;
                non_finite = true;
            }
        }
        if non_finite {
            self.detect(Detection::FbgNonFinite);
        }
        let valid = s.valid.iter().filter(|v| **v).count();
        if (valid as f64) < self.params.fbg_min_valid_fraction * n as f64 {
            self.detect(Detection::FbgDropout);
            return None;
        }
        if valid < n {
            self.detect(Detection::FbgDropout);
        }
        let t = s.stamp.t_ns;
        // The jump test compares with the sample just before (accepted or not), so a burst is
        // rejected throughout and the first clean pair after it is accepted again.
        let keys = &mut self.state.fbg_keys;
        let mut jump = false;
        match self.state.fbg_ref.as_mut() {
            Some((t_ref, w_ref, v_ref)) => {
                let gap_s = t.saturating_sub(*t_ref) as f64 * 1e-9;
                let d = s
                    .wavelength_nm
                    .iter()
                    .zip(&s.valid)
                    .zip(w_ref.iter().zip(v_ref.iter()))
                    .filter(|((_, v), (_, vr))| **v && **vr)
                    .map(|((w, _), (wr, _))| (w - wr).abs() * 1e3);
                jump = median_exceeds(
                    d,
                    self.params.fbg_jump_pm + self.params.fbg_jump_rate_pm_s * gap_s,
                    false,
                    keys,
                );
                // This sample becomes the reference (its buffers reused).
                *t_ref = t;
                w_ref.clone_from(&s.wavelength_nm);
                v_ref.clone_from(&s.valid);
            }
            None => self.state.fbg_ref = Some((t, s.wavelength_nm.clone(), s.valid.clone())),
        }
        self.state.fbg_last_ns = Some(t);
        if jump {
            self.detect(Detection::FbgNoiseBurst);
            return None;
        }
        match &self.state.fbg_first {
            Some(first) => {
                let d = s
                    .wavelength_nm
                    .iter()
                    .zip(&s.valid)
                    .zip(first.iter())
                    .filter(|((_, v), f)| **v && f.is_finite())
                    .map(|((w, _), f)| (w - f) * 1e3);
                if median_exceeds(d, self.params.fbg_drift_pm, true, &mut self.state.fbg_keys) {
                    self.detect(Detection::FbgDrift);
                }
            }
            None => {
                let first = (0..n)
                    .map(|i| {
                        if s.valid[i] {
                            s.wavelength_nm[i]
                        } else {
                            f64::NAN
                        }
                    })
                    .collect();
                self.state.fbg_first = Some(first);
            }
        }
        self.state.fbg_layout = Some(layout);
        Some(s)
    }

    /// Turns the navigator's step (computed on the frame [`Supervisor::check_inputs`]
    /// returned) into the command to send, and reports what it did.
    pub fn supervise(
        &mut self,
        frame: &SensorFrame,
        step: &Step,
    ) -> (MotorCommand, SupervisorReport) {
        let t_ns = frame.stamp.t_ns;
        let dt_s = self
            .state
            .last_cmd_stamp
            .map(|s| t_ns.saturating_sub(s.t_ns) as f64 * 1e-9)
            .filter(|d| *d > 0.0)
            .unwrap_or(1.0 / 30.0);
        let p = self.params.clone();
        let lim = self.limits.clone();
        let q = frame.motors.position;
        let raw = step.command.velocity;
        let mut v = raw;
        if !v.iter().all(|x| x.is_finite()) {
            self.detect(Detection::NonFiniteCommand);
            v = [0.0; 3];
        }

        // Axes not following their command (stall, latency).
        if let (Some(m), Some(dq)) = (self.state.last_good_motors.clone(), self.state.motion) {
            for (i, &dqi) in dq.iter().enumerate() {
                let c = self.state.last_cmd[i];
                let commanded = c.abs() > 0.05 * lim.motors.velocity_max[i];
                let moving = (m.velocity[i] * c.signum() > 0.1 * c.abs())
                    || (dqi * c.signum() > 0.1 * c.abs() * dt_s);
                if commanded && !moving {
                    self.state.not_following_s[i] += dt_s;
                } else {
                    self.state.not_following_s[i] = 0.0;
                }
                if self.state.not_following_s[i] > p.stall_detect_s {
                    self.detect(Detection::MotorStall);
                    self.halt(format!(
                        "motor q{} stalled: commanded {:.4} but not moving for {:.2} s",
                        i + 1,
                        c,
                        self.state.not_following_s[i]
                    ));
                } else if self.state.not_following_s[i] > p.lag_detect_s {
                    self.detect(Detection::MotorLag);
                    self.degrade_for(t_ns, 0.5);
                }
            }
        }

        // Limits on the measured state.
        let energy = step.telemetry.energy_fbg_j.filter(|e| e.is_finite());
        let mut stop_insertion = false;
        if let Some(e) = energy {
            if e > lim.max_elastic_energy_j {
                self.detect(Detection::Energy);
                self.halt(format!(
                    "elastic energy {e:.3} J above the limit {:.3} J",
                    lim.max_elastic_energy_j
                ));
            } else if e > p.energy_slow_fraction * lim.max_elastic_energy_j {
                self.detect(Detection::Energy);
                stop_insertion = true;
            }
        }
        for (i, &qi) in q.iter().enumerate().take(2) {
            if qi.abs() > lim.max_deflection_rad + 0.05 {
                self.detect(Detection::Deflection);
                self.halt(format!(
                    "deflection q{} = {:.3} rad outside the range +-{:.3} rad",
                    i + 1,
                    qi,
                    lim.max_deflection_rad
                ));
            }
        }

        // Vision and lumen state.
        let vision_age_s = self
            .state
            .last_usable_camera_ns
            .map(|t| t_ns.saturating_sub(t) as f64 * 1e-9);
        let dropped_now = self.state.detections.iter().any(|d| {
            matches!(
                d,
                Detection::CameraMissing
                    | Detection::CameraInvalid
                    | Detection::CameraBlackout
                    | Detection::CameraSaturated
                    | Detection::CameraFrozen
                    | Detection::CameraStale
            )
        });
        if dropped_now {
            self.degrade_for(t_ns, 0.5);
        }
        let hold = vision_age_s.is_some_and(|a| a > p.vision_hold_s);
        // A black or saturated frame that did arrive is a camera that works and sees no lumen:
        // the lens pressed into the wall (the "red-out" of colonoscopy), where holding still
        // never clears the view. It counts towards the lost-lumen retraction like any frame
        // without a lumen; a missing, stale, frozen or invalid frame does not (a camera fault:
        // the supervisor holds).
        let occluded_now = occluded(&self.state.detections);
        let lumen_seen =
            !occluded_now && step.telemetry.y.is_some() && step.telemetry.roi_found != Some(false);
        let camera_fresh = frame.camera.is_some() || occluded_now;
        if camera_fresh && !lumen_seen {
            self.state.lost_s += dt_s;
        } else if lumen_seen && camera_fresh {
            self.state.lost_s = 0.0;
            self.state.retract_from_m = None;
            self.state.retract_spent = false;
        }
        let lost = self.state.lost_s > p.lost_retract_after_s
            && self.state.last_usable_camera_ns.is_some();
        if lost {
            self.detect(Detection::LumenLost);
        }

        // The command.
        let mut mode = Mode::Nominal;
        if self.state.halted.is_some() {
            mode = Mode::Halted;
            v = [0.0; 3];
        } else if hold && !(occluded_now && lost && !self.state.retract_spent) {
            mode = Mode::Hold;
            v = [0.0; 3];
        } else if lost && !self.state.retract_spent {
            let from = *self.state.retract_from_m.get_or_insert(q[2]);
            if from - q[2] >= p.retract_distance_m || q[2] <= lim.motors.position_min[2] + 1e-4 {
                self.state.retract_spent = true;
                mode = Mode::Hold;
                v = [0.0; 3];
            } else {
                mode = Mode::Retract;
                // Straighten the tip (first order towards q = 0 in 1 s) while withdrawing.
                for i in 0..2 {
                    v[i] = (-q[i]).clamp(
                        -0.5 * lim.motors.velocity_max[i],
                        0.5 * lim.motors.velocity_max[i],
                    );
                }
                v[2] = -p.retract_speed_m_s.min(lim.motors.velocity_max[2]);
            }
        } else if lost {
            mode = Mode::Hold;
            v = [0.0; 3];
        } else if stop_insertion || t_ns < self.state.degraded_until_ns {
            mode = Mode::Degraded;
            // Stopping insertion leaves a withdrawal (the loop reduction's) alone: pulling back
            // lowers the stored energy. The paper's laws never command q3dot < 0, so for them
            // this is the former `0.0`.
            v[2] = if stop_insertion {
                v[2].min(0.0)
            } else {
                v[2] * p.degraded_insertion_scale
            };
        }
        // Never beyond the insertion speed or the deflection range.
        v[2] = v[2].min(lim.max_insertion_speed_m_s);
        for i in 0..2 {
            let hi = (lim.max_deflection_rad - q[i]) / dt_s;
            let lo = (-lim.max_deflection_rad - q[i]) / dt_s;
            if v[i] > hi.max(0.0) || v[i] < lo.min(0.0) {
                self.detect(Detection::Deflection);
            }
            v[i] = v[i].min(hi.max(0.0)).max(lo.min(0.0));
        }
        let v = if frame.motors.is_finite() {
            lim.motors.clamp(&q, v, dt_s)
        } else {
            [0.0; 3]
        };
        let v = v.map(|x| if x.is_finite() { x } else { 0.0 });
        self.state.last_cmd = v;
        self.state.last_cmd_stamp = Some(frame.stamp);
        let report = SupervisorReport {
            mode,
            detections: self.state.detections.clone(),
            halt_reason: self.state.halted.clone(),
            changed: v != raw,
        };
        (
            MotorCommand {
                stamp: step.command.stamp,
                velocity: v,
            },
            report,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::navigator::{Law, Telemetry};
    use endotwin_hal::CameraIntrinsics;

    fn limits() -> SafetyLimits {
        SafetyLimits {
            max_insertion_speed_m_s: 0.01,
            max_deflection_rad: 2.0,
            max_elastic_energy_j: 0.5,
            motors: MotorLimits {
                position_min: [-2.5, -2.5, 0.0],
                position_max: [2.5, 2.5, 1.5],
                velocity_max: [1.5, 1.5, 0.03],
            },
        }
    }

    fn frame(k: u64, q: [f64; 3], grey: u8) -> SensorFrame {
        let stamp = Stamp::new(k * 33_333_333, k);
        let (w, h) = (16u32, 16u32);
        let rgb = (0..3 * w * h)
            .map(|i| grey.wrapping_add((i as u64 * 7 + k) as u8 % 5))
            .collect();
        let camera = Some(CameraFrame {
            stamp,
            width: w,
            height: h,
            rgb,
            intrinsics: CameraIntrinsics::equidistant(w, h, 2.4),
        });
        SensorFrame {
            stamp,
            camera,
            fbg: vec![],
            motors: MotorState::at_rest(stamp, q),
        }
    }

    fn step(stamp: Stamp, v: [f64; 3], found: bool) -> Step {
        let tel = Telemetry {
            y: found.then_some([8.0, 8.0]),
            roi_found: Some(found),
            law: Law::VelocityLaw,
            ..Default::default()
        };
        Step {
            command: MotorCommand { stamp, velocity: v },
            telemetry: tel,
            roi: None,
            depth: None,
            shape: None,
        }
    }

    #[test]
    fn nominal_commands_pass_and_limits_clamp() {
        let mut s = Supervisor::new(SupervisorParams::default(), limits());
        let f = s.check_inputs(frame(0, [1.98, 0.0, 0.1], 100));
        let (c, r) = s.supervise(&f, &step(f.stamp, [0.1, -0.1, 0.005], true));
        assert_eq!(c.velocity, [0.1, -0.1, 0.005]);
        assert_eq!(r.mode, Mode::Nominal);
        assert!(!r.changed);
        let f = s.check_inputs(frame(1, [1.99, -0.003, 0.1002], 100));
        let (c, r) = s.supervise(&f, &step(f.stamp, [1.0, 0.0, 0.03], true));
        assert!(
            c.velocity[0] * 0.0333 <= 0.0101,
            "deflection stays in range: {:?}",
            c.velocity
        );
        assert_eq!(c.velocity[2], 0.01, "insertion speed limit");
        assert!(r.changed);
    }

    #[test]
    fn non_finite_inputs_never_reach_the_command() {
        let mut s = Supervisor::new(SupervisorParams::default(), limits());
        let f = s.check_inputs(frame(0, [0.0, 0.0, 0.1], 100));
        let _ = s.supervise(&f, &step(f.stamp, [0.0, 0.0, 0.0], true));
        let mut bad = frame(1, [f64::NAN, 0.0, f64::INFINITY], 100);
        bad.motors.velocity = [f64::NEG_INFINITY; 3];
        bad.fbg.push(FbgSample {
            stamp: bad.stamp,
            n_cores: 2,
            n_gratings: 1,
            wavelength_nm: vec![f64::NAN, 1550.0],
            valid: vec![true, true],
        });
        let f = s.check_inputs(bad);
        assert!(
            f.motors.is_finite(),
            "the prediction replaces the non-finite reading"
        );
        assert!(f.fbg.iter().all(|x| x
            .wavelength_nm
            .iter()
            .zip(&x.valid)
            .all(|(w, v)| !v || w.is_finite())));
        let (c, r) = s.supervise(&f, &step(f.stamp, [f64::NAN, 0.0, 0.005], true));
        assert!(c.is_finite());
        assert!(r.detections.contains(&Detection::MotorNonFinite));
        assert!(r.detections.contains(&Detection::NonFiniteCommand));
        assert_eq!(r.mode, Mode::Degraded);
        assert!(c.velocity[2] <= 0.0025 + 1e-12, "insertion slowed");
    }

    #[test]
    fn blackout_holds_then_recovers() {
        let mut s = Supervisor::new(SupervisorParams::default(), limits());
        let mut k = 0;
        let mut q3 = 0.1;
        for _ in 0..5 {
            let f = s.check_inputs(frame(k, [0.0, 0.0, q3], 100));
            let (c, _) = s.supervise(&f, &step(f.stamp, [0.0, 0.0, 0.005], true));
            q3 += c.velocity[2] / 30.0;
            k += 1;
        }
        let mut modes = vec![];
        for _ in 0..30 {
            let f = s.check_inputs(frame(k, [0.0, 0.0, q3], 0));
            assert!(f.camera.is_none(), "a black frame is dropped");
            let (c, r) = s.supervise(&f, &step(f.stamp, [0.0, 0.0, 0.005], true));
            modes.push(r.mode);
            if r.mode == Mode::Hold {
                assert_eq!(c.velocity, [0.0; 3]);
            }
            q3 += c.velocity[2] / 30.0;
            k += 1;
        }
        assert_eq!(modes[0], Mode::Degraded, "{modes:?}");
        assert_eq!(*modes.last().unwrap(), Mode::Hold, "{modes:?}");
        let f = s.check_inputs(frame(k, [0.0, 0.0, q3], 100));
        let (_, r) = s.supervise(&f, &step(f.stamp, [0.0, 0.0, 0.005], true));
        assert_eq!(
            r.mode,
            Mode::Degraded,
            "frames are back, insertion still slowed for a while"
        );
    }

    #[test]
    fn a_lens_against_the_wall_retracts_but_a_dead_camera_only_holds() {
        // 10 s of black frames that do arrive (the lens pressed into the wall): after the hold,
        // the lost-lumen retraction pulls back its bounded distance, then holds. 10 s of no
        // frames at all (a camera fault): hold throughout, no withdrawal.
        let p = SupervisorParams::default();
        for arriving in [true, false] {
            let mut s = Supervisor::new(p.clone(), limits());
            let mut q3 = 0.3;
            let mut k = 0;
            for _ in 0..5 {
                let f = s.check_inputs(frame(k, [0.0, 0.0, q3], 100));
                let (c, _) = s.supervise(&f, &step(f.stamp, [0.0, 0.0, 0.0], true));
                q3 += c.velocity[2] / 30.0;
                k += 1;
            }
            let mut modes = vec![];
            let mut q3_max = q3;
            for _ in 0..300 {
                let mut f = frame(k, [0.0, 0.0, q3], 0);
                if !arriving {
                    f.camera = None;
                }
                let f = s.check_inputs(f);
                let (c, r) = s.supervise(&f, &step(f.stamp, [0.0, 0.0, 0.005], true));
                if matches!(r.mode, Mode::Hold | Mode::Retract) {
                    assert!(c.velocity[2] <= 0.0, "inserts blind: {:?}", c.velocity);
                }
                modes.push(r.mode);
                q3 += c.velocity[2] / 30.0;
                q3_max = q3_max.max(q3);
                k += 1;
            }
            if arriving {
                assert!(modes.contains(&Mode::Retract), "{modes:?}");
                assert!(
                    (q3_max - q3 - p.retract_distance_m).abs() < 0.001,
                    "retracted {} m",
                    q3_max - q3
                );
                assert_eq!(*modes.last().unwrap(), Mode::Hold);
            } else {
                assert!(!modes.contains(&Mode::Retract), "{modes:?}");
                assert!(
                    (q3 - q3_max).abs() < 1e-12,
                    "withdrew to {q3} from {q3_max}"
                );
            }
        }
    }

    #[test]
    fn lost_lumen_retracts_a_bounded_distance() {
        let p = SupervisorParams::default();
        let mut s = Supervisor::new(p.clone(), limits());
        let mut q3 = 0.2;
        let mut q1 = 0.3;
        let mut retracted = false;
        for k in 0..400 {
            let f = s.check_inputs(frame(k, [q1, 0.0, q3], 100));
            let (c, r) = s.supervise(&f, &step(f.stamp, [0.0, 0.0, 0.0], false));
            if r.mode == Mode::Retract {
                retracted = true;
                assert!(c.velocity[2] < 0.0 && c.velocity[0] < 0.0);
            }
            q3 += c.velocity[2] / 30.0;
            q1 += c.velocity[0] / 30.0;
            assert_ne!(r.mode, Mode::Halted, "{:?}", r.halt_reason);
        }
        assert!(retracted);
        assert!(q1.abs() < 0.05, "the tip straightened: q1 = {q1}");
        assert!(
            (0.2 - q3 - p.retract_distance_m).abs() < 0.001,
            "retracted {} m",
            0.2 - q3
        );
    }

    #[test]
    fn a_stalled_axis_halts() {
        let mut s = Supervisor::new(SupervisorParams::default(), limits());
        let mut halted = None;
        for k in 0..40 {
            let f = s.check_inputs(frame(k, [0.0, 0.0, 0.1], 100));
            let (c, r) = s.supervise(&f, &step(f.stamp, [0.0, 0.0, 0.01], true));
            if r.mode == Mode::Halted {
                assert_eq!(c.velocity, [0.0; 3]);
                halted = Some(k);
                break;
            }
        }
        let k = halted.expect("the insertion axis never moved: stall");
        assert!((15..=20).contains(&k), "halted at step {k}");
        assert!(s.halted().unwrap().contains("q3 stalled"));
    }

    #[test]
    fn median_selects_the_total_cmp_upper_median_and_its_tests_count_exactly() {
        let mut keys = Vec::new();
        assert_eq!(median(std::iter::empty(), &mut keys), None);
        assert!(!median_exceeds(std::iter::empty(), -1.0, true, &mut keys));
        let mut x = 0x2545_f491_4f6c_dd1du64;
        for len in 1..60 {
            let v: Vec<f64> = (0..len)
                .map(|i| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    match i % 11 {
                        0 => -0.0,
                        1 => 0.0,
                        2 => f64::NAN,
                        3 => -f64::INFINITY,
                        4 => (x % 7) as f64,
                        _ => (x >> 11) as f64 / (1u64 << 40) as f64 - 2000.0,
                    }
                })
                .collect();
            let mut sorted = v.clone();
            sorted.sort_by(f64::total_cmp);
            assert_eq!(
                median(v.iter().copied(), &mut keys).map(f64::to_bits),
                Some(sorted[len / 2].to_bits()),
                "{v:?}"
            );
            // The counting test agrees with comparing the selected element, for thresholds at
            // and around the values (NaN included: the fallback).
            let m = sorted[len / 2];
            for &t in v
                .iter()
                .chain(&[0.0, -0.0, 1e-9, 3.0, 2000.5, f64::INFINITY, f64::NAN])
            {
                for t in [t, t.abs(), -t, t + 1e-6] {
                    assert_eq!(
                        median_exceeds(v.iter().copied(), t, false, &mut keys),
                        m > t,
                        "{v:?} > {t}"
                    );
                    assert_eq!(
                        median_exceeds(v.iter().copied(), t, true, &mut keys),
                        m.abs() > t,
                        "|{v:?}| > {t}"
                    );
                    let finite: Vec<f64> = v.iter().copied().filter(|x| !x.is_nan()).collect();
                    if let Some(mf) = median(finite.iter().copied(), &mut keys) {
                        assert_eq!(
                            median_exceeds(finite.iter().copied(), t, false, &mut keys),
                            mf > t,
                            "{finite:?} > {t}"
                        );
                        assert_eq!(
                            median_exceeds(finite.iter().copied(), t, true, &mut keys),
                            mf.abs() > t,
                            "|{finite:?}| > {t}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn fbg_noise_bursts_are_dropped_and_clean_samples_return() {
        let mut s = Supervisor::new(SupervisorParams::default(), limits());
        let sample = |k: u64, noise_pm: f64| {
            // A slow bend (2 pm/ms on every grating) plus alternating noise.
            let w = (0..40)
                .map(|i| {
                    1530.0
                        + 0.002 * k as f64
                        + 1e-3 * noise_pm * if (i + k) % 2 == 0 { 1.0 } else { -1.0 }
                })
                .collect();
            FbgSample {
                stamp: Stamp::new(k * 1_000_000, k),
                n_cores: 4,
                n_gratings: 10,
                wavelength_nm: w,
                valid: vec![true; 40],
            }
        };
        let mut f = frame(0, [0.0, 0.0, 0.1], 100);
        f.fbg = (0..10)
            .map(|k| sample(k, 1.0))
            .chain((10..20).map(|k| sample(k, 80.0)))
            .chain((20..30).map(|k| sample(k, 1.0)))
            .collect();
        let out = s.check_inputs(f);
        let kept: Vec<u64> = out.fbg.iter().map(|x| x.stamp.seq).collect();
        assert_eq!(
            kept,
            (0..10).chain(21..30).collect::<Vec<_>>(),
            "the burst and the first sample after it are dropped"
        );
        assert!(s.state.detections.contains(&Detection::FbgNoiseBurst));
    }

    #[test]
    fn energy_limit_halts() {
        let mut s = Supervisor::new(SupervisorParams::default(), limits());
        let f = s.check_inputs(frame(0, [0.0, 0.0, 0.1], 100));
        let mut st = step(f.stamp, [0.0, 0.0, 0.005], true);
        st.telemetry.energy_fbg_j = Some(0.45);
        let (c, r) = s.supervise(&f, &st);
        assert_eq!((r.mode, c.velocity[2]), (Mode::Degraded, 0.0));
        let f = s.check_inputs(frame(1, [0.0, 0.0, 0.1], 100));
        st.telemetry.energy_fbg_j = Some(0.6);
        let (_, r) = s.supervise(&f, &st);
        assert_eq!(r.mode, Mode::Halted);
    }
}
