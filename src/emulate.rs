//! `endotwin emulate`: the twin exposed through the devices' real protocols, on the wall clock.
//!
//! * a Hyperion-protocol server on loopback (command port and peak streaming port) streaming
//!   the simulated FBG peaks ([`PeakSource`] over the twin's `FbgInterrogator`);
//! * a Dynamixel Protocol 2.0 bus of three X-series servos on a pseudo-terminal, moving the
//!   simulated motors ([`ServoBackend`] over the twin's `Motors`);
//! * an MJPEG-over-HTTP server with the simulated camera ([`FrameSource`]).
//!
//! The twin runs on this thread (it is not `Send`), advanced in chunks of a few physics steps
//! towards `time_scale x` the wall-clock time since start, and paced by sleeping when ahead.
//! When it cannot keep up, the lag is measured and reported (`max_lag_ms`, `behind_s`): lower
//! `--time-scale` (and the robot's `clock.time_scale`) on a slow machine.
//!
//! **The fibre's wavelength plan.** The twin's fibre inscribes every grating at the same base
//! wavelength (an OFDR-style array); a Hyperion is a WDM interrogator that tells gratings on
//! one channel apart only by wavelength. The emulated fibre is therefore the same fibre
//! inscribed at distinct wavelengths: grating `j` at `base + j x window`. Each reported peak is
//! `lambda_twin x lambda0'_j / lambda0`, so every relative shift `dlambda / lambda0`, hence
//! every strain, is exactly the twin's; the calibration sheet written beside the addresses
//! (`fbg-calibration.json`) carries the new base wavelengths. With 100 gratings per core and a
//! 4 nm window the plan spans 400 nm, more than a physical instrument's scan range; the
//! protocol does not care. (Approximation, stated.)
//!
//! **Start.** The world is held at t = 0 (its first frame and FBG sample re-published so
//! that drivers can connect) until the first motion command arrives on the bus, so a robot
//! session starts from the same state as `endotwin run` rather than from a scope that
//! settled under gravity while the robot connected; `--free-run` runs it from launch.
//!
//! Outputs in `--out`: `addresses.json` (or `--addresses`), `robot.toml` (the scenario with
//! the `[hardware]` of these devices, without an insertion goal), `fbg-calibration.json`, and on exit
//! `truth.json` (the twin's ground truth over the session) and `truth.csv` (per frame).

use std::fs;
use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use endotwin_hal::drivers::dynamixel::{open_pty, Units};
use endotwin_hal::drivers::hyperion::PeakFrame;
use endotwin_hal::emulator::dynamixel_device::{DynamixelDevice, ServoBackend, ServoReading};
use endotwin_hal::emulator::hyperion_server::{
    HyperionServer, HyperionServerOptions, PeakBuffer, PeakSource,
};
use endotwin_hal::emulator::mjpeg_server::{FrameSource, MjpegServer, MjpegServerOptions};
use endotwin_hal::{
    Camera, CameraFrame, CameraIntrinsics, FbgCalibration, FbgInterrogator, MotorCommand, Motors,
    Stamp,
};
use endotwin_sim::twin::Twin;
use serde::{Deserialize, Serialize};

use crate::hardware::{
    CameraDevice, CameraKind, ClockConfig, FbgDevice, FbgMode, HardwareConfig, MotorBus, Watchdog,
};
use crate::metrics::Stat;
use crate::scenario::{DepthSource, Scenario};

/// Servo IDs of q1, q2, q3 on the emulated bus.
pub const SERVO_IDS: [u8; 3] = [1, 2, 3];
/// Present-position ticks of the emulated servos at q = 0 (mid-range, as after assembly).
pub const ZERO_TICKS: [i32; 3] = [2048, 2048, 0];

/// Options of `endotwin emulate`.
#[derive(Debug, Clone)]
pub struct EmulateOptions {
    /// Override the scenario's seed.
    pub seed: Option<u64>,
    /// Where to write the addresses (JSON; TOML if the name ends in `.toml`).
    pub addresses: Option<PathBuf>,
    /// Output folder (robot.toml, fbg-calibration.json, truth.json, truth.csv).
    pub out: PathBuf,
    /// Stop after this many wall-clock seconds.
    pub duration_s: Option<f64>,
    /// Stop when this file appears.
    pub stop_file: Option<PathBuf>,
    /// World seconds per wall-clock second (1 = real time).
    pub time_scale: f64,
    /// Hyperion command port (the stream port is the next one), by default the instrument's
    /// 51971 / 51972; when taken, both fall back to ephemeral ports (with a message); 0 =
    /// ephemeral.
    pub hyperion_port: u16,
    /// MJPEG port; 0 = ephemeral.
    pub mjpeg_port: u16,
    /// Wavelength window per grating in the emulated fibre's WDM plan, in nm.
    pub grating_window_nm: f64,
    /// JPEG quality of the camera stream.
    pub jpeg_quality: u8,
    /// Run the world from launch instead of holding it at t = 0 until the first motion
    /// command (the default hold makes a robot session start from the same state as
    /// `endotwin run`, instead of from a scope that settled while the robot connected).
    pub free_run: bool,
}

