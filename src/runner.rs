//! The deterministic runner: a fixed-step loop over any [`Plant`] (the twin or the robot).
//!
//! Each control period (1 / camera.fps, in integer nanoseconds):
//! 1. `plant.advance_to(t)`: the twin simulates up to `t`; the robot waits for its clock;
//! 2. read: motor state, camera frame, FBG sample → one [`SensorFrame`];
//! 3. update: [`Navigator::step`];
//! 4. supervise: the command is checked (finite, within the motor limits) and clamped;
//! 5. write: `plant.command(...)`;
//! 6. observe: the caller's observer records the step and may end the run.
//!
//! Nothing in the loop reads the wall clock: time is `k * period_ns`.

use endotwin_controller::{Navigator, Step};
use endotwin_hal::{Camera, DeviceError, ErrorKind, FbgInterrogator, MotorCommand, MotorLimits, Motors, SensorFrame, Stamp};
use thiserror::Error;

/// A plant the runner can drive: it has the three devices and a notion of time.
pub trait Plant: Camera + FbgInterrogator + Motors {
    /// Brings the plant to time `t` (the twin integrates its physics; the robot waits).
    fn advance_to(&mut self, t: Stamp) -> Result<(), PlantError>;
}

/// A failure of the plant itself (not of one device).
#[derive(Debug, Error)]
#[error("plant: {0}")]
pub struct PlantError(pub String);

/// Why a run stopped with an error.
#[derive(Debug, Error)]
pub enum RunError {
    /// A device failed in a way the loop cannot ride through.
    #[error("device {device} failed ({kind:?}): {message}")]
    Device {
        /// The device name.
        device: String,
        /// Its error class.
        kind: ErrorKind,
        /// The message.
        message: String,
    },
    /// The plant failed.
    #[error(transparent)]
    Plant(#[from] PlantError),
}

fn device_err<E: DeviceError>(e: E) -> RunError {
    RunError::Device { device: e.device().to_string(), kind: e.kind(), message: e.to_string() }
}

/// What the observer tells the loop after each step.
#[derive(Debug, Clone, PartialEq)]
pub enum Flow {
    /// Keep going.
    Continue,
    /// Stop: the run ended (success or failure), with a reason for the record.
    Stop {
        /// Whether the run reached its goal.
        success: bool,
        /// Why it ended.
        reason: String,
    },
}

/// One step as the observer sees it.
pub struct StepRecord<'a> {
    /// Step index.
    pub k: u64,
    /// What the controller saw.
    pub frame: &'a SensorFrame,
    /// What the controller returned.
    pub step: &'a Step,
    /// The command actually sent after supervision.
    pub sent: &'a MotorCommand,
    /// Whether supervision had to change the controller's command (a limit or a NaN).
    pub supervised: bool,
}

/// Summary of a finished loop.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopSummary {
    /// Steps run.
    pub steps: u64,
    /// Simulated (or robot) time at the end, in nanoseconds.
    pub end_ns: u64,
    /// Whether the goal was reached.
    pub success: bool,
    /// Why the run ended.
    pub reason: String,
    /// Commands the supervisor had to change (should be 0).
    pub supervised_commands: u64,
}

/// Loop settings.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    /// Control period, in nanoseconds.
    pub period_ns: u64,
    /// Time limit, in nanoseconds.
    pub time_limit_ns: u64,
    /// Motor limits the supervisor enforces.
    pub limits: MotorLimits,
}

/// Runs the loop until the observer stops it or the time limit passes. The motors are halted
/// at the end in every case (success, failure, error).
pub fn run_loop<P: Plant>(
    plant: &mut P,
    navigator: &mut Navigator,
    cfg: &LoopConfig,
    mut observe: impl FnMut(&mut P, &StepRecord<'_>) -> Flow,
) -> Result<LoopSummary, RunError> {
    let result = run_inner(plant, navigator, cfg, &mut observe);
    let halted = Motors::halt(plant).map_err(device_err);
    let summary = result?;
    halted?;
    Ok(summary)
}

fn run_inner<P: Plant>(
    plant: &mut P,
    navigator: &mut Navigator,
    cfg: &LoopConfig,
    observe: &mut impl FnMut(&mut P, &StepRecord<'_>) -> Flow,
) -> Result<LoopSummary, RunError> {
    let period_s = cfg.period_ns as f64 * 1e-9;
    let mut supervised_commands = 0;
    let mut k: u64 = 0;
    loop {
        let t_ns = k * cfg.period_ns;
        if t_ns > cfg.time_limit_ns {
            return Ok(LoopSummary { steps: k, end_ns: t_ns, success: false, reason: "time limit reached".into(), supervised_commands });
        }
        let stamp = Stamp::new(t_ns, k);
        plant.advance_to(stamp)?;
        let motors = Motors::state(plant).map_err(device_err)?;
        let camera = Camera::grab(plant, stamp).map_err(device_err)?;
        let fbg = FbgInterrogator::read(plant, stamp).map_err(device_err)?;
        let frame = SensorFrame { stamp, camera, fbg, motors };
        let step = navigator.step(&frame);
        let safe = if frame.motors.is_finite() {
            cfg.limits.clamp(&frame.motors.position, step.command.velocity, period_s)
        } else {
            [0.0; 3]
        };
        let supervised = safe != step.command.velocity;
        if supervised {
            supervised_commands += 1;
        }
        let sent = MotorCommand { stamp, velocity: safe };
        Motors::command(plant, &sent).map_err(device_err)?;
        let flow = observe(plant, &StepRecord { k, frame: &frame, step: &step, sent: &sent, supervised });
        k += 1;
        if let Flow::Stop { success, reason } = flow {
            return Ok(LoopSummary { steps: k, end_ns: t_ns, success, reason, supervised_commands });
        }
    }
}
