//! `endotwin robot`: the same [`Navigator`] through the same [`run_loop`] on the physical
//! robot (or on `endotwin emulate`), on a real monotonic clock.
//!
//! * [`RobotPlant`] binds the drivers (Hyperion FBG, Dynamixel motors, MJPEG or V4L2 camera)
//!   and implements [`Plant`]: `advance_to` sleeps until the step's deadline on
//!   [`Instant`] and monitors overruns. Policy: a step that starts more than
//!   `clock.overrun_tolerance_s` late is an overrun; `stop_insertion_after_overruns`
//!   consecutive ones stop the insertion until a step is on time again;
//!   `halt_after_overruns` consecutive ones halt the session. A step more than one period
//!   late re-anchors the clock (no burst of catch-up steps; the slip is reported).
//! * Safety: the controller's own supervisor (`endotwin_controller::supervisor`, configured by
//!   `[safety]` and `[safety.supervisor]` of robot.toml exactly as in a scenario) screens every
//!   input and command; on top of it this session's checks: FBG elastic energy and lost-lumen
//!   limits that first stop insertion and then halt; halts on a motor fault, a position beyond
//!   its limit, and an FBG stream that went silent.
//! * A clean stop on SIGINT / SIGTERM: the loop ends, the runner halts the motors, and the
//!   trace and metrics are written.
//! * `trace.csv` and `metrics.json` without truth columns (the robot has no ground truth).
//! * Recording: [`SessionRecorder`] is the hook for the rerun recording (src/record.rs); it
//!   sees every step and the command actually sent.
//!
//! On the robot only real depth estimators are valid: `shading` (classical, in the
//! controller) or `vden` (the ONNX network). There is no oracle.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use endotwin_controller::fbg::FbgShapeSensor;
use endotwin_controller::shading_depth::ShadingDepth;
use endotwin_controller::{DepthEstimator, Navigator};
use endotwin_hal::drivers::dynamixel::{
    addr, DynamixelConfig, DynamixelMotors, FdTransport, Units,
};
use endotwin_hal::drivers::hyperion::{HyperionFbg, HyperionFbgStream};
use endotwin_hal::drivers::mjpeg::MjpegCamera;
use endotwin_hal::{
    Camera, CameraFrame, DeviceError, ErrorKind, FbgCalibration, FbgInterrogator, FbgSample,
    MotorCommand, MotorState, Motors, Stamp,
};
use serde::Serialize;

use crate::hardware::{parse_http_url, CameraKind, FbgMode};
use crate::metrics::{Stat, TelemetryStats};
use crate::robot_config::RobotConfig;
use crate::runner::{run_loop_supervised, Flow, LoopConfig, Plant, PlantError, StepRecord};
use crate::scenario::DepthSource;

/// A device error of the robot plant: the driver's kind, device name and message.
#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub struct RobotDeviceError {
    kind: ErrorKind,
    device: String,
    message: String,
}

impl RobotDeviceError {
    fn from<E: DeviceError>(e: E) -> Self {
        Self {
            kind: e.kind(),
            device: e.device().to_string(),
            message: e.to_string(),
        }
    }
}

impl DeviceError for RobotDeviceError {
    fn kind(&self) -> ErrorKind {
        self.kind
    }
    fn device(&self) -> &str {
        &self.device
    }
}

enum FbgDriver {
    Stream(HyperionFbgStream),
    Poll(HyperionFbg),
}

enum CameraDriver {
    Mjpeg(MjpegCamera),
    #[cfg(feature = "v4l2")]
    V4l2(endotwin_hal::drivers::v4l2::V4l2Camera),
}

/// Why insertion is currently stopped (each flag set and cleared by its own supervisor).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InsertionInhibit {
    /// Consecutive overruns.
    pub overrun: bool,
    /// FBG elastic energy above the stop-insertion limit.
    pub energy: bool,
    /// Lumen lost for too long.
    pub lumen: bool,
}

impl InsertionInhibit {
    /// Whether any supervisor stops insertion.
    pub fn any(&self) -> bool {
        self.overrun || self.energy || self.lumen
    }
}

/// Counters of the real-time clock.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ClockStats {
    /// Steps that started more than the tolerance late.
    pub overruns: u64,
    /// Longest run of consecutive overruns.
    pub max_consecutive_overruns: u32,
    /// Largest lateness of a step start, in ms (wall clock).
    pub max_late_ms: f64,
    /// Lateness of step starts, in ms (wall clock).
    pub late_ms: Stat,
    /// Times the clock was re-anchored after a step more than one period late.
    pub slips: u64,
    /// Wall-clock time spent waiting for a frame after the deadline (camera sync), in ms.
    pub sync_wait_ms: Stat,
    /// Steps whose camera-sync wait ended without a new frame.
    pub sync_misses: u64,
    /// Total wall-clock time lost to re-anchoring, in s.
    pub slip_s: f64,
}

/// The physical robot as a [`Plant`].
pub struct RobotPlant {
    motors: DynamixelMotors<FdTransport>,
    fbg: FbgDriver,
    camera: CameraDriver,
    epoch: Instant,
    time_scale: f64,
    period: Duration,
    tolerance: Duration,
    stop_insertion_after: u32,
    halt_after: u32,
    consecutive: u32,
    /// The clock's counters.
    pub clock: ClockStats,
    /// Lateness of the current step, ms.
    pub late_ms: f64,
    /// Insertion supervisors' state.
    pub inhibit: InsertionInhibit,
    max_insertion_speed: f64,
    /// The command actually sent in the last step (after the supervisor).
    pub last_sent: [f64; 3],
    /// Commands the safety supervisor changed (insertion speed or an inhibit).
    pub safety_clamped: u64,
    /// Transient camera errors ridden through.
    pub camera_errors: u64,
    /// Transient FBG errors ridden through.
    pub fbg_errors: u64,
    /// Motor reads retried after a timeout or protocol error.
    pub motor_retries: u64,
    /// The last transient error message per device class, for the record.
    pub last_error: Option<String>,
    camera_sync: bool,
    sync_margin: Duration,
    pending_frame: Option<CameraFrame>,
    units: Units,
    residual_units: [f64; 3],
    interpolate: bool,
    last_state: Option<MotorState>,
    q_hat: Option<[f64; 3]>,
    t_now: Stamp,
    t_state: Option<Stamp>,
    /// Ride-through of missed servo replies (`safety.max_missed_motor_reads`).
    pub missed: MissedReads,
}