impl Default for EmulateOptions {
    fn default() -> Self {
        Self {
            seed: None,
            addresses: None,
            out: PathBuf::from("out/emulate"),
            duration_s: None,
            stop_file: None,
            time_scale: 1.0,
            hyperion_port: endotwin_hal::drivers::hyperion::COMMAND_PORT,
            mjpeg_port: 0,
            grating_window_nm: 4.0,
            jpeg_quality: 95,
            free_run: false,
        }
    }
}

/// What `--addresses` contains: everything a robot configuration needs to reach the devices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Addresses {
    /// Hyperion command port, `host:port`.
    pub hyperion_command: String,
    /// Hyperion streaming port, `host:port`.
    pub hyperion_stream: String,
    /// The Dynamixel bus's pseudo-terminal.
    pub dynamixel_port: PathBuf,
    /// Servo IDs of q1, q2, q3.
    pub dynamixel_ids: [u8; 3],
    /// Present-position ticks at q = 0.
    pub zero_ticks: [i32; 3],
    /// Insertion wheel radius, m.
    pub wheel_radius_m: f64,
    /// The camera's MJPEG URL.
    pub mjpeg_url: String,
    /// The camera's intrinsics.
    pub camera_intrinsics: CameraIntrinsics,
    /// The fibre calibration sheet.
    pub fbg_calibration: PathBuf,
    /// The robot configuration for these devices: the scenario with their `[hardware]`.
    pub robot_toml: PathBuf,
    /// World seconds per wall-clock second.
    pub time_scale: f64,
    /// The emulator's process id.
    pub pid: u32,
}

/// The twin's ground truth over the session, written on exit (`truth.json`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct TruthMetrics {
    /// Scenario name.
    pub scenario: String,
    /// Seed.
    pub seed: u64,
    /// World seconds per wall-clock second.
    pub time_scale: f64,
    /// Why the emulator stopped.
    pub stop_reason: String,
    /// World time at the end, s.
    pub world_time_s: f64,
    /// Wall-clock time, s.
    pub wall_time_s: f64,
    /// World time from the first to the last frame with a motion command (the session), s.
    pub session_s: f64,
    /// Final progress along the centreline, m.
    pub progress_m: f64,
    /// Progress at the start, m.
    pub start_progress_m: f64,
    /// Final true insertion, m.
    pub insertion_m: f64,
    /// Final motor q3 (wheel travel), m.
    pub q3_m: f64,
    /// Tip path length over the session, mm.
    pub l_et_mm: f64,
    /// Largest wall contact force per frame, N (over the session).
    pub contact_force_n: Stat,
    /// Largest penetration over the session, mm.
    pub max_penetration_mm: f64,
    /// True bending energy, J (over the session).
    pub bending_energy_j: Stat,
    /// True torsion energy, J (over the session).
    pub torsion_energy_j: Stat,
    /// Largest lag of the world behind the wall clock (scaled), ms of world time.
    pub max_lag_ms: f64,
    /// World seconds spent more than two camera periods behind the wall clock.
    pub behind_s: f64,
    /// Frames rendered.
    pub frames: u64,
    /// FBG acquisitions published.
    pub fbg_samples: u64,
    /// Goal-velocity writes received from the bus.
    pub motor_commands: u64,
    /// Wall-clock seconds the world was held at t = 0 waiting for the first motion command.
    pub held_s: f64,
}

#[derive(Debug, Default)]
struct MotorShared {
    ticks: [i32; 3],
    vel_units: [i32; 3],
    goal_units: [i32; 3],
    torque: [bool; 3],
    commands: u64,
}

struct ServoLink(Arc<Mutex<MotorShared>>);

fn axis(id: u8) -> Option<usize> {
    SERVO_IDS.iter().position(|&i| i == id)
}

impl ServoBackend for ServoLink {
    fn reading(&mut self, id: u8) -> ServoReading {
        let (Some(k), Ok(m)) = (axis(id), self.0.lock()) else {
            return ServoReading::default();
        };
        ServoReading {
            position_ticks: m.ticks[k],
            velocity_units: m.vel_units[k],
            hardware_error: 0,
        }
    }
    fn set_goal_velocity(&mut self, id: u8, units: i32) {
        if let (Some(k), Ok(mut m)) = (axis(id), self.0.lock()) {
            m.goal_units[k] = units;
            m.commands += 1;
        }
    }
    fn set_torque(&mut self, id: u8, enabled: bool) {
        if let (Some(k), Ok(mut m)) = (axis(id), self.0.lock()) {
            m.torque[k] = enabled;
        }
    }
}

struct PeakLink {
    buffer: Arc<Mutex<PeakBuffer>>,
    channels: u32,
    max_peaks: u32,
}

impl PeakSource for PeakLink {
    fn channel_count(&self) -> u32 {
        self.channels
    }
    fn peaks(&mut self) -> Option<PeakFrame> {
        self.buffer.lock().ok().and_then(|g| g.newest().cloned())
    }
    fn acquisitions_after(&mut self, after: Option<u64>) -> Vec<PeakFrame> {
        self.buffer
            .lock()
            .map(|g| g.after(after))
            .unwrap_or_default()
    }
    fn max_peaks_per_channel(&self) -> u32 {
        self.max_peaks
    }
}

struct FrameLink(Arc<Mutex<Option<CameraFrame>>>);

impl FrameSource for FrameLink {
    fn next_frame(&mut self) -> Option<CameraFrame> {
        self.0.lock().ok().and_then(|mut g| g.take())
    }
}

