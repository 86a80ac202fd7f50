//! The robot path end to end: `endotwin emulate` (the twin behind the real Hyperion,
//! Dynamixel and MJPEG protocols) and `endotwin robot` against it, on Task 1 shortened, with
//! the metrics compared to `endotwin run` on the same scenario, seed and depth source.
//!
//! The emulated world runs on the wall clock in slow motion (`--time-scale`, the robot's
//! `clock.time_scale` matches): a third of the real-time factor `endotwin run` just measured
//! on this machine, clamped to 0.1..0.25, so that a loaded 2-core CI machine keeps up (the
//! emulator plus the robot need about the CPU of the twin run). Real-time pacing makes
//! the robot side nondeterministic, and the hardware path differs from the twin's ideal
//! devices in two ways: servo velocity resolution (0.229 rpm = 0.024 rad/s at the pulleys,
//! comparable to the controller's deflection commands) and camera latency (the robot sees the
//! newest frame, 0 to 1 period old, through JPEG). The FBG stream carries every acquisition,
//! as in the twin. The robot's command therefore reaches its motors some fraction of a frame
//! period after the twin's would, and the controller is sensitive to that: on this scenario a
//! twin run with 33 ms of command latency (`faults.command_latency`) has a mean image error
//! 5 x the ideal run's and touches the wall (0.9 N), with 10 or 66 ms it is near the ideal's.
//! So the references are the twin run (seeds s, s+1, s+2) and the twin run with a third, two
//! thirds and all of a frame period of command latency (the robot's lies between 0 and one
//! period), and the image error, contact force and tip path are bounded by that envelope.
//! The tolerances are bounds on physical consistency (where the scope ends up, how hard it
//! pushed) rather than on the path taken; each states its measured value in the report and in
//! the assertion message.
//!
//! Processes are torn down on every exit path (a guard kills them on panic).

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_endotwin");
/// Control-time limit of the robot session, s.
const ROBOT_TIME_LIMIT_S: f64 = 40.0;

/// Kills the children it holds when dropped (test failure or success alike).
struct Guard(Vec<(String, Child)>);

impl Drop for Guard {
    fn drop(&mut self) {
        for (name, c) in self.0.iter_mut() {
            if let Ok(None) = c.try_wait() {
                let _ = c.kill();
                let _ = c.wait();
                eprintln!("killed {name}");
            }
        }
    }
}

fn wait_exit(c: &mut Child, timeout: Duration, what: &str) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(s) = c.try_wait().expect("try_wait") {
            return s;
        }
        if t0.elapsed() > timeout {
            let _ = c.kill();
            let _ = c.wait();
            panic!("{what} did not finish within {} s", timeout.as_secs());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn json(p: &Path) -> Value {
    let t = fs::read_to_string(p).unwrap_or_else(|e| panic!("reading {}: {e}", p.display()));
    serde_json::from_str(&t).unwrap_or_else(|e| panic!("parsing {}: {e}", p.display()))
}

fn f(v: &Value, path: &str) -> f64 {
    path.split('.')
        .fold(v, |v, k| &v[k])
        .as_f64()
        .unwrap_or_else(|| panic!("missing number {path} in {v}"))
}

fn tail(p: &Path) -> String {
    let t = fs::read_to_string(p).unwrap_or_default();
    t.lines()
        .rev()
        .take(30)
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect::<Vec<_>>()
        .join("\n")
}

/// Task 1 shortened: 40 mm of progress from the start (0.15 m), 30 s, shading depth.
fn short_task1(dir: &Path) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = fs::read_to_string(root.join("scenarios/task1.toml")).expect("scenarios/task1.toml");
    assert!(
        text.contains("time_limit_s = 600.0"),
        "task1.toml changed: update this test's override"
    );
    let text = text.replace(
        "time_limit_s = 600.0",
        "progress_m = 0.19\ntime_limit_s = 30.0",
    ) + "\n[depth]\nsource = \"shading\"\n";
    let p = dir.join("task1-short.toml");
    fs::write(&p, text).unwrap();
    p
}