/// Ride-through of missed servo replies: a servo that misses its status packet in up to
/// `max` consecutive steps (`safety.max_missed_motor_reads`) is ridden through, the next
/// consecutive miss halts.
///
/// A missed axis within the allowance is presented to the controller's supervisor as a
/// non-finite reading (position and velocity NaN, `no_response` cleared): the supervisor
/// replaces a non-finite reading with its prediction from the last good reading and the
/// command sent since, and slows insertion for a moment (degraded), so one lost packet on a
/// loaded bus does not stop a session. Beyond the allowance the `no_response` flag stays set,
/// which the supervisor treats as a motor fault (halt), and [`MissedReads::exceeded`] tells
/// the session to stop with the count. A servo that answers with a hardware error is never
/// ridden through.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MissedReads {
    max: u32,
    streak: u32,
    steps: u64,
}

impl MissedReads {
    /// A policy that rides through up to `max` consecutive misses.
    pub fn new(max: u32) -> Self {
        Self {
            max,
            streak: 0,
            steps: 0,
        }
    }

    /// Screens one motor reading in place (see the type's documentation); returns the current
    /// run of consecutive steps with a miss.
    pub fn screen(&mut self, st: &mut MotorState) -> u32 {
        let missed: Vec<usize> = (0..3).filter(|&k| st.faults[k].no_response).collect();
        if missed.is_empty() {
            self.streak = 0;
            return 0;
        }
        self.streak += 1;
        self.steps += 1;
        if self.streak <= self.max {
            for k in missed {
                st.faults[k].no_response = false;
                st.position[k] = f64::NAN;
                st.velocity[k] = f64::NAN;
            }
        }
        self.streak
    }

    /// Consecutive steps with a missed reply, up to now.
    pub fn streak(&self) -> u32 {
        self.streak
    }

    /// Steps with a missed reply over the session.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Whether the current run of misses is beyond the allowance (the session must halt).
    pub fn exceeded(&self) -> bool {
        self.streak > self.max
    }

    /// The allowance.
    pub fn max(&self) -> u32 {
        self.max
    }
}

fn open_motors(cfg: &RobotConfig) -> Result<DynamixelMotors<FdTransport>> {
    let m = &cfg.hardware.motors;
    let port = m.port.display().to_string();
    let open = || {
        FdTransport::open(&m.port, Some(m.baud))
            .with_context(|| format!("motors: cannot open the serial port {port}"))
    };
    let dcfg = |zero: [i32; 3]| DynamixelConfig {
        ids: m.ids,
        units: Units {
            wheel_radius_m: cfg.scenario.twin.wheels.radius_m,
            zero_ticks: zero,
        },
        timeout: Duration::from_secs_f64(m.timeout_s),
        max_velocity_units: m.max_velocity_units,
        device: format!("dynamixel {port}"),
    };
    let zero = match m.zero_ticks {
        Some(z) => z,
        None => {
            // Homing: q = 0 at the positions read now.
            let mut probe = DynamixelMotors::new(open()?, dcfg([0; 3]));
            let mut z = [0i32; 3];
            for (k, id) in m.ids.into_iter().enumerate() {
                let (d, _) = probe
                    .bus()
                    .read(id, addr::PRESENT_POSITION, 4)
                    .with_context(|| format!("motors: homing: reading servo {id}"))?;
                z[k] = i32::from_le_bytes([d[0], d[1], d[2], d[3]]);
            }
            z
        }
    };
    DynamixelMotors::connect(open()?, dcfg(zero))
        .with_context(|| format!("motors: connecting to the servos {:?} on {port}", m.ids))
}

/// Reads the fibre calibration sheet (JSON `FbgCalibration`), relative to `base`.
pub fn load_calibration(path: &Path, base: &Path) -> Result<FbgCalibration> {
    let p = base.join(path);
    let text = fs::read_to_string(&p)
        .with_context(|| format!("hardware.fbg.calibration: cannot read {}", p.display()))?;
    let cal: FbgCalibration = serde_json::from_str(&text).with_context(|| {
        format!(
            "hardware.fbg.calibration: {} is not an FbgCalibration",
            p.display()
        )
    })?;
    cal.validate()
        .map_err(|e| anyhow::anyhow!("hardware.fbg.calibration: {}: {e}", p.display()))?;
    Ok(cal)
}