/// The WDM wavelength plan of the emulated fibre (see the module documentation): the twin's
/// calibration with grating `j` at `base + j x window` on every core.
pub fn wdm_calibration(twin_cal: &FbgCalibration, window_nm: f64) -> FbgCalibration {
    let mut cal = twin_cal.clone();
    let nc = cal.n_cores();
    let base = twin_cal
        .base_wavelength_nm
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    for j in 0..cal.n_gratings() {
        for c in 0..nc {
            cal.base_wavelength_nm[j * nc + c] = base + window_nm * j as f64;
        }
    }
    cal
}

/// One FBG sample as the instrument reports it: channel `c + 1` = core `c`, peaks of the
/// gratings found, each scaled onto the WDM plan.
/// `serial` is the instrument's acquisition counter (+1 per acquisition) and
/// `instrument_ns` the acquisition time on the instrument's clock (ns since the Unix epoch).
pub fn peak_frame(
    s: &endotwin_hal::FbgSample,
    twin_cal: &FbgCalibration,
    wdm: &FbgCalibration,
    serial: u64,
    instrument_ns: u128,
) -> PeakFrame {
    let nc = s.n_cores;
    let channels = (0..nc)
        .map(|c| {
            (0..s.n_gratings)
                .filter(|&j| s.usable(j, c))
                .map(|j| {
                    let i = j * nc + c;
                    s.wavelength_nm[i] * wdm.base_wavelength_nm[i] / twin_cal.base_wavelength_nm[i]
                })
                .collect()
        })
        .collect();
    PeakFrame {
        version: endotwin_hal::drivers::hyperion::PEAKS_VERSION,
        serial_number: serial,
        timestamp_s: (instrument_ns / Stamp::NS_PER_S as u128) as u32,
        timestamp_ns: (instrument_ns % Stamp::NS_PER_S as u128) as u32,
        channels,
    }
}

fn write_atomic(path: &Path, text: &str) -> Result<()> {
    if let Some(p) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(p).with_context(|| format!("creating {}", p.display()))?;
    }
    let tmp = path.with_extension("tmp~");
    fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

/// The robot configuration for the emulated devices: the scenario itself (its controller,
/// depth source, safety, goal, motor limits, camera, wheels and datasheet) with the
/// `[hardware]` of these devices. The twin-only tables are left out of the file (the robot
/// does not read them, and their relative paths would not resolve beside it); the oracle
/// depth source, which no robot has, becomes shading.
pub fn robot_config_for(s: &Scenario, a: &Addresses) -> Scenario {
    let mut r = s.clone();
    r.name = format!("{}-emulated", s.name);
    if r.depth.source == DepthSource::Oracle {
        r.depth.source = DepthSource::Shading;
    }
    r.hardware = Some(HardwareConfig {
        clock: ClockConfig {
            time_scale: a.time_scale,
            ..Default::default()
        },
        motors: MotorBus {
            port: a.dynamixel_port.clone(),
            baud: 57600,
            ids: a.dynamixel_ids,
            zero_ticks: Some(a.zero_ticks),
            // Generous for a pseudo-terminal on a shared machine (a real bus answers in ~2 ms).
            timeout_s: 0.2,
            // The emulated servos' Velocity Limit (44): the XM430-W350's factory 350.
            max_velocity_units: endotwin_hal::emulator::dynamixel_device::FACTORY_VELOCITY_LIMIT,
            interpolate_ticks: true,
        },
        fbg: FbgDevice {
            mode: FbgMode::Stream,
            command: a.hyperion_command.clone(),
            stream: a.hyperion_stream.clone(),
            calibration: a.fbg_calibration.clone(),
            timeout_s: 0.5,
        },
        camera: CameraDevice {
            kind: CameraKind::Mjpeg,
            url: Some(a.mjpeg_url.clone()),
            device: None,
            fourcc: "MJPG".into(),
            timeout_s: 1.0,
            intrinsics: None,
        },
        watchdog: Watchdog::default(),
    });
    r
}

/// `r` as robot.toml text: the tables the robot reads.
pub fn robot_toml_text(r: &Scenario) -> Result<String> {
    let mut table = toml::Table::try_from(r).context("writing robot.toml")?;
    table.retain(|k, _| crate::robot_config::ROBOT_TABLES.contains(&k));
    toml::to_string(&table).context("writing robot.toml")
}

/// Installs SIGINT and SIGTERM handlers that set the returned flag.
pub fn stop_flag() -> Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, flag.clone()).context("installing the signal handler")?;
    }
    Ok(flag)
}

struct TruthRow {
    t_ns: u64,
    active: bool,
    q: [f64; 3],
    tip: [f64; 3],
    progress_m: f64,
    insertion_m: f64,
    fmax: f64,
    pen_m: f64,
    bending_j: f64,
    torsion_j: f64,
}

