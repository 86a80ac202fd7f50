//! The deterministic runner: a fixed-step loop over any [`Plant`] (the twin or the robot).
//!
//! Each control period (1 / camera.fps, in integer nanoseconds):
//! 1. `plant.advance_to(t)`: the twin simulates up to `t`; the robot waits for its clock;
//! 2. read: motor state, camera frame, FBG sample → one [`SensorFrame`];
//! 3. update: [`Navigator::step_given`], with the depth the plant knows for the frame (the
//!    twin's truth, for the oracle depth source; none on the robot);
//! 4. supervise: the command is checked (finite, within the motor limits) and clamped;
//! 5. write: `plant.command(...)`;
//! 6. observe: the caller's observer records the step and may end the run.
//!
//! Nothing in the loop reads the wall clock: time is `k * period_ns`.

use endotwin_controller::supervisor::{
    SafetyLimits, Supervisor, SupervisorParams, SupervisorReport,
};
use endotwin_controller::{GivenDepth, Navigator, Step};
use endotwin_hal::{
    Camera, DeviceError, ErrorKind, FbgInterrogator, MotorCommand, MotorLimits, Motors,
    SensorFrame, Stamp,
};
use thiserror::Error;

/// At most this many FBG samples are taken per control step (a bound on the drain loop; at
/// 30 Hz control it admits interrogators up to 7.5 kHz).
pub const MAX_FBG_SAMPLES_PER_STEP: usize = 256;

/// A plant the runner can drive: it has the three devices and a notion of time.
pub trait Plant: Camera + FbgInterrogator + Motors {
    /// Brings the plant to time `t` (the twin integrates its physics; the robot waits).
    fn advance_to(&mut self, t: Stamp) -> Result<(), PlantError>;

    /// The depth the plant knows for the camera frame it rendered last (the twin's truth;
    /// sim-only), which the loop hands to the navigator's depth source with the frame: only
    /// the oracle depth source reads it. A real plant knows none (the default).
    fn given_depth(&self) -> Option<GivenDepth<'_>> {
        None
    }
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

/// The wall clock as the navigator's [`endotwin_controller::navigator::Stopwatch`] (it times
/// the MPC solve for the telemetry; the controller itself reads no clock).
pub fn wall_stopwatch() -> endotwin_controller::navigator::Stopwatch {
    let t0 = std::time::Instant::now();
    Box::new(move || t0.elapsed().as_secs_f64())
}