impl RobotPlant {
    /// Connects every device named in `cfg` (relative paths against `base`).
    pub fn connect(cfg: &RobotConfig, cal: &FbgCalibration) -> Result<Self> {
        let motors = open_motors(cfg)?;
        let ft = Duration::from_secs_f64(cfg.hardware.fbg.timeout_s);
        let fbg = match cfg.hardware.fbg.mode {
            FbgMode::Stream => FbgDriver::Stream(
                HyperionFbgStream::connect(cfg.hardware.fbg.stream.as_str(), cal.clone(), ft)
                    .with_context(|| {
                        format!(
                            "fbg: connecting to the Hyperion stream {}",
                            cfg.hardware.fbg.stream
                        )
                    })?,
            ),
            FbgMode::Poll => FbgDriver::Poll(
                HyperionFbg::connect(cfg.hardware.fbg.command.as_str(), cal.clone(), ft)
                    .with_context(|| {
                        format!(
                            "fbg: connecting to the Hyperion {}",
                            cfg.hardware.fbg.command
                        )
                    })?,
            ),
        };
        let ct = Duration::from_secs_f64(cfg.hardware.camera.timeout_s);
        let camera = match cfg.hardware.camera.kind {
            CameraKind::Mjpeg => {
                let url = cfg.hardware.camera.url.as_deref().unwrap_or_default();
                let (host, path) = parse_http_url(url).map_err(|e| anyhow::anyhow!("hardware.camera.url: {e}"))?;
                CameraDriver::Mjpeg(MjpegCamera::connect(host.as_str(), &path, cfg.intrinsics.clone(), ct).with_context(|| format!("camera: connecting to {url}"))?)
            }
            #[cfg(feature = "v4l2")]
            CameraKind::V4l2 => {
                let dev = cfg.hardware.camera.device.clone().unwrap_or_default();
                let mut fourcc = [0u8; 4];
                fourcc.copy_from_slice(&cfg.hardware.camera.fourcc.as_bytes()[..4]);
                CameraDriver::V4l2(
                    endotwin_hal::drivers::v4l2::V4l2Camera::open(&dev, fourcc, cfg.intrinsics.clone(), 4)
                        .with_context(|| format!("camera: opening {}", dev.display()))?,
                )
            }
            #[cfg(not(feature = "v4l2"))]
            CameraKind::V4l2 => anyhow::bail!("hardware.camera.kind = \"v4l2\": this build has no V4L2 support; rebuild with `--features v4l2`"),
        };
        let period_s = cfg.period_ns() as f64 * 1e-9 / cfg.hardware.clock.time_scale;
        Ok(Self {
            motors,
            fbg,
            camera,
            epoch: Instant::now(),
            time_scale: cfg.hardware.clock.time_scale,
            period: Duration::from_secs_f64(period_s),
            tolerance: Duration::from_secs_f64(cfg.hardware.clock.overrun_tolerance_s),
            stop_insertion_after: cfg.hardware.clock.stop_insertion_after_overruns,
            halt_after: cfg.hardware.clock.halt_after_overruns,
            consecutive: 0,
            clock: ClockStats::default(),
            late_ms: 0.0,
            inhibit: InsertionInhibit::default(),
            max_insertion_speed: cfg.scenario.safety.max_insertion_speed_m_s,
            last_sent: [0.0; 3],
            safety_clamped: 0,
            camera_errors: 0,
            fbg_errors: 0,
            motor_retries: 0,
            last_error: None,
            camera_sync: cfg.hardware.clock.camera_sync,
            sync_margin: Duration::from_secs_f64(cfg.hardware.clock.camera_sync_margin_s),
            pending_frame: None,
            units: Units {
                wheel_radius_m: cfg.scenario.twin.wheels.radius_m,
                zero_ticks: [0; 3],
            },
            residual_units: [0.0; 3],
            interpolate: cfg.hardware.motors.interpolate_ticks,
            last_state: None,
            q_hat: None,
            t_now: Stamp::default(),
            t_state: None,
            missed: MissedReads::new(cfg.hardware.watchdog.max_missed_motor_reads),
        })
    }

    /// Restarts the control clock at time 0 now (call right before the loop).
    pub fn start_clock(&mut self) {
        if let FbgDriver::Stream(f) = &mut self.fbg {
            // What the interrogator streamed while the devices connected is not this loop's.
            f.discard_backlog();
        }
        self.epoch = Instant::now();
    }

    /// Camera sync: wait up to one period for a new frame, then shift the clock so the next
    /// deadline falls `sync_margin` before the next expected frame.
    fn sync_to_camera(&mut self, t: Stamp) {
        let start = Instant::now();
        let limit = start + self.period;
        loop {
            match self.grab_driver(t) {
                Ok(Some(f)) => {
                    self.pending_frame = Some(f);
                    break;
                }
                Ok(None) => {}
                Err(e) => {
                    self.note_camera_error(e);
                    break;
                }
            }
            if Instant::now() >= limit {
                self.clock.sync_misses += 1;
                return;
            }
            std::thread::sleep(Duration::from_micros(500));
        }
        let waited = start.elapsed();
        self.clock
            .sync_wait_ms
            .push(waited.as_secs_f64() * 1e3, 0.0);
        if waited < Duration::from_micros(500) {
            // The frame was already waiting (its age is unknown, up to a period): bring the
            // next deadline a quarter period earlier, until deadlines precede the frames.
            self.epoch = self
                .epoch
                .checked_sub(self.period / 4)
                .unwrap_or(self.epoch);
            return;
        }
        // The frame arrived `waited` after the deadline: move the phase so that the next
        // deadline is `sync_margin` before the next frame (bounded to half a period per step).
        let shift = waited.saturating_sub(self.sync_margin).min(self.period / 2);
        self.epoch += shift;
    }

    fn grab_driver(&mut self, now: Stamp) -> Result<Option<CameraFrame>, RobotDeviceError> {
        match &mut self.camera {
            CameraDriver::Mjpeg(c) => c.grab(now).map_err(RobotDeviceError::from),
            #[cfg(feature = "v4l2")]
            CameraDriver::V4l2(c) => c.grab(now).map_err(RobotDeviceError::from),
        }
    }

    fn note_camera_error(&mut self, e: RobotDeviceError) {
        self.camera_errors += 1;
        tracing::warn!("camera: {e}");
        self.last_error = Some(e.to_string());
    }

    fn transient(kind: ErrorKind) -> bool {
        matches!(
            kind,
            ErrorKind::Timeout | ErrorKind::Protocol | ErrorKind::Disconnected
        )
    }
}