/// Runs the emulator until a stop; returns the ground-truth metrics (also written to
/// `out/truth.json`).
pub fn run(scenario: &Scenario, base_dir: &Path, opts: &EmulateOptions) -> Result<TruthMetrics> {
    check_options(opts)?;
    let mut s = scenario.clone();
    if let Some(seed) = opts.seed {
        s.seed = seed;
    }
    let stop = stop_flag()?;
    let twin = Twin::new(&s.twin, s.seed, base_dir).context("building the twin")?;
    let twin_cal = twin.fbg_calibration().clone();
    let wdm = wdm_calibration(&twin_cal, opts.grating_window_nm);
    fs::create_dir_all(&opts.out).with_context(|| format!("creating {}", opts.out.display()))?;
    let out = absolute(&opts.out);
    let devices = Devices::start(&s, opts, &wdm)?;
    let mut world = World::new(&s, opts, twin, twin_cal, wdm, &devices)?;
    // The state at t = 0 is on the devices before the addresses go out, so that a client
    // finds data at once.
    publish_addresses(&s, opts, &out, &world.wdm, &devices, &world.twin)?;
    let Devices {
        hyperion,
        mjpeg,
        bus_stop,
        bus_thread,
        ..
    } = devices;

    let launch = Instant::now();
    let mut t0 = Instant::now();
    // Hold at t = 0 (re-publishing the first frame and FBG sample so that drivers can
    // connect) until the first motion command, unless --free-run.
    let mut held = !opts.free_run;
    let mut last_hold_publish = Instant::now() - Duration::from_secs(1);
    let stop_reason = loop {
        if let Some(why) = stop_requested(&stop, opts, launch) {
            break why;
        }
        if held {
            if world.motion_commanded() {
                held = false;
                world.m.held_s = launch.elapsed().as_secs_f64();
                t0 = Instant::now();
            } else {
                world.hold(launch, &mut last_hold_publish);
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
        }
        let target_ns = (t0.elapsed().as_nanos() as f64 * opts.time_scale) as u64;
        let now_ns = world.twin.time_ns();
        if target_ns < now_ns + world.dt_ns {
            let ahead = (now_ns + world.dt_ns - target_ns) as f64 / opts.time_scale;
            std::thread::sleep(Duration::from_nanos(
                (ahead as u64).clamp(100_000, 2_000_000),
            ));
            continue;
        }
        world.step(target_ns)?;
        world.note_lag(t0, now_ns);
    };
    bus_stop.store(true, Ordering::SeqCst);
    let _ = bus_thread.join();
    drop(hyperion);
    drop(mjpeg);
    world.finish(stop_reason, launch, &out)
}

/// Why the emulator should stop now, if it should: a signal, the stop file, `--duration`.
fn stop_requested(stop: &AtomicBool, opts: &EmulateOptions, launch: Instant) -> Option<String> {
    if stop.load(Ordering::SeqCst) {
        return Some("signal".into());
    }
    if let Some(f) = opts.stop_file.as_ref().filter(|f| f.exists()) {
        return Some(format!("stop file {}", f.display()));
    }
    opts.duration_s
        .is_some_and(|d| launch.elapsed().as_secs_f64() >= d)
        .then(|| "duration".into())
}

/// The emulated world: the twin behind the devices' shared state (the bus's registers, the
/// interrogator's buffer, the camera's latest frame), and the session's ground truth.
struct World {
    twin: Twin,
    twin_cal: FbgCalibration,
    wdm: FbgCalibration,
    units: Units,
    time_scale: f64,
    motors: Arc<Mutex<MotorShared>>,
    peaks: Arc<Mutex<PeakBuffer>>,
    frames: Arc<Mutex<Option<CameraFrame>>>,
    /// The instrument's clock at launch (ns since the Unix epoch): launch time plus world
    /// time, with the hold before the first motion command on it too, so it never runs
    /// backwards.
    clock_base_ns: u128,
    acq_period_ns: u64,
    acq_serial: u64,
    /// Instrument time of the hold's acquisitions (world-time ns from launch); the world's
    /// own acquisitions follow it.
    hold_acq_ns: u64,
    first_frame: Option<CameraFrame>,
    first_sample: Option<endotwin_hal::FbgSample>,
    dt_ns: u64,
    frame_period_ns: u64,
    next_frame_ns: u64,
    rows: Vec<TruthRow>,
    m: TruthMetrics,
    active_since_frame: bool,
}

impl World {
    /// The world at t = 0, its first frame, FBG acquisition and motor positions published.
    fn new(
        s: &Scenario,
        opts: &EmulateOptions,
        mut twin: Twin,
        twin_cal: FbgCalibration,
        wdm: FbgCalibration,
        devices: &Devices,
    ) -> Result<Self> {
        let err = |e: endotwin_sim::twin::TwinError| anyhow::anyhow!("{e}");
        let units = Units {
            wheel_radius_m: s.twin.wheels.radius_m,
            zero_ticks: ZERO_TICKS,
        };
        let first_frame = Camera::grab(&mut twin, Stamp::new(0, 0)).map_err(err)?;
        let first_sample = FbgInterrogator::read(&mut twin, Stamp::new(0, 0)).map_err(err)?;
        let clock_base_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let acq_period_ns = (1e9 / s.twin.fbg.rate_hz.max(1e-3)).round().max(1.0) as u64;
        if let (Some(sample), Ok(mut g)) = (&first_sample, devices.peaks.lock()) {
            g.push(peak_frame(sample, &twin_cal, &wdm, 0, clock_base_ns));
        }
        let st0 = Motors::state(&mut twin).map_err(err)?;
        if let Ok(mut g) = devices.motors.lock() {
            for k in 0..3 {
                g.ticks[k] = units.position_ticks(k, st0.position[k]).round() as i32;
            }
        }
        if let (Some(f), Ok(mut g)) = (&first_frame, devices.frames.lock()) {
            *g = Some(f.clone());
        }
        let frame_period_ns = s.control_period_ns();
        let m = TruthMetrics {
            scenario: s.name.clone(),
            seed: s.seed,
            time_scale: opts.time_scale,
            frames: first_frame.is_some() as u64,
            fbg_samples: first_sample.is_some() as u64,
            start_progress_m: twin.truth().progress_m,
            ..Default::default()
        };
        Ok(Self {
            units,
            time_scale: opts.time_scale,
            motors: devices.motors.clone(),
            peaks: devices.peaks.clone(),
            frames: devices.frames.clone(),
            clock_base_ns,
            acq_period_ns,
            acq_serial: 0,
            hold_acq_ns: acq_period_ns,
            next_frame_ns: if first_frame.is_some() {
                frame_period_ns
            } else {
                0
            },
            first_frame,
            first_sample,
            dt_ns: Stamp::ns_from_seconds(s.twin.physics.dt_s).max(1),
            frame_period_ns,
            rows: Vec::new(),
            m,
            active_since_frame: false,
            twin,
            twin_cal,
            wdm,
        })
    }

    /// Whether the bus has a servo with torque on and a non-zero goal velocity.
    fn motion_commanded(&self) -> bool {
        self.motors
            .lock()
            .map(|g| (0..3).any(|k| g.torque[k] && g.goal_units[k] != 0))
            .unwrap_or(true)
    }

    /// While held at t = 0: the first frame re-published once a period, and the held fibre
    /// acquired at the interrogator's scan rate (every acquisition, consecutive serial
    /// numbers, its own clock).
    fn hold(&mut self, launch: Instant, last_publish: &mut Instant) {
        let period = Duration::from_secs_f64(self.frame_period_ns as f64 * 1e-9 / self.time_scale);
        if last_publish.elapsed() >= period {
            *last_publish = Instant::now();
            if let (Some(f), Ok(mut g)) = (&self.first_frame, self.frames.lock()) {
                *g = Some(f.clone());
            }
        }
        let due_ns = (launch.elapsed().as_nanos() as f64 * self.time_scale) as u64;
        if let (Some(sample), Ok(mut g)) = (&self.first_sample, self.peaks.lock()) {
            while self.hold_acq_ns <= due_ns {
                self.acq_serial += 1;
                g.push(peak_frame(
                    sample,
                    &self.twin_cal,
                    &self.wdm,
                    self.acq_serial,
                    self.clock_base_ns + self.hold_acq_ns as u128,
                ));
                self.hold_acq_ns += self.acq_period_ns;
            }
        }
    }

    /// One step of the world toward `target_ns`: the bus's goal velocities drive the twin for
    /// at most one physics step (stopping exactly at the next exposure, as `endotwin run`
    /// renders at k x period), then the FBG acquisitions, the motor registers and, at an
    /// exposure, the camera frame and a row of ground truth are published.
    fn step(&mut self, target_ns: u64) -> Result<()> {
        let err = |e: endotwin_sim::twin::TwinError| anyhow::anyhow!("{e}");
        let now_ns = self.twin.time_ns();
        let v = self.bus_command()?;
        if v.iter().any(|x| *x != 0.0) {
            self.active_since_frame = true;
        }
        Motors::command(
            &mut self.twin,
            &MotorCommand {
                stamp: Stamp::new(now_ns, 0),
                velocity: v,
            },
        )
        .map_err(err)?;
        self.twin.advance_to(
            target_ns
                .min(now_ns + self.dt_ns)
                .min(self.next_frame_ns.max(now_ns + self.dt_ns)),
        );
        let t_ns = self.twin.time_ns();
        while let Some(sample) =
            FbgInterrogator::read(&mut self.twin, Stamp::new(t_ns, 0)).map_err(err)?
        {
            self.m.fbg_samples += 1;
            self.acq_serial += 1;
            let at = self.clock_base_ns + (self.hold_acq_ns + sample.stamp.t_ns) as u128;
            if let Ok(mut g) = self.peaks.lock() {
                g.push(peak_frame(
                    &sample,
                    &self.twin_cal,
                    &self.wdm,
                    self.acq_serial,
                    at,
                ));
            }
        }
        let st = Motors::state(&mut self.twin).map_err(err)?;
        self.publish_motor_state(&st);
        if t_ns + self.dt_ns > self.next_frame_ns {
            self.expose(t_ns, st.position)?;
        }
        Ok(())
    }

    /// The velocities the bus asks for (velocity mode; torque off = no drive).
    fn bus_command(&self) -> Result<[f64; 3]> {
        let (goal, torque) = match self.motors.lock() {
            Ok(g) => (g.goal_units, g.torque),
            Err(_) => anyhow::bail!("the Dynamixel bus thread panicked"),
        };
        Ok(std::array::from_fn(|k| {
            if torque[k] {
                self.units.velocity(k, goal[k])
            } else {
                0.0
            }
        }))
    }

    /// Present position and velocity into the servos' registers.
    fn publish_motor_state(&mut self, st: &endotwin_hal::MotorState) {
        if let Ok(mut g) = self.motors.lock() {
            for k in 0..3 {
                g.ticks[k] = self
                    .units
                    .position_ticks(k, st.position[k])
                    .round()
                    .clamp(i32::MIN as f64, i32::MAX as f64) as i32;
                g.vel_units[k] = self
                    .units
                    .velocity_units(k, st.velocity[k])
                    .round()
                    .clamp(-1e9, 1e9) as i32;
            }
            self.m.motor_commands = g.commands;
        }
    }

    /// One camera exposure at `t_ns`, and its row of ground truth.
    fn expose(&mut self, t_ns: u64, q: [f64; 3]) -> Result<()> {
        let stamp = Stamp::new(t_ns, self.m.frames);
        let p = self.frame_period_ns;
        self.next_frame_ns += p * (t_ns.saturating_sub(self.next_frame_ns) / p + 1);
        if let Some(f) = Camera::grab(&mut self.twin, stamp).map_err(|e| anyhow::anyhow!("{e}"))? {
            self.m.frames += 1;
            if let Ok(mut g) = self.frames.lock() {
                *g = Some(f);
            }
        }
        let tr = self.twin.truth();
        let tip = tr.camera.translation.vector;
        self.rows.push(TruthRow {
            t_ns,
            active: std::mem::take(&mut self.active_since_frame),
            q,
            tip: [tip[0], tip[1], tip[2]],
            progress_m: tr.progress_m,
            insertion_m: tr.insertion_m,
            fmax: tr.max_contact_force_n(),
            pen_m: tr.max_penetration_m,
            bending_j: tr.bending_energy_j,
            torsion_j: tr.torsion_energy_j,
        });
        Ok(())
    }

    /// How far the world is behind the scaled wall clock after a step that began at
    /// `step_start_ns`.
    fn note_lag(&mut self, t0: Instant, step_start_ns: u64) {
        let wall_ns = (t0.elapsed().as_nanos() as f64 * self.time_scale) as u64;
        let now_ns = self.twin.time_ns();
        let lag = wall_ns.saturating_sub(now_ns);
        self.m.max_lag_ms = self.m.max_lag_ms.max(lag as f64 * 1e-6);
        if lag > 2 * self.frame_period_ns {
            self.m.behind_s += (now_ns - step_start_ns) as f64 * 1e-9;
        }
    }

    /// The ground truth over the session (from the first to the last frame with motion
    /// commanded), written to `truth.csv` and `truth.json`.
    fn finish(mut self, stop_reason: String, launch: Instant, out: &Path) -> Result<TruthMetrics> {
        let m = &mut self.m;
        m.stop_reason = stop_reason;
        m.wall_time_s = launch.elapsed().as_secs_f64();
        m.world_time_s = self.twin.time_ns() as f64 * 1e-9;
        let end = self.twin.truth();
        m.progress_m = end.progress_m;
        m.insertion_m = end.insertion_m;
        m.q3_m = end.q[2];
        session_truth(m, &self.rows, self.frame_period_ns);
        write_atomic(&out.join("truth.csv"), &truth_csv(&self.rows))?;
        write_atomic(&out.join("truth.json"), &serde_json::to_string_pretty(&m)?)?;
        if m.max_lag_ms > 2.0 * self.frame_period_ns as f64 * 1e-6 {
            eprintln!(
                "warning: the emulated world fell behind the wall clock by up to {:.0} ms ({:.1} s of world time more than two frames behind): this machine cannot simulate at --time-scale {}; lower it (and the robot's hardware.clock.time_scale)",
                m.max_lag_ms, m.behind_s, self.time_scale
            );
        }
        Ok(self.m)
    }
}

/// Refuses a time scale outside (0, 1] and a grating window that is not positive.
fn check_options(opts: &EmulateOptions) -> Result<()> {
    if !(opts.time_scale.is_finite() && opts.time_scale > 0.0 && opts.time_scale <= 1.0) {
        anyhow::bail!("--time-scale must be in (0, 1], got {}", opts.time_scale);
    }
    if !(opts.grating_window_nm.is_finite() && opts.grating_window_nm > 0.0) {
        anyhow::bail!(
            "--grating-window-nm must be positive, got {}",
            opts.grating_window_nm
        );
    }
    Ok(())
}

/// The emulated devices: the Dynamixel bus (a thread on a pseudo-terminal), the Hyperion
/// interrogator and the MJPEG camera, with the state they serve.
struct Devices {
    motors: Arc<Mutex<MotorShared>>,
    peaks: Arc<Mutex<PeakBuffer>>,
    frames: Arc<Mutex<Option<CameraFrame>>>,
    hyperion: HyperionServer<PeakLink>,
    mjpeg: MjpegServer,
    pty: PathBuf,
    bus_stop: Arc<AtomicBool>,
    bus_thread: std::thread::JoinHandle<()>,
}

impl Devices {
    /// Binds the servers (the Hyperion ports falling back to ephemeral ones when taken) and
    /// starts the bus thread.
    fn start(s: &Scenario, opts: &EmulateOptions, wdm: &FbgCalibration) -> Result<Devices> {
        let motors = Arc::new(Mutex::new(MotorShared::default()));
        // The instrument's acquisition buffer (2 s at 1 kHz): the streaming port sends all of it.
        let peaks = Arc::new(Mutex::new(PeakBuffer::new(2000)));
        let frames = Arc::new(Mutex::new(None));
        let lo = |port| SocketAddr::from(([127, 0, 0, 1], port));
        let link = || PeakLink {
            buffer: peaks.clone(),
            channels: wdm.n_cores() as u32,
            max_peaks: wdm.n_gratings() as u32,
        };
        let hopts = HyperionServerOptions {
            scan_speed_hz: s.twin.fbg.rate_hz.round() as u32,
            ..Default::default()
        };
        let hyperion = match HyperionServer::bind_pair(
            lo(opts.hyperion_port),
            lo(if opts.hyperion_port == 0 {
                0
            } else {
                opts.hyperion_port.wrapping_add(1)
            }),
            link(),
            hopts.clone(),
        ) {
            Ok(h) => h,
            Err(e) if opts.hyperion_port != 0 && e.kind() == std::io::ErrorKind::AddrInUse => {
                let h = HyperionServer::bind_pair(lo(0), lo(0), link(), hopts)
                    .context("binding the Hyperion server on ephemeral ports")?;
                eprintln!(
                    "endotwin emulate: the Hyperion ports {} / {} are taken ({e}); serving on {} / {} instead (vendor tools: pass these ports)",
                    opts.hyperion_port,
                    opts.hyperion_port.wrapping_add(1),
                    h.command_addr().port(),
                    h.stream_addr().port()
                );
                h
            }
            Err(e) => {
                return Err(e).with_context(|| {
                    format!(
                        "binding the Hyperion server on ports {} / {}",
                        opts.hyperion_port,
                        opts.hyperion_port.wrapping_add(1)
                    )
                })
            }
        };
        let mjpeg = MjpegServer::bind(
            lo(opts.mjpeg_port),
            FrameLink(frames.clone()),
            MjpegServerOptions {
                quality: opts.jpeg_quality,
                ..Default::default()
            },
        )
        .context("binding the MJPEG server")?;
        let (mut master, pty) =
            open_pty().context("opening a pseudo-terminal for the Dynamixel bus")?;
        let bus_stop = Arc::new(AtomicBool::new(false));
        let bus_thread = {
            let (motors, bus_stop) = (motors.clone(), bus_stop.clone());
            std::thread::Builder::new()
                .name("dynamixel-bus".into())
                .spawn(move || {
                    let mut dev = DynamixelDevice::new(&SERVO_IDS, ServoLink(motors));
                    while !bus_stop.load(Ordering::SeqCst) {
                        if let Err(e) = dev.serve(&mut master, &bus_stop) {
                            tracing::warn!("dynamixel bus: {e}; serving again");
                            std::thread::sleep(Duration::from_millis(20));
                        }
                    }
                })?
        };
        Ok(Devices {
            motors,
            peaks,
            frames,
            hyperion,
            mjpeg,
            pty,
            bus_stop,
            bus_thread,
        })
    }
}

/// Writes the calibration sheet, a robot.toml and the addresses file, and prints the
/// addresses for a robot's configuration.
fn publish_addresses(
    s: &Scenario,
    opts: &EmulateOptions,
    out: &Path,
    wdm: &FbgCalibration,
    devices: &Devices,
    twin: &Twin,
) -> Result<()> {
    let Devices {
        hyperion,
        mjpeg,
        pty,
        ..
    } = devices;
    let cal_path = out.join("fbg-calibration.json");
    write_atomic(&cal_path, &serde_json::to_string_pretty(wdm)?)?;
    let robot_toml = out.join("robot.toml");
    let a = Addresses {
        hyperion_command: hyperion.command_addr().to_string(),
        hyperion_stream: hyperion.stream_addr().to_string(),
        dynamixel_port: pty.clone(),
        dynamixel_ids: SERVO_IDS,
        zero_ticks: ZERO_TICKS,
        wheel_radius_m: s.twin.wheels.radius_m,
        mjpeg_url: format!("http://{}/stream", mjpeg.addr()),
        camera_intrinsics: twin.intrinsics(),
        fbg_calibration: cal_path.clone(),
        robot_toml: robot_toml.clone(),
        time_scale: opts.time_scale,
        pid: std::process::id(),
    };
    let rc_text = robot_toml_text(&robot_config_for(s, &a))?;
    write_atomic(
        &robot_toml,
        &format!(
            "# robot.toml for `endotwin emulate` of scenario `{}`: the scenario's tables the robot\n# reads, and the [hardware] of the emulated devices (set goal.insertion_m to end on an\n# insertion).\n{rc_text}",
            s.name
        ),
    )?;
    let addresses_path = opts
        .addresses
        .clone()
        .unwrap_or_else(|| out.join("addresses.json"));
    let addr_text = if addresses_path.extension().is_some_and(|e| e == "toml") {
        toml::to_string(&a)?
    } else {
        serde_json::to_string_pretty(&a)?
    };
    write_atomic(&addresses_path, &addr_text)?;
    println!(
        "endotwin emulate: scenario `{}` (seed {}), world at {} x wall-clock time",
        s.name, s.seed, opts.time_scale
    );
    println!(
        "  [hardware.fbg]     command = \"{}\"  stream = \"{}\"  calibration = \"{}\"",
        a.hyperion_command,
        a.hyperion_stream,
        cal_path.display()
    );
    println!(
        "  [hardware.motors]  port = \"{}\"  ids = {:?}  zero_ticks = {:?}  wheel_radius_m = {}",
        pty.display(),
        SERVO_IDS,
        ZERO_TICKS,
        a.wheel_radius_m
    );
    println!(
        "  [hardware.camera]  kind = \"mjpeg\"  url = \"{}\"",
        a.mjpeg_url
    );
    println!("  [hardware.clock]   time_scale = {}", opts.time_scale);
    println!(
        "  complete robot configuration: {}  (addresses: {})",
        robot_toml.display(),
        addresses_path.display()
    );
    println!(
        "  stop with Ctrl-C{}",
        opts.stop_file
            .as_ref()
            .map(|f| format!(" or by creating {}", f.display()))
            .unwrap_or_default()
    );
    let _ = std::io::stdout().flush();
    Ok(())
}

/// Ground truth over the session, from the first to the last frame with motion commanded:
/// its duration, the tip path, the contact force, energies and penetration.
fn session_truth(m: &mut TruthMetrics, rows: &[TruthRow], frame_period_ns: u64) {
    let first = rows.iter().position(|r| r.active);
    let last = rows.iter().rposition(|r| r.active);
    let dt_s = frame_period_ns as f64 * 1e-9;
    if let (Some(a), Some(b)) = (first, last) {
        let sess = &rows[a..=(b + 1).min(rows.len() - 1)];
        m.session_s = (sess[sess.len() - 1].t_ns - sess[0].t_ns) as f64 * 1e-9;
        let mut pen: f64 = 0.0;
        for (i, r) in sess.iter().enumerate() {
            if i > 0 {
                let p = &sess[i - 1].tip;
                m.l_et_mm += ((r.tip[0] - p[0]).powi(2)
                    + (r.tip[1] - p[1]).powi(2)
                    + (r.tip[2] - p[2]).powi(2))
                .sqrt()
                    * 1e3;
            }
            m.contact_force_n.push(r.fmax, dt_s);
            m.bending_energy_j.push(r.bending_j, dt_s);
            m.torsion_energy_j.push(r.torsion_j, dt_s);
            pen = pen.max(r.pen_m);
        }
        m.max_penetration_mm = pen * 1e3;
    }
}

/// `truth.csv`: one row per frame.
fn truth_csv(rows: &[TruthRow]) -> String {
    let mut csv = String::from("t_ns,active,q1_rad,q2_rad,q3_m,tip_x_m,tip_y_m,tip_z_m,progress_m,insertion_m,max_contact_n,max_penetration_m,bending_j,torsion_j\n");
    for r in rows {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.t_ns,
            r.active as u8,
            r.q[0],
            r.q[1],
            r.q[2],
            r.tip[0],
            r.tip[1],
            r.tip[2],
            r.progress_m,
            r.insertion_m,
            r.fmax,
            r.pen_m,
            r.bending_j,
            r.torsion_j
        ));
    }
    csv
}