/// `scen` with every command reaching the motors `latency_s` late.
fn with_command_latency(scen: &Path, latency_s: f64) -> PathBuf {
    let text = fs::read_to_string(scen).unwrap()
        + &format!(
            "\n[faults.command_latency]\nstart_s = 0.0\nduration_s = 1.0e6\nlatency_s = {latency_s}\n"
        );
    let p = scen.with_file_name(format!("task1-short-latency-{:.0}ms.toml", latency_s * 1e3));
    fs::write(&p, text).unwrap();
    p
}

/// One reference twin run of the comparison.
struct Reference {
    what: String,
    metrics: Value,
}

fn twin_run(scen: &Path, out: &Path, seed: Option<u64>, xdg: &str) -> Value {
    let mut c = Command::new(BIN);
    c.args(["run"]).arg(scen).arg("--out").arg(out);
    if let Some(s) = seed {
        c.args(["--seed", &s.to_string()]);
    }
    let st = c
        .env("XDG_RUNTIME_DIR", xdg)
        .status()
        .expect("endotwin run");
    assert!(
        st.success(),
        "endotwin run failed on {} (seed {seed:?})",
        scen.display()
    );
    json(&out.join("metrics.json"))
}

/// The robot-against-emulator comparison runs in scaled real time: its figures depend on the
/// CPU it gets, so the other closed-loop test of this binary does not run beside it. With the
/// two side by side on a 2-core machine one run gave a robot mean ||e|| of 28 px (tolerance
/// 26 px); others 7-15 px.
static REAL_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn robot_against_emulator_matches_the_twin_run() {
    let _real_time = REAL_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(format!("endotwin-robot-test-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    let scen = short_task1(&dir);
    let xdg = std::env::var("XDG_RUNTIME_DIR").unwrap_or_else(|_| dir.display().to_string());

    // 1. The twin run (deterministic): the reference.
    let run = twin_run(&scen, &dir.join("run"), None, &xdg);
    let goal_q3 = f(&run, "encoder_insertion_m");
    let time_scale = (f(&run, "real_time_factor") / 3.0).clamp(0.1, 0.25);
    // The envelope: the same run with the next two seeds (the camera's and the FBG's noise
    // streams only; same start, phantom and friction), and with the robot's range of command
    // latency (0 to one camera period).
    let seed = f(&run, "seed") as u64;
    let period_s = 1.0 / 30.0;
    let mut refs = vec![Reference {
        what: format!("seed {seed}"),
        metrics: run.clone(),
    }];
    for k in 1..=2u64 {
        let out = dir.join(format!("run-seed{}", seed + k));
        refs.push(Reference {
            what: format!("seed {}", seed + k),
            metrics: twin_run(&scen, &out, Some(seed + k), &xdg),
        });
    }
    for frac in [1.0 / 3.0, 2.0 / 3.0, 1.0f64] {
        let lat = (frac * period_s * 1e3).floor() * 1e-3;
        let out = dir.join(format!("run-latency-{:.0}ms", lat * 1e3));
        refs.push(Reference {
            what: format!("latency {:.0} ms", lat * 1e3),
            metrics: twin_run(&with_command_latency(&scen, lat), &out, None, &xdg),
        });
    }
    let l_et_runs: Vec<f64> = refs.iter().map(|r| f(&r.metrics, "l_et_mm")).collect();
    let most = |path: &str| {
        refs.iter()
            .map(|r| f(&r.metrics, path))
            .fold(f64::NEG_INFINITY, f64::max)
    };
    for r in &refs {
        eprintln!(
            "reference twin run, {:<16} L_et {:6.1} mm, mean ||e|| {:5.2} px, mean contact force {:.3} N, max {:.3} N",
            r.what,
            f(&r.metrics, "l_et_mm"),
            f(&r.metrics, "e_px.mean"),
            f(&r.metrics, "contact_force_n.mean"),
            f(&r.metrics, "contact_force_n.max"),
        );
    }
    let time_scale_arg = format!("{time_scale:.3}");
    eprintln!(
        "twin run real-time factor {:.2}: emulating at time scale {time_scale_arg}",
        f(&run, "real_time_factor")
    );

    // 2. The emulator.
    let emu_out = dir.join("emu");
    let stop = dir.join("STOP");
    let mut guard = Guard(Vec::new());
    let emu = Command::new(BIN)
        .args(["emulate"])
        .arg(&scen)
        .arg("--out")
        .arg(&emu_out)
        .args(["--time-scale", &time_scale_arg, "--duration", "1800"])
        .arg("--stop-file")
        .arg(&stop)
        .env("XDG_RUNTIME_DIR", &xdg)
        .stdout(fs::File::create(dir.join("emulate.log")).unwrap())
        .stderr(fs::File::create(dir.join("emulate.err")).unwrap())
        .spawn()
        .expect("spawning endotwin emulate");
    guard.0.push(("emulate".into(), emu));
    let addresses = emu_out.join("addresses.json");
    let t0 = Instant::now();
    while !addresses.exists() {
        if let Ok(Some(s)) = guard.0[0].1.try_wait() {
            panic!(
                "endotwin emulate exited early ({s}):\n{}",
                tail(&dir.join("emulate.err"))
            );
        }
        assert!(
            t0.elapsed() < Duration::from_secs(180),
            "no addresses from endotwin emulate within 180 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let a = json(&addresses);
    let robot_toml = PathBuf::from(a["robot_toml"].as_str().expect("robot_toml"));

    // 3. The robot against it, to the twin run's final encoder insertion.
    let rob_out = dir.join("robot");
    let rob = Command::new(BIN)
        .args(["robot", "--config"])
        .arg(&robot_toml)
        .arg("--out")
        .arg(&rob_out)
        .arg("--rrd")
        .arg(dir.join("robot.rrd"))
        .args([
            "--insertion-goal",
            &goal_q3.to_string(),
            "--time-limit",
            &ROBOT_TIME_LIMIT_S.to_string(),
        ])
        .stdout(fs::File::create(dir.join("robot.log")).unwrap())
        .stderr(fs::File::create(dir.join("robot.err")).unwrap())
        .spawn()
        .expect("spawning endotwin robot");
    guard.0.push(("robot".into(), rob));
    // The control-time limit in wall time, plus connecting.
    let wall_limit = Duration::from_secs_f64(ROBOT_TIME_LIMIT_S / time_scale + 120.0);
    let rs = wait_exit(&mut guard.0[1].1, wall_limit, "endotwin robot");
    fs::write(&stop, b"").unwrap();
    let es = wait_exit(
        &mut guard.0[0].1,
        Duration::from_secs(60),
        "endotwin emulate",
    );
    assert!(
        es.success(),
        "endotwin emulate failed:\n{}",
        tail(&dir.join("emulate.err"))
    );
    assert!(
        rs.success(),
        "the robot session failed ({rs}):\n{}\n{}",
        tail(&dir.join("robot.log")),
        tail(&dir.join("robot.err"))
    );

    let rob = json(&rob_out.join("metrics.json"));
    let truth = json(&emu_out.join("truth.json"));
    let trace = fs::read_to_string(rob_out.join("trace.csv")).unwrap();
    let header = trace.lines().next().unwrap();
    assert!(
        !header.contains("progress"),
        "the robot trace has no truth columns"
    );
    // Its first columns are the twin trace's loop columns, by name and in order.
    let twin_header = fs::read_to_string(dir.join("run").join("trace.csv")).unwrap();
    let twin_cols: Vec<&str> = twin_header.lines().next().unwrap().split(',').collect();
    let robot_cols: Vec<&str> = header.split(',').collect();
    let n = endotwin::trace::LOOP_COLUMNS;
    assert_eq!(robot_cols[..n], twin_cols[..n], "{header}");
    let modes = trace
        .lines()
        .skip(1)
        .filter_map(|l| {
            l.split(',').nth(
                robot_cols
                    .iter()
                    .position(|c| *c == "supervisor_mode")
                    .unwrap(),
            )
        })
        .collect::<std::collections::BTreeSet<_>>();
    assert!(
        modes.contains("nominal"),
        "supervisor modes in the robot trace: {modes:?}"
    );
    assert_eq!(rob["depth_source"], "shading");
    assert_eq!(rob["success"], true);
    // The session's recording: the twin's layout without truth, on both timelines.
    let rrd =
        endotwin::record::inspect(&dir.join("robot.rrd")).expect("the robot's recording decodes");
    for e in [
        "world/scope/fbg",
        "world/camera",
        "world/camera/image",
        "world/camera/depth/vden",
        "world/camera/roi/current",
    ] {
        assert!(
            rrd.entities
                .keys()
                .any(|k| k.trim_start_matches('/').starts_with(e)),
            "robot recording lacks {e}: {:?}",
            rrd.entities.keys()
        );
    }
    assert!(
        !rrd.entities.keys().any(|k| k.contains("truth")),
        "a robot recording has no truth: {:?}",
        rrd.entities.keys()
    );
    assert!(
        rrd.timelines.contains("sim_time") && rrd.timelines.contains("frame"),
        "timelines {:?}",
        rrd.timelines
    );

    let figures = [
        ("T_in (s)", f(&run, "t_in_s"), f(&rob, "t_in_s")),
        (
            "final progress (m)",
            f(&run, "progress_m"),
            f(&truth, "progress_m"),
        ),
        (
            "final insertion (m)",
            f(&run, "insertion_m"),
            f(&truth, "insertion_m"),
        ),
        ("L_et (mm)", f(&run, "l_et_mm"), f(&truth, "l_et_mm")),
        (
            "mean contact force (N)",
            f(&run, "contact_force_n.mean"),
            f(&truth, "contact_force_n.mean"),
        ),
        (
            "max contact force (N)",
            f(&run, "contact_force_n.max"),
            f(&truth, "contact_force_n.max"),
        ),
        (
            "mean bending energy (J)",
            f(&run, "bending_energy_j.mean"),
            f(&truth, "bending_energy_j.mean"),
        ),
        (
            "mean ||e|| (px)",
            f(&run, "e_px.mean"),
            f(&rob, "e_px.mean"),
        ),
        (
            "mean FBG energy (J)",
            f(&run, "fbg_energy_j.mean"),
            f(&rob, "fbg_energy_j.mean"),
        ),
        (
            "max penetration (mm)",
            f(&run, "max_penetration_mm"),
            f(&truth, "max_penetration_mm"),
        ),
    ];
    eprintln!(
        "{:<26} {:>12} {:>12} {:>8}",
        "figure", "endotwin run", "robot", "ratio"
    );
    for (name, r, b) in figures {
        eprintln!(
            "{name:<26} {r:>12.5} {b:>12.5} {:>8.3}",
            if r != 0.0 { b / r } else { f64::NAN }
        );
    }
    eprintln!(
        "robot clock: {} overruns, max {:.1} ms late; emulator max lag {:.1} ms; robot wall {:.1} s",
        f(&rob, "clock.overruns"),
        f(&rob, "clock.max_late_ms"),
        f(&truth, "max_lag_ms"),
        f(&rob, "wall_time_s")
    );

    // Where the scope ended up: the robot stops at the run's final encoder insertion, so the
    // true progress must agree to within the wheel slip and one step of insertion (5 mm).
    let dp = (f(&truth, "progress_m") - f(&run, "progress_m")).abs();
    assert!(
        dp < 0.005,
        "final progress differs by {:.1} mm (tolerance 5 mm)",
        dp * 1e3
    );
    // How hard it pushed: the mean contact force within 35 % of the envelope's largest (the
    // robot's path differs; the wall it slides along is the same). The peak is one sample: it
    // must stay below the safety limit the twin run enforces (5 N, Task 1's default), which
    // the robot cannot measure.
    let (fr, fb) = (
        most("contact_force_n.mean"),
        f(&truth, "contact_force_n.mean"),
    );
    assert!(
        fb <= 1.35 * fr + 0.05,
        "mean contact force {fb:.3} N vs at most {fr:.3} N in the twin runs (tolerance 35 % + 0.05 N)"
    );
    let fb = f(&truth, "contact_force_n.max");
    assert!(
        fb < 5.0,
        "max contact force {fb:.3} N reached the twin's safety limit 5 N"
    );
    assert!(
        f(&truth, "max_penetration_mm") <= most("max_penetration_mm") + 0.5,
        "penetration within 0.5 mm of the twin runs'"
    );
    // The tip path, against the mean of the reference runs. On a 40 mm goal it is mostly the
    // adaptive servo's exploration while it learns the image Jacobian from zero weights, which
    // is chaotic: seeds and latency spread it by about +-25 % (128-216 mm), so the bound is
    // at most 2 x, and not below half (the robot cannot skip the motion the twin needs).
    let lr = l_et_runs.iter().sum::<f64>() / l_et_runs.len() as f64;
    let lb = f(&truth, "l_et_mm");
    assert!(
        lb >= 0.5 * lr && lb <= 2.0 * lr,
        "L_et {lb:.0} mm vs the twin runs' mean {lr:.0} mm ({l_et_runs:.0?}; bounds 0.5 x to 2 x)"
    );
    // Time and image error: the hardware path is slower and less precise, within bounds.
    let (tr, tb) = (f(&run, "t_in_s"), f(&rob, "t_in_s"));
    assert!(
        tb <= 3.0 * tr + 3.0,
        "T_in {tb:.1} s vs {tr:.1} s (tolerance 3 x + 3 s)"
    );
    // The image error within a quarter (plus 5 px) of the envelope's worst: the robot's
    // latency is not known to the frame, and 33 ms of it alone multiplies the error by 5.
    let (er, eb) = (most("e_px.mean"), f(&rob, "e_px.mean"));
    assert!(
        eb <= 1.25 * er + 5.0,
        "mean ||e|| {eb:.1} px vs at most {er:.1} px in the twin runs (tolerance 25 % + 5 px)"
    );
    // The robot's FBG (through the Hyperion protocol and the WDM plan) measures the twin's
    // true elastic energy of the same session: within 25 % plus 0.5 mJ.
    let (et, eb) = (
        f(&truth, "bending_energy_j.mean") + f(&truth, "torsion_energy_j.mean"),
        f(&rob, "fbg_energy_j.mean"),
    );
    assert!(
        (eb - et).abs() <= 0.25 * et + 5e-4,
        "robot FBG energy {eb:.5} J vs the twin's truth {et:.5} J (tolerance 25 % + 0.5 mJ)"
    );
    drop(guard);
    let _ = fs::remove_dir_all(&dir);
}

/// `robot` with a bad configuration fails with one error naming the file, line and field.
#[test]
fn bad_robot_config_names_file_line_and_field() {
    let dir = std::env::temp_dir().join(format!("endotwin-robot-cfg-{}", std::process::id()));
    fs::create_dir_all(&dir).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = fs::read_to_string(root.join("config/robot.example.toml"))
        .unwrap()
        .replace("baud = 57600", "baud = 57600\nparity = \"even\"");
    let p = dir.join("robot.toml");
    fs::write(&p, text).unwrap();
    let out = Command::new(BIN)
        .args(["robot", "--config"])
        .arg(&p)
        .stdout(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("robot.toml:") && err.contains("parity"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "one error line: {err}");
    // An unreachable device is a clear error naming it, not a panic.
    let text = fs::read_to_string(root.join("config/robot.example.toml"))
        .unwrap()
        .replace("/dev/ttyUSB0", "/nonexistent/ttyX");
    fs::write(&p, text).unwrap();
    fs::write(dir.join("fbg-calibration.json"), "not json").unwrap();
    let out = Command::new(BIN)
        .args(["robot", "--config"])
        .arg(&p)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("fbg.calibration"), "{err}");
    let _ = fs::remove_dir_all(&dir);
}

/// Servo 1 whose next `n` status packets are lost on the bus (the emulated XM430 bus).
#[derive(Clone, Default)]
struct LossyBus(std::sync::Arc<std::sync::Mutex<(u32, [i32; 3])>>);

impl endotwin_hal::emulator::dynamixel_device::ServoBackend for LossyBus {
    fn reading(&mut self, id: u8) -> endotwin_hal::emulator::dynamixel_device::ServoReading {
        let _ = id;
        endotwin_hal::emulator::dynamixel_device::ServoReading {
            position_ticks: 2048,
            velocity_units: 0,
            hardware_error: 0,
        }
    }
    fn set_goal_velocity(&mut self, id: u8, units: i32) {
        self.0.lock().unwrap().1[(id - 1) as usize] = units;
    }
    fn set_torque(&mut self, _id: u8, _enabled: bool) {}
    fn answers(&mut self, id: u8) -> bool {
        let mut g = self.0.lock().unwrap();
        if id == 1 && g.0 > 0 {
            g.0 -= 1;
            return false;
        }
        true
    }
}

/// Runs 12 control steps of the real Dynamixel driver against the emulated bus, with
/// `lost` consecutive replies of servo 1 lost from step 3 on, through the robot's
/// ride-through ([`MissedReads`], `safety.max_missed_motor_reads`) and the controller's
/// supervisor. Returns, per step, (streak, exceeded, supervisor halted, reading finite).
fn steps_with_dropped_replies(lost: u32) -> Vec<(u32, bool, bool, bool)> {
    use endotwin::robot::MissedReads;
    use endotwin_hal::drivers::dynamixel::{memory_pipe, DynamixelConfig, DynamixelMotors, Units};
    use endotwin_hal::emulator::dynamixel_device::DynamixelDevice;
    use endotwin_hal::{Motors, SensorFrame, Stamp};
    use std::sync::atomic::{AtomicBool, Ordering};

    let backend = LossyBus::default();
    let (host, mut dev_end) = memory_pipe();
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let (b2, s2) = (backend.clone(), stop.clone());
    let bus = std::thread::spawn(move || {
        let mut dev = DynamixelDevice::new(&[1, 2, 3], b2);
        let _ = dev.serve(&mut dev_end, &s2);
    });
    let cfg = DynamixelConfig {
        ids: [1, 2, 3],
        units: Units {
            wheel_radius_m: 0.02,
            zero_ticks: [2048, 2048, 0],
        },
        timeout: Duration::from_millis(30),
        max_velocity_units: 350,
        device: "dynamixel lossy-bus".into(),
    };
    let mut motors = DynamixelMotors::connect(host, cfg).expect("connect to the emulated servos");
    let safety = endotwin::scenario::SafetyConfig::default();
    let limits = endotwin_hal::MotorLimits {
        position_min: [-2.5, -2.5, 0.0],
        position_max: [2.5, 2.5, 1.5],
        velocity_max: [1.5, 1.5, 0.03],
    };
    let mut sup = safety.supervisor(&limits);
    let mut missed =
        MissedReads::new(endotwin::hardware::Watchdog::default().max_missed_motor_reads);
    assert_eq!(
        missed.max(),
        3,
        "the default allowance this test is written for"
    );
    let mut out = Vec::new();
    for k in 0..12u64 {
        if k == 3 {
            backend.0.lock().unwrap().0 = lost;
        }
        let stamp = Stamp::new(k * 33_333_333, k);
        let mut st = motors.state().expect("at least two servos answer");
        st.stamp = stamp;
        let streak = missed.screen(&mut st);
        let frame = sup.check_inputs(SensorFrame {
            stamp,
            camera: None,
            fbg: Vec::new(),
            motors: st,
        });
        out.push((
            streak,
            missed.exceeded(),
            sup.halted().is_some(),
            frame.motors.is_finite(),
        ));
    }
    stop.store(true, Ordering::SeqCst);
    drop(motors);
    let _ = bus.join();
    out
}

#[test]
fn missed_servo_replies_are_ridden_through_up_to_the_limit_then_halt() {
    let _real_time = REAL_TIME.lock().unwrap_or_else(|e| e.into_inner());
    for lost in 1..=3u32 {
        let steps = steps_with_dropped_replies(lost);
        let max_streak = steps.iter().map(|s| s.0).max().unwrap();
        assert_eq!(
            max_streak, lost,
            "{lost} dropped replies: streaks {steps:?}"
        );
        assert!(
            steps.iter().all(|s| !s.1 && !s.2),
            "{lost} dropped replies must be ridden through: {steps:?}"
        );
        assert!(
            steps.iter().all(|s| s.3),
            "the supervisor presents a finite (predicted) reading: {steps:?}"
        );
        assert_eq!(
            steps[11].0, 0,
            "the streak resets once the servo answers again: {steps:?}"
        );
    }
    let steps = steps_with_dropped_replies(4);
    let first = steps
        .iter()
        .position(|s| s.1)
        .expect("the fourth consecutive miss halts");
    assert_eq!(
        first,
        3 + 3,
        "halts at the fourth consecutive miss (steps 3..=6): {steps:?}"
    );
    assert!(
        steps[..first].iter().all(|s| !s.2),
        "no halt before the fourth miss: {steps:?}"
    );
    assert!(
        steps[first].2,
        "the supervisor halts on the unanswered servo too: {steps:?}"
    );
}