impl Plant for RobotPlant {
    fn advance_to(&mut self, t: Stamp) -> Result<(), PlantError> {
        self.t_now = t;
        let deadline = self.epoch + Duration::from_secs_f64(t.seconds() / self.time_scale);
        let now = Instant::now();
        if now < deadline {
            std::thread::sleep(deadline - now);
        }
        let late = Instant::now().saturating_duration_since(deadline);
        self.late_ms = late.as_secs_f64() * 1e3;
        self.clock.late_ms.push(self.late_ms, 0.0);
        self.clock.max_late_ms = self.clock.max_late_ms.max(self.late_ms);
        let verdict = overrun_verdict(
            late,
            self.tolerance,
            &mut self.consecutive,
            self.stop_insertion_after,
            self.halt_after,
        );
        if verdict != ClockVerdict::OnTime {
            self.clock.overruns += 1;
            self.clock.max_consecutive_overruns =
                self.clock.max_consecutive_overruns.max(self.consecutive);
        }
        self.inhibit.overrun = matches!(verdict, ClockVerdict::StopInsertion | ClockVerdict::Halt);
        if late > self.period {
            // Re-anchor: the next deadline is one period from now, not in the past.
            self.epoch += late;
            self.clock.slips += 1;
            self.clock.slip_s += late.as_secs_f64();
        }
        if self.camera_sync {
            self.sync_to_camera(t);
        }
        if verdict == ClockVerdict::Halt {
            return Err(PlantError(format!(
                "real-time clock: {} consecutive overruns (last {:.1} ms late, tolerance {:.1} ms): halting",
                self.consecutive,
                self.late_ms,
                self.tolerance.as_secs_f64() * 1e3
            )));
        }
        Ok(())
    }
}

impl Camera for RobotPlant {
    type Error = RobotDeviceError;
    fn grab(&mut self, now: Stamp) -> Result<Option<CameraFrame>, RobotDeviceError> {
        if let Some(f) = self.pending_frame.take() {
            return Ok(Some(f));
        }
        match self.grab_driver(now) {
            Err(e) if Self::transient(e.kind) => {
                // Ridden through: a missing frame is a lost lumen to the supervisor.
                self.note_camera_error(e);
                Ok(None)
            }
            r => r,
        }
    }
}

impl FbgInterrogator for RobotPlant {
    type Error = RobotDeviceError;
    fn read(&mut self, now: Stamp) -> Result<Option<FbgSample>, RobotDeviceError> {
        let r = match &mut self.fbg {
            FbgDriver::Stream(f) => f.read(now).map_err(RobotDeviceError::from),
            FbgDriver::Poll(f) => f.read(now).map_err(RobotDeviceError::from),
        };
        match r {
            Err(e) if Self::transient(e.kind) => {
                // Ridden through: the supervisor halts when the stream stays silent.
                self.fbg_errors += 1;
                tracing::warn!("fbg: {e}");
                self.last_error = Some(e.to_string());
                Ok(None)
            }
            r => r,
        }
    }
}

impl Motors for RobotPlant {
    type Error = RobotDeviceError;
    fn state(&mut self) -> Result<MotorState, RobotDeviceError> {
        let mut st = self.read_state()?;
        if self.interpolate {
            // Between ticks: predict with the velocity sent, then keep the estimate within the
            // reading's quantisation interval (the true position is within 1/2 tick of it).
            let dt = self
                .t_state
                .map(|p| (self.t_now.t_ns.saturating_sub(p.t_ns)) as f64 * 1e-9)
                .unwrap_or(0.0);
            let mut q = self.q_hat.unwrap_or(st.position);
            for (k, qk) in q.iter_mut().enumerate() {
                let half = 0.5
                    * endotwin_hal::drivers::dynamixel::units::RAD_PER_TICK
                    * if k == 2 {
                        self.units.wheel_radius_m
                    } else {
                        1.0
                    };
                *qk = if st.faults[k].no_response {
                    *qk + self.last_sent[k] * dt
                } else {
                    interpolate_tick(*qk, self.last_sent[k], dt, st.position[k], half)
                };
            }
            self.q_hat = Some(q);
            self.t_state = Some(self.t_now);
            st.position = q;
        }
        self.missed.screen(&mut st);
        Ok(st)
    }
    fn command(&mut self, cmd: &MotorCommand) -> Result<(), RobotDeviceError> {
        self.command_inner(cmd)
    }
    fn halt(&mut self) -> Result<(), RobotDeviceError> {
        self.halt_inner()
    }
}

impl RobotPlant {
    fn read_state(&mut self) -> Result<MotorState, RobotDeviceError> {
        let r = match self.motors.state() {
            Err(e) if matches!(e.kind(), ErrorKind::Timeout | ErrorKind::Protocol) => {
                // One retry (a lost status packet).
                self.motor_retries += 1;
                tracing::warn!("motors: {e}; retrying once");
                self.motors.state()
            }
            r => r,
        };
        match r {
            Ok(st) => {
                self.last_state = Some(st.clone());
                Ok(st)
            }
            Err(e) if matches!(e.kind(), ErrorKind::Timeout) && self.last_state.is_some() => {
                // No servo answered twice: every axis is flagged `no_response`, ridden through
                // up to `safety.max_missed_motor_reads` steps by [`MissedReads`]; the
                // positions are the last read, never presented as fresh.
                self.last_error = Some(e.to_string());
                let mut st = self.last_state.clone().expect("checked");
                st.velocity = [0.0; 3];
                for f in st.faults.iter_mut() {
                    f.no_response = true;
                }
                Ok(st)
            }
            Err(e) => Err(RobotDeviceError::from(e)),
        }
    }
    fn command_inner(&mut self, cmd: &MotorCommand) -> Result<(), RobotDeviceError> {
        let mut v = cmd.velocity;
        v[2] = v[2].clamp(-self.max_insertion_speed, self.max_insertion_speed);
        if self.inhibit.any() {
            v[2] = v[2].min(0.0);
        }
        if v != cmd.velocity {
            self.safety_clamped += 1;
        }
        // Sigma-delta quantisation to the servos' velocity resolution (0.229 rpm): the
        // rounding residual is carried to the next step, so the mean velocity is exact and a
        // small command is not lost in the dead band of the rounding.
        for (k, vk) in v.iter_mut().enumerate() {
            let sent = sigma_delta(
                self.units.velocity_units(k, *vk),
                &mut self.residual_units[k],
            );
            *vk = self.units.velocity(k, sent);
        }
        self.motors
            .command(&MotorCommand {
                stamp: cmd.stamp,
                velocity: v,
            })
            .map_err(RobotDeviceError::from)?;
        self.last_sent = v;
        Ok(())
    }
    fn halt_inner(&mut self) -> Result<(), RobotDeviceError> {
        self.last_sent = [0.0; 3];
        self.residual_units = [0.0; 3];
        self.motors.halt().map_err(RobotDeviceError::from)
    }
}