fn device_err<E: DeviceError>(e: E) -> RunError {
    RunError::Device {
        device: e.device().to_string(),
        kind: e.kind(),
        message: e.to_string(),
    }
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
    /// What the safety supervisor detected and did this step.
    pub supervisor: &'a SupervisorReport,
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
/// at the end in every case (success, failure, error). The safety supervisor runs with its
/// default settings and the motor limits (see [`run_loop_supervised`]).
pub fn run_loop<P: Plant>(
    plant: &mut P,
    navigator: &mut Navigator,
    cfg: &LoopConfig,
    observe: impl FnMut(&mut P, &StepRecord<'_>) -> Flow,
) -> Result<LoopSummary, RunError> {
    let limits = SafetyLimits {
        max_insertion_speed_m_s: cfg.limits.velocity_max[2],
        max_deflection_rad: (0..2)
            .map(|i| {
                cfg.limits.position_max[i]
                    .abs()
                    .max(cfg.limits.position_min[i].abs())
            })
            .fold(0.0, f64::max),
        max_elastic_energy_j: f64::INFINITY,
        motors: cfg.limits.clone(),
    };
    let mut supervisor = Supervisor::new(SupervisorParams::default(), limits);
    run_loop_supervised(plant, navigator, cfg, &mut supervisor, observe)
}

/// [`run_loop`] with a given safety supervisor: it screens every [`SensorFrame`] before the
/// navigator and every command after it (`endotwin_controller::supervisor`). When it halts,
/// the run stops as a failure whose reason starts with `stopped safely:`. An interrupt
/// (Ctrl-C, [`crate::guard::interrupted`]) stops the run at the next step.
pub fn run_loop_supervised<P: Plant>(
    plant: &mut P,
    navigator: &mut Navigator,
    cfg: &LoopConfig,
    supervisor: &mut Supervisor,
    mut observe: impl FnMut(&mut P, &StepRecord<'_>) -> Flow,
) -> Result<LoopSummary, RunError> {
    let result = run_inner(plant, navigator, cfg, supervisor, &mut observe);
    let halted = Motors::halt(plant).map_err(device_err);
    let summary = result?;
    halted?;
    Ok(summary)
}

fn run_inner<P: Plant>(
    plant: &mut P,
    navigator: &mut Navigator,
    cfg: &LoopConfig,
    supervisor: &mut Supervisor,
    observe: &mut impl FnMut(&mut P, &StepRecord<'_>) -> Flow,
) -> Result<LoopSummary, RunError> {
    let period_s = cfg.period_ns as f64 * 1e-9;
    let mut supervised_commands = 0;
    let mut k: u64 = 0;
    loop {
        let t_ns = k * cfg.period_ns;
        if t_ns > cfg.time_limit_ns {
            return Ok(LoopSummary {
                steps: k,
                end_ns: t_ns,
                success: false,
                reason: "time limit reached".into(),
                supervised_commands,
            });
        }
        let stamp = Stamp::new(t_ns, k);
        plant.advance_to(stamp)?;
        let motors = Motors::state(plant).map_err(device_err)?;
        let camera = Camera::grab(plant, stamp).map_err(device_err)?;
        let mut fbg = Vec::new();
        while let Some(sample) = FbgInterrogator::read(plant, stamp).map_err(device_err)? {
            fbg.push(sample);
            if fbg.len() >= MAX_FBG_SAMPLES_PER_STEP {
                break;
            }
        }
        let frame = supervisor.check_inputs(SensorFrame {
            stamp,
            camera,
            fbg,
            motors,
        });
        let step = navigator.step_given(&frame, plant.given_depth());
        let (cmd, report) = supervisor.supervise(&frame, &step);
        let safe = if frame.motors.is_finite() {
            cfg.limits
                .clamp(&frame.motors.position, cmd.velocity, period_s)
        } else {
            [0.0; 3]
        };
        let supervised = safe != step.command.velocity;
        if supervised {
            supervised_commands += 1;
        }
        let sent = MotorCommand {
            stamp,
            velocity: safe,
        };
        Motors::command(plant, &sent).map_err(device_err)?;
        let flow = observe(
            plant,
            &StepRecord {
                k,
                frame: &frame,
                step: &step,
                sent: &sent,
                supervised,
                supervisor: &report,
            },
        );
        k += 1;
        if let Flow::Stop { success, reason } = flow {
            return Ok(LoopSummary {
                steps: k,
                end_ns: t_ns,
                success,
                reason,
                supervised_commands,
            });
        }
        if let Some(why) = &report.halt_reason {
            return Ok(LoopSummary {
                steps: k,
                end_ns: t_ns,
                success: false,
                reason: format!("stopped safely: supervisor halted: {why}"),
                supervised_commands,
            });
        }
        if crate::guard::interrupted() {
            return Ok(LoopSummary {
                steps: k,
                end_ns: t_ns,
                success: false,
                reason: "interrupted (Ctrl-C)".into(),
                supervised_commands,
            });
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use endotwin_controller::depth::DepthKind;
    use endotwin_controller::{DepthError, DepthEstimator, DepthMap, NavigatorParams};
    use endotwin_hal::{CameraFrame, CameraIntrinsics, FbgSample, MotorState};

    #[derive(Debug, thiserror::Error)]
    #[error("mock")]
    pub(crate) struct MockError;
    impl DeviceError for MockError {
        fn kind(&self) -> ErrorKind {
            ErrorKind::Other
        }
        fn device(&self) -> &str {
            "mock"
        }
    }

    /// A test plant: the lumen sits at a pixel that moves opposite to q (a linear image
    /// Jacobian), motors integrate the commanded velocity exactly.
    pub(crate) struct MockPlant {
        t_ns: u64,
        pub(crate) q: [f64; 3],
        v: [f64; 3],
        halted: bool,
        commands: Vec<[f64; 3]>,
        /// The true depth of the last frame (dark is deep, as [`DarkIsDeep`] reads it).
        truth: Option<(Stamp, Vec<f32>)>,
    }

    impl MockPlant {
        /// At q = 0, not moving, at t = 0.
        pub(crate) fn at_rest() -> Self {
            Self {
                t_ns: 0,
                q: [0.0; 3],
                v: [0.0; 3],
                halted: false,
                commands: vec![],
                truth: None,
            }
        }
    }

    impl Camera for MockPlant {
        type Error = MockError;
        fn grab(&mut self, now: Stamp) -> Result<Option<CameraFrame>, MockError> {
            let (w, h) = (32u32, 32u32);
            // Lumen position in pixels: starts right of centre, moves with q2.
            let u = 24.0 + 40.0 * self.q[1];
            let v = 16.0 + 40.0 * self.q[0];
            let mut rgb = vec![0u8; (3 * w * h) as usize];
            for y in 0..h {
                for x in 0..w {
                    let d = ((x as f64 + 0.5 - u).powi(2) + (y as f64 + 0.5 - v).powi(2)).sqrt();
                    let g = (255.0 * (d / 20.0).min(1.0)) as u8;
                    let i = 3 * (y * w + x) as usize;
                    rgb[i..i + 3].copy_from_slice(&[g, g, g]);
                }
            }
            self.truth = Some((now, rgb.chunks(3).map(|p| 255.0 - p[0] as f32).collect()));
            Ok(Some(CameraFrame {
                stamp: now,
                width: w,
                height: h,
                rgb,
                intrinsics: CameraIntrinsics::equidistant(w, h, 2.4),
            }))
        }
    }
    impl FbgInterrogator for MockPlant {
        type Error = MockError;
        fn read(&mut self, _now: Stamp) -> Result<Option<FbgSample>, MockError> {
            Ok(None)
        }
    }
    // (The FBG drain is exercised with the twin.)
    impl Motors for MockPlant {
        type Error = MockError;
        fn state(&mut self) -> Result<MotorState, MockError> {
            Ok(MotorState::at_rest(Stamp::new(self.t_ns, 0), self.q))
        }
        fn command(&mut self, cmd: &MotorCommand) -> Result<(), MockError> {
            self.v = cmd.velocity;
            self.commands.push(cmd.velocity);
            Ok(())
        }
        fn halt(&mut self) -> Result<(), MockError> {
            self.v = [0.0; 3];
            self.halted = true;
            Ok(())
        }
    }
    impl Plant for MockPlant {
        fn advance_to(&mut self, t: Stamp) -> Result<(), PlantError> {
            let dt = (t.t_ns - self.t_ns) as f64 * 1e-9;
            for i in 0..3 {
                self.q[i] += self.v[i] * dt;
            }
            self.t_ns = t.t_ns;
            Ok(())
        }
        fn given_depth(&self) -> Option<GivenDepth<'_>> {
            self.truth.as_ref().map(|(stamp, ray_m)| GivenDepth {
                stamp: *stamp,
                ray_m,
            })
        }
    }

    /// Dark pixels are deep: depth = 255 - grey.
    struct DarkIsDeep;
    impl DepthEstimator for DarkIsDeep {
        fn name(&self) -> &str {
            "dark-is-deep"
        }
        fn estimate(&mut self, f: &CameraFrame) -> Result<DepthMap, DepthError> {
            let values = f.rgb.chunks(3).map(|p| 255.0 - p[0] as f32).collect();
            Ok(DepthMap {
                width: f.width,
                height: f.height,
                values,
                kind: DepthKind::Relative,
            })
        }
    }

    fn setup() -> (MockPlant, Navigator, LoopConfig) {
        let limits = MotorLimits {
            position_min: [-1.0, -1.0, 0.0],
            position_max: [1.0, 1.0, 1.0],
            velocity_max: [0.5, 0.5, 0.01],
        };
        // The mock's image Jacobian in the controller's units (image half-widths per second at
        // full motor speed): du/dq2 = 40 px/rad / 16 px x 0.5 rad/s = 1.25, likewise dv/dq1.
        let params = NavigatorParams {
            initial_jacobian: Some([[0.0, 1.25, 0.0], [1.25, 0.0, 0.0]]),
            ..Default::default()
        };
        let nav = Navigator::new(params, limits.clone(), Box::new(DarkIsDeep)).unwrap();
        let plant = MockPlant::at_rest();
        (
            plant,
            nav,
            LoopConfig {
                period_ns: 33_333_333,
                time_limit_ns: 5_000_000_000,
                limits,
            },
        )
    }

    #[test]
    fn loop_centres_the_lumen_and_halts_at_the_end() {
        let (mut plant, mut nav, cfg) = setup();
        let mut last_e = f64::NAN;
        let summary = run_loop(&mut plant, &mut nav, &cfg, |_, r| {
            if let Some(e) = r.step.telemetry.e_px {
                last_e = e[0].hypot(e[1]);
            }
            Flow::Continue
        })
        .unwrap();
        assert_eq!(summary.reason, "time limit reached");
        assert_eq!(summary.steps, 151);
        assert!(
            last_e < 1.5,
            "the lumen is centred at the end: |e| = {last_e} px"
        );
        assert!(plant.halted, "motors are halted at the end");
        assert!(
            plant.q[2] > 0.02,
            "insertion advanced once centred: {}",
            plant.q[2]
        );
        assert_eq!(summary.supervised_commands, 0);
    }

    #[test]
    fn observer_stops_the_loop_and_time_is_integer() {
        let (mut plant, mut nav, cfg) = setup();
        let mut stamps = vec![];
        let s = run_loop(&mut plant, &mut nav, &cfg, |_, r| {
            stamps.push(r.frame.stamp.t_ns);
            if r.k == 9 {
                Flow::Stop {
                    success: true,
                    reason: "done".into(),
                }
            } else {
                Flow::Continue
            }
        })
        .unwrap();
        assert!(s.success);
        assert_eq!(s.steps, 10);
        assert_eq!(stamps[9], 9 * 33_333_333);
        assert!(plant.halted);
    }

    #[test]
    fn the_loop_hands_the_plants_depth_to_the_oracle_with_its_frame() {
        // The mock's truth is what DarkIsDeep reads from its image, so the oracle steers the
        // same run bit for bit, and says so.
        let (mut plant, mut nav, cfg) = setup();
        let mut reference = vec![];
        run_loop(&mut plant, &mut nav, &cfg, |_, r| {
            reference.push(r.step.command.velocity.map(f64::to_bits));
            Flow::Continue
        })
        .unwrap();
        let (mut plant, nav, cfg) = setup();
        let mut oracle = Navigator::new(
            nav.params().clone(),
            cfg.limits.clone(),
            Box::new(crate::twin_run::OracleDepth),
        )
        .unwrap();
        let mut commands = vec![];
        run_loop(&mut plant, &mut oracle, &cfg, |_, r| {
            assert_eq!(r.step.telemetry.depth_source, "oracle");
            assert!(r.step.telemetry.depth_error.is_none(), "k = {}", r.k);
            commands.push(r.step.command.velocity.map(f64::to_bits));
            Flow::Continue
        })
        .unwrap();
        assert_eq!(commands, reference);
    }

    #[test]
    fn the_oracle_takes_the_truth_of_its_own_frame_only() {
        let (mut plant, _, _) = setup();
        let stamp = Stamp::new(1_000, 3);
        let frame = Camera::grab(&mut plant, stamp).unwrap().unwrap();
        let mut oracle = crate::twin_run::OracleDepth;
        let truth = plant.given_depth().unwrap();
        let d = oracle.estimate_given(&frame, Some(truth)).unwrap();
        assert_eq!((d.width, d.height), (frame.width, frame.height));
        assert_eq!(
            (d.values.as_slice(), d.kind),
            (truth.ray_m, DepthKind::MetricRay)
        );
        let stale = GivenDepth {
            stamp: Stamp::new(0, 2),
            ..truth
        };
        let missing = |r: Result<DepthMap, DepthError>| matches!(r, Err(DepthError::Missing(3)));
        assert!(missing(oracle.estimate_given(&frame, Some(stale))));
        assert!(missing(oracle.estimate_given(&frame, None)));
        assert!(missing(oracle.estimate(&frame)));
    }
}