#[cfg(test)]
mod tests {
    use super::*;
    use endotwin_hal::drivers::hyperion::{decode_peaks, encode_peaks, map_peaks};
    use endotwin_hal::{CoreSpec, FbgSample};

    #[test]
    fn wdm_plan_preserves_every_relative_shift_through_the_protocol() {
        let (nc, ng) = (4, 50);
        let twin_cal = FbgCalibration {
            cores: (0..nc)
                .map(|i| CoreSpec {
                    radius_m: if i == 0 { 0.0 } else { 35e-6 },
                    angle_rad: i as f64,
                })
                .collect(),
            grating_s_m: (0..ng).map(|j| 0.01 * (j as f64 + 0.5)).collect(),
            base_wavelength_nm: vec![1530.0; nc * ng],
            photoelastic: 0.22,
            thermal_per_k: 6.7e-6,
            spin_rad_per_m: 314.0,
            sensed_length_m: 0.5,
            active_length_m: 0.1,
        };
        let wdm = wdm_calibration(&twin_cal, 4.0);
        wdm.validate().unwrap();
        // Strains of +-1.2e-3 alternating between neighbours (a spun core in a tight bend).
        let wl: Vec<f64> = (0..nc * ng)
            .map(|i| 1530.0 * (1.0 + 0.78 * 1.2e-3 * if (i / nc) % 2 == 0 { 1.0 } else { -1.0 }))
            .collect();
        let mut valid = vec![true; nc * ng];
        valid[7 * nc + 2] = false; // one grating without a peak
        let s = FbgSample {
            stamp: Stamp::new(5, 9),
            n_cores: nc,
            n_gratings: ng,
            wavelength_nm: wl.clone(),
            valid,
        };
        let f = peak_frame(&s, &twin_cal, &wdm, 42, 1_700_000_000_123_456_789);
        assert_eq!(
            (f.timestamp_s, f.timestamp_ns),
            (1_700_000_000, 123_456_789)
        );
        assert_eq!(f.serial_number, 42);
        let back = map_peaks(
            &decode_peaks(&encode_peaks(&f).unwrap()).unwrap(),
            &wdm,
            Stamp::default(),
        );
        for j in 0..ng {
            for c in 0..nc {
                let i = j * nc + c;
                if j == 7 && c == 2 {
                    assert!(!back.usable(j, c));
                    continue;
                }
                let rel_twin = wl[i] / twin_cal.base_wavelength_nm[i] - 1.0;
                let rel_robot = back.wavelength_nm[i] / wdm.base_wavelength_nm[i] - 1.0;
                assert!(
                    (rel_twin - rel_robot).abs() < 1e-12,
                    "grating {j} core {c}: {rel_twin} vs {rel_robot}"
                );
            }
        }
    }
}