/// What the overrun policy decides for one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockVerdict {
    /// Within the tolerance.
    OnTime,
    /// Late, but fewer consecutive overruns than stop insertion.
    Overrun,
    /// Enough consecutive overruns to stop insertion.
    StopInsertion,
    /// Enough consecutive overruns to halt.
    Halt,
}

/// The overrun policy: a step `late` beyond `tolerance` is an overrun; `stop_after`
/// consecutive ones stop insertion, `halt_after` halt; an on-time step resets the count.
pub fn overrun_verdict(
    late: Duration,
    tolerance: Duration,
    consecutive: &mut u32,
    stop_after: u32,
    halt_after: u32,
) -> ClockVerdict {
    if late <= tolerance {
        *consecutive = 0;
        return ClockVerdict::OnTime;
    }
    *consecutive += 1;
    if *consecutive >= halt_after {
        ClockVerdict::Halt
    } else if *consecutive >= stop_after {
        ClockVerdict::StopInsertion
    } else {
        ClockVerdict::Overrun
    }
}

/// Sigma-delta quantisation of a velocity in (fractional) servo units: returns the integer
/// units to send and carries the rounding residual, so the mean over steps is exact. A zero
/// request resets the residual (a stop is a stop).
pub fn sigma_delta(want_units: f64, residual: &mut f64) -> i32 {
    if want_units == 0.0 {
        *residual = 0.0;
        return 0;
    }
    let want = want_units + *residual;
    let sent = want.round();
    *residual = (want - sent).clamp(-1.0, 1.0);
    sent as i32
}

/// Sub-tick position: the previous estimate advanced by the sent velocity over `dt_s`, kept
/// within `half_tick` of the encoder `reading` (where the true position must lie).
pub fn interpolate_tick(q_hat: f64, sent: f64, dt_s: f64, reading: f64, half_tick: f64) -> f64 {
    (q_hat + sent * dt_s).clamp(reading - half_tick, reading + half_tick)
}

/// The hook for recording a robot session (the rerun recording of src/record.rs plugs in
/// here, with the twin's layout less the truth entities).
pub trait SessionRecorder {
    /// One control step; `sent` is the command actually sent to the motors.
    fn step(&mut self, rec: &StepRecord<'_>, sent: &[f64; 3]) -> Result<()>;
    /// Flushes the recording (called on every exit path of the loop).
    fn finish(&mut self) -> Result<()>;
}

/// The rerun recording of a robot session: the twin's layout (src/record.rs) without truth,
/// so a robot session and a twin run can be viewed side by side.
pub struct RrdSessionRecorder {
    rec: Option<crate::record::Recorder>,
}

impl RrdSessionRecorder {
    /// Creates `path` for a session of `cfg` (the camera pose comes from the FBG tip frame
    /// placed at the fibre's base, which on the robot is the fibre's own frame).
    pub fn create(path: &Path, cfg: &RobotConfig) -> Result<Self> {
        let setup = crate::record::RecordingSetup {
            name: format!(
                "{} {} (robot)",
                cfg.scenario.name,
                cfg.scenario.controller.method.name()
            ),
            with_truth: false,
            depth_source: format!("{:?}", cfg.scenario.depth.source).to_lowercase(),
            intrinsics: cfg.intrinsics.clone(),
            centred_error: cfg.scenario.controller.insertion.centred_error,
            fibre_base: nalgebra::Isometry3::identity(),
            jpeg_quality: 85,
            depth_every: crate::record::DEPTH_EVERY,
        };
        Ok(Self {
            rec: Some(crate::record::Recorder::create(path, setup)?),
        })
    }
}

impl SessionRecorder for RrdSessionRecorder {
    fn step(&mut self, rec: &StepRecord<'_>, _sent: &[f64; 3]) -> Result<()> {
        match self.rec.as_mut() {
            Some(r) => r.log_step(rec, None),
            None => Ok(()),
        }
    }
    fn finish(&mut self) -> Result<()> {
        match self.rec.take() {
            Some(r) => r.finish("robot session ended").map(|_| ()),
            None => Ok(()),
        }
    }
}

/// Options of `endotwin robot`.
#[derive(Default)]
pub struct RobotOptions {
    /// Output folder for trace.csv and metrics.json.
    pub out: Option<PathBuf>,
    /// A recorder (rerun), if any.
    pub recorder: Option<Box<dyn SessionRecorder>>,
    /// Stop flag (SIGINT / SIGTERM); installed by [`run`] when `None`.
    pub stop: Option<Arc<AtomicBool>>,
}

/// What `metrics.json` of a robot session contains (no truth: the robot has none).
#[derive(Debug, Clone, Default, Serialize)]
pub struct RobotMetrics {
    /// Configuration name.
    pub name: String,
    /// `planning` or `no-planning`.
    pub method: String,
    /// Depth source (`shading` or `vden`).
    pub depth_source: String,
    /// Whether the goal was reached without a safety stop.
    pub success: bool,
    /// Why the session ended.
    pub reason: String,
    /// Control time at the end (T_in when successful), s.
    pub t_in_s: f64,
    /// Control steps.
    pub steps: u64,
    /// Image error norm, px.
    pub e_px: Stat,
    /// Image error norm, normalised.
    pub e_norm: Stat,
    /// FBG elastic energy, J.
    pub fbg_energy_j: Stat,
    /// Shape-flow prediction error.
    pub shape_flow_error: Stat,
    /// Final encoder insertion q3, m.
    pub encoder_insertion_m: f64,
    /// Encoder path length of q3 (sum of |dq3|), m.
    pub q3_travel_m: f64,
    /// Commands the runner's limit clamp changed.
    pub supervised_commands: u64,
    /// Commands the safety supervisor changed (insertion speed, inhibits).
    pub safety_clamped_commands: u64,
    /// Control seconds with insertion stopped by a supervisor.
    pub insertion_inhibited_s: f64,
    /// MPC fallbacks to the velocity law.
    pub mpc_fallbacks: u64,
    /// Camera frames used.
    pub camera_frames: u64,
    /// FBG samples used.
    pub fbg_samples: u64,
    /// Transient camera errors ridden through.
    pub camera_errors: u64,
    /// Transient FBG errors ridden through.
    pub fbg_errors: u64,
    /// Motor reads retried.
    pub motor_retries: u64,
    /// Steps in which a servo did not answer (ridden through up to the safety limit).
    pub missed_motor_reads: u64,
    /// FBG acquisitions the interrogator numbered but the stream never delivered.
    pub fbg_stream_lost: u64,
    /// FBG acquisitions dropped because the driver's buffer was full.
    pub fbg_stream_overflowed: u64,
    /// FBG acquisitions dropped because they were taken before the loop's time 0.
    pub fbg_stream_before_start: u64,
    /// The real-time clock's counters.
    pub clock: ClockStats,
    /// Control seconds per wall-clock second configured.
    pub time_scale: f64,
    /// Wall-clock time of the loop, s.
    pub wall_time_s: f64,
}

/// The robot trace's columns (one row per step; no truth).
/// The robot trace's columns after the loop's ([`crate::trace::LOOP_COLUMNS`] of
/// [`crate::trace::TRACE_HEADER`], the same columns as the twin's trace): how late the step
/// started, the velocities the driver sent (quantised to the servos' resolution), the
/// insertion inhibits (bit 0 overrun, 1 energy, 2 lost lumen), whether a frame and how many
/// FBG samples arrived, and the supervisor's mode and detections.
pub const ROBOT_TRACE_COLUMNS: &str =
    "late_ms,sent1_rad_s,sent2_rad_s,sent3_m_s,inhibit,camera,fbg_samples,supervisor_mode,detections";

/// The robot trace's header: the loop's columns of the twin's trace, then
/// [`ROBOT_TRACE_COLUMNS`]; no truth.
pub fn robot_trace_header() -> String {
    let loop_cols: Vec<&str> = crate::trace::TRACE_HEADER
        .split(',')
        .take(crate::trace::LOOP_COLUMNS)
        .collect();
    format!("{},{ROBOT_TRACE_COLUMNS}", loop_cols.join(","))
}

fn trace_row(r: &StepRecord<'_>, p: &RobotPlant) -> String {
    let row = crate::trace::loop_record(r);
    let inh = p.inhibit;
    let code = (inh.overrun as u8) | (inh.energy as u8) << 1 | (inh.lumen as u8) << 2;
    format!(
        "{},{:.3},{},{},{},{code},{},{},{},{}",
        row.loop_csv(),
        p.late_ms,
        p.last_sent[0],
        p.last_sent[1],
        p.last_sent[2],
        r.frame.camera.is_some() as u8,
        r.frame.fbg.len(),
        row.supervisor_mode,
        row.detections,
    )
}

/// The depth estimator named by the configuration (never an oracle).
pub fn depth_estimator(cfg: &RobotConfig, base_dir: &Path) -> Result<Box<dyn DepthEstimator>> {
    match cfg.scenario.depth.source {
        DepthSource::Shading => Ok(Box::new(
            ShadingDepth::new(cfg.scenario.depth.shading.clone()).context("depth.shading")?,
        )),
        DepthSource::Oracle => anyhow::bail!(
            "depth.source = \"oracle\": the renderer's truth does not exist on a robot"
        ),
        DepthSource::Vden => {
            let vcfg = endotwin_controller::vden::VdenConfig {
                intra_threads: cfg.scenario.depth.threads.max(1) as usize,
                ..endotwin_controller::vden::VdenConfig::new(crate::depth_eval::resolve(
                    &cfg.scenario.depth.model,
                    base_dir,
                ))
            };
            Ok(Box::new(
                endotwin_controller::vden::VdenEstimator::load(&vcfg)
                    .map_err(|e| anyhow::anyhow!("depth.source = \"vden\": {e}"))?,
            ))
        }
    }
}

/// The result of a session.
#[derive(Debug, Clone)]
pub struct RobotResult {
    /// The metrics (also in metrics.json).
    pub metrics: RobotMetrics,
    /// The trace (also in trace.csv).
    pub trace: String,
}

/// Adds one step to the session's metrics; returns whether the MPC fell back this step.
fn accumulate(
    m: &mut RobotMetrics,
    r: &StepRecord<'_>,
    p: &RobotPlant,
    dt_s: f64,
    prev_q3: &mut Option<f64>,
) -> bool {
    let st = &r.frame.motors;
    let fell_back = TelemetryStats {
        e_px: &mut m.e_px,
        e_norm: &mut m.e_norm,
        fbg_energy_j: &mut m.fbg_energy_j,
        shape_flow_error: &mut m.shape_flow_error,
    }
    .push(&r.step.telemetry, dt_s);
    if p.inhibit.any() {
        m.insertion_inhibited_s += dt_s;
    }
    m.camera_frames += r.frame.camera.is_some() as u64;
    m.fbg_samples += r.frame.fbg.len() as u64;
    m.encoder_insertion_m = st.position[2];
    if let Some(q) = *prev_q3 {
        m.q3_travel_m += (st.position[2] - q).abs();
    }
    *prev_q3 = Some(st.position[2]);
    m.t_in_s = r.frame.stamp.seconds();
    fell_back
}

/// The robot's own stops and insertion inhibits, on top of the controller's supervisor: the
/// operator's signal, motor faults and missed replies, positions beyond the limits, the FBG
/// energy, the lost lumen, a silent interrogator, and the insertion goal.
struct SessionWatch {
    stop: Arc<AtomicBool>,
    safety: crate::safety::SafetyConfig,
    watchdog: crate::hardware::Watchdog,
    stop_insertion_energy_j: f64,
    limits: endotwin_hal::MotorLimits,
    goal: Option<f64>,
    dt_s: f64,
    lost_s: f64,
    since_fbg_s: f64,
    since_frame_s: f64,
}

impl SessionWatch {
    fn new(cfg: &RobotConfig, stop: Arc<AtomicBool>, dt_s: f64) -> Self {
        Self {
            stop,
            safety: cfg.scenario.safety.clone(),
            watchdog: cfg.hardware.watchdog.clone(),
            stop_insertion_energy_j: cfg.stop_insertion_energy_j(),
            limits: cfg.scenario.twin.motors.clone(),
            goal: cfg.scenario.goal.insertion_m,
            dt_s,
            lost_s: 0.0,
            since_fbg_s: 0.0,
            since_frame_s: 0.0,
        }
    }

    /// This step's verdict; sets the plant's energy and lumen inhibits.
    fn check(&mut self, r: &StepRecord<'_>, p: &mut RobotPlant) -> Flow {
        let dt_s = self.dt_s;
        let t = &r.step.telemetry;
        let st = &r.frame.motors;
        // Lost lumen: no lumen found, or no frame for more than three periods.
        self.since_frame_s = if r.frame.camera.is_some() {
            0.0
        } else {
            self.since_frame_s + dt_s
        };
        // A black or saturated frame that arrived counts as a frame without a lumen.
        let occluded = r.supervisor.lumen_occluded();
        if t.roi_found == Some(false)
            || t.y.is_none()
            || occluded
            || self.since_frame_s > 3.0 * dt_s
        {
            self.lost_s += dt_s;
        } else if t.roi_found == Some(true) {
            self.lost_s = 0.0;
        }
        self.since_fbg_s = if r.frame.fbg.is_empty() {
            self.since_fbg_s + dt_s
        } else {
            0.0
        };
        let stop = |reason: String| Flow::Stop {
            success: false,
            reason,
        };
        if self.stop.load(Ordering::SeqCst) {
            return stop("stopped by the operator (signal)".into());
        }
        if let Some(k) = st.faults.iter().position(|f| f.any() && !f.no_response) {
            return stop(format!("safety: motor q{} fault {:?}", k + 1, st.faults[k]));
        }
        if p.missed.exceeded() {
            return stop(format!("safety: a servo did not answer in {} consecutive steps (hardware.watchdog.max_missed_motor_reads = {})", p.missed.streak(), p.missed.max()));
        }
        let (l, margin) = (&self.limits, self.watchdog.position_margin);
        for k in 0..3 {
            if st.position[k] < l.position_min[k] - margin
                || st.position[k] > l.position_max[k] + margin
            {
                return stop(format!(
                    "safety: q{} = {:.4} beyond its limits [{}, {}]",
                    k + 1,
                    st.position[k],
                    l.position_min[k],
                    l.position_max[k]
                ));
            }
        }
        let energy = t
            .energy_fbg_j
            .into_iter()
            .chain(t.energy_measured_j)
            .fold(f64::NAN, f64::max);
        if energy > self.safety.max_elastic_energy_j {
            return stop(format!(
                "safety: FBG elastic energy {energy:.3} J > {:.3} J",
                self.safety.max_elastic_energy_j
            ));
        }
        // Hysteresis: insertion resumes below 90 % of the stop-insertion energy.
        if energy > self.stop_insertion_energy_j {
            p.inhibit.energy = true;
        } else if energy.partial_cmp(&(0.9 * self.stop_insertion_energy_j))
            != Some(std::cmp::Ordering::Greater)
        {
            p.inhibit.energy = false;
        }
        if self.lost_s > self.safety.lost_lumen_timeout_s {
            return stop(format!(
                "stopped safely: lumen lost for {:.1} s",
                self.lost_s
            ));
        }
        p.inhibit.lumen = self.lost_s > self.safety.lost_lumen_stop_insertion_s;
        if self.since_fbg_s > self.watchdog.fbg_timeout_s {
            return stop(format!(
                "safety: no FBG sample for {:.2} s (energy unenforceable)",
                self.since_fbg_s
            ));
        }
        match self.goal {
            Some(g) if st.position[2] >= g => Flow::Stop {
                success: true,
                reason: format!(
                    "goal reached: insertion q3 {:.4} m >= {g:.4} m",
                    st.position[2]
                ),
            },
            _ => Flow::Continue,
        }
    }
}

/// Runs one robot session. The trace and metrics are written (to `opts.out`) on every exit
/// path after the devices connected, including a device failure and a signal.
pub fn run(cfg: &RobotConfig, base_dir: &Path, mut opts: RobotOptions) -> Result<RobotResult> {
    let stop = match opts.stop.take() {
        Some(s) => s,
        None => crate::emulate::stop_flag()?,
    };
    let cal = load_calibration(&cfg.hardware.fbg.calibration, base_dir)?;
    let depth = depth_estimator(cfg, base_dir)?;
    let depth_name = depth.name().to_string();
    let sensor = FbgShapeSensor::new(
        cal.clone(),
        cfg.endoscope.clone(),
        cfg.scenario.shape_sensing.clone(),
    )
    .context("building the FBG shape sensor from hardware.fbg.calibration")?;
    let mut nav = Navigator::new(
        cfg.scenario.controller.clone(),
        cfg.scenario.twin.motors.clone(),
        depth,
    )
    .context("building the navigator")?
    .with_shape_sensor(Box::new(sensor), cfg.endoscope.clone())
    .with_stopwatch(crate::runner::wall_stopwatch());
    let mut plant = RobotPlant::connect(cfg, &cal)?;
    let period_ns = cfg.period_ns();
    let dt_s = period_ns as f64 * 1e-9;
    let lc = LoopConfig {
        period_ns,
        time_limit_ns: Stamp::ns_from_seconds(cfg.scenario.goal.time_limit_s),
        limits: cfg.scenario.twin.motors.clone(),
    };
    let mut m = RobotMetrics {
        name: cfg.scenario.name.clone(),
        method: cfg.scenario.controller.method.name().to_string(),
        depth_source: depth_name,
        time_scale: cfg.hardware.clock.time_scale,
        ..Default::default()
    };
    let mut trace = robot_trace_header();
    trace.push('\n');
    let mut watch = SessionWatch::new(cfg, stop, dt_s);
    let mut prev_q3: Option<f64> = None;
    let mut fallbacks = 0;
    let mut recorder = opts.recorder.take();
    let mut record_error: Option<String> = None;
    let wall = Instant::now();
    plant.start_clock();
    let mut supervisor = endotwin_controller::supervisor::Supervisor::new(
        cfg.scenario.safety.supervisor.clone(),
        cfg.scenario.safety_limits(),
    );
    let result = run_loop_supervised(&mut plant, &mut nav, &lc, &mut supervisor, |p, r| {
        trace.push_str(&trace_row(r, p));
        trace.push('\n');
        if let Some(rec) = recorder.as_mut() {
            if let Err(e) = rec.step(r, &p.last_sent) {
                record_error.get_or_insert(e.to_string());
            }
        }
        if accumulate(&mut m, r, p, dt_s, &mut prev_q3) {
            fallbacks += 1;
        }
        watch.check(r, p)
    });
    m.wall_time_s = wall.elapsed().as_secs_f64();
    m.mpc_fallbacks = fallbacks;
    m.clock = plant.clock.clone();
    m.safety_clamped_commands = plant.safety_clamped;
    m.camera_errors = plant.camera_errors;
    m.fbg_errors = plant.fbg_errors;
    m.motor_retries = plant.motor_retries;
    m.missed_motor_reads = plant.missed.steps();
    if let FbgDriver::Stream(f) = &plant.fbg {
        let st = f.stats();
        m.fbg_stream_lost = st.lost;
        m.fbg_stream_overflowed = st.overflowed;
        m.fbg_stream_before_start = st.before_start;
    }
    match &result {
        Ok(s) => {
            m.success = s.success;
            m.reason = s.reason.clone();
            m.steps = s.steps;
            m.supervised_commands = s.supervised_commands;
        }
        Err(e) => {
            m.success = false;
            m.reason = format!("error: {e}");
            m.steps = trace.lines().count().saturating_sub(1) as u64;
        }
    }
    if let Some(rec) = recorder.as_mut() {
        if let Err(e) = rec.finish() {
            record_error.get_or_insert(e.to_string());
        }
    }
    if let Some(out) = &opts.out {
        fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        fs::write(out.join("trace.csv"), &trace)
            .with_context(|| format!("writing {}/trace.csv", out.display()))?;
        fs::write(out.join("metrics.json"), serde_json::to_string_pretty(&m)?)
            .with_context(|| format!("writing {}/metrics.json", out.display()))?;
    }
    if let Some(e) = record_error {
        tracing::warn!("recording: {e}");
    }
    result.context("the robot session failed (motors halted; trace and metrics written)")?;
    Ok(RobotResult { metrics: m, trace })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrun_policy_stops_insertion_then_halts_and_resets_when_on_time() {
        let (tol, late, ok) = (
            Duration::from_millis(10),
            Duration::from_millis(25),
            Duration::from_millis(2),
        );
        let mut c = 0;
        let v: Vec<ClockVerdict> = (0..5)
            .map(|_| overrun_verdict(late, tol, &mut c, 2, 4))
            .collect();
        assert_eq!(
            v,
            [
                ClockVerdict::Overrun,
                ClockVerdict::StopInsertion,
                ClockVerdict::StopInsertion,
                ClockVerdict::Halt,
                ClockVerdict::Halt
            ]
        );
        assert_eq!(overrun_verdict(ok, tol, &mut c, 2, 4), ClockVerdict::OnTime);
        assert_eq!(c, 0);
        assert_eq!(
            overrun_verdict(late, tol, &mut c, 2, 4),
            ClockVerdict::Overrun
        );
    }

    #[test]
    fn sigma_delta_keeps_the_mean_and_has_no_dead_band() {
        // 0.3 units: plain rounding sends 0 forever; sigma-delta sends 1 in about 3 of 10.
        let mut r = 0.0;
        let sent: Vec<i32> = (0..100).map(|_| sigma_delta(0.3, &mut r)).collect();
        let mean = sent.iter().sum::<i32>() as f64 / 100.0;
        assert!((mean - 0.3).abs() <= 0.01, "mean {mean}");
        assert!(sent.iter().all(|&u| u == 0 || u == 1));
        assert_eq!(sigma_delta(0.0, &mut r), 0);
        assert_eq!(r, 0.0, "a stop resets the residual");
        let mut r = 0.0;
        assert_eq!(sigma_delta(-62.4, &mut r), -62);
    }

    #[test]
    fn tick_interpolation_stays_within_the_reading() {
        let half = 0.5e-3;
        // Moving at 0.01 rad/s for 33 ms: +0.33 mrad, inside the reading's interval.
        let q = interpolate_tick(0.0, 0.01, 0.033, 0.0, half);
        assert!((q - 0.00033).abs() < 1e-12);
        // A stalled motor: the prediction runs ahead and is pulled back to the reading.
        let mut q = 0.0;
        for _ in 0..10 {
            q = interpolate_tick(q, 0.5, 0.033, 0.0, half);
        }
        assert!((q - half).abs() < 1e-12);
        // A jump in the reading (a disturbance) is followed at once.
        assert!((interpolate_tick(0.0, 0.0, 0.033, 0.01, half) - (0.01 - half)).abs() < 1e-12);
    }
}
