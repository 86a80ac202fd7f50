//! Fault injection and the supervisor's defined responses, in the twin (shortened Task 3),
//! and the outputs a crashed run leaves behind.

use std::path::{Path, PathBuf};

use endotwin::faults::FaultyPlant;
use endotwin::runner::Plant;
use endotwin::scenario::Scenario;
use endotwin::twin_run::{build, run_scenario, RunOptions};
use endotwin_hal::{MotorCommand, Motors, Stamp};
use endotwin_sim::twin::Twin;

fn task3() -> (Scenario, PathBuf) {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join("task3.toml")).expect("scenario loads");
    s.goal.progress_m = Some(s.twin.endoscope.initial_insertion_m + 0.05);
    s.goal.time_limit_s = 30.0;
    (s, dir.to_path_buf())
}

#[test]
fn a_stalled_motor_does_not_follow_then_recovers() {
    let (mut s, dir) = task3();
    s.faults.motor_stall.duration_s = 1.0;
    let (twin, _) = build(&s, &dir).unwrap();
    let mut p = FaultyPlant::new(twin, &s.faults, s.seed, 10_000_000_000);
    let period = s.control_period_ns();
    let q0 = Motors::state(&mut p).unwrap().position[2];
    for k in 1..=15u64 {
        p.advance_to(Stamp::new(k * period, k)).unwrap();
        Motors::command(
            &mut p,
            &MotorCommand {
                stamp: Stamp::new(k * period, k),
                velocity: [0.0, 0.0, 0.01],
            },
        )
        .unwrap();
    }
    let q_stalled = Motors::state(&mut p).unwrap().position[2];
    assert_eq!(q_stalled, q0, "the stalled insertion axis did not move");
    for k in 31..=45u64 {
        p.advance_to(Stamp::new(k * period, k)).unwrap();
        Motors::command(
            &mut p,
            &MotorCommand {
                stamp: Stamp::new(k * period, k),
                velocity: [0.0, 0.0, 0.01],
            },
        )
        .unwrap();
    }
    assert!(
        Motors::state(&mut p).unwrap().position[2] > q0 + 0.003,
        "after the episode the axis follows again"
    );
}

/// Wheel slip (grip 0 for 1 s): the wheels exert no axial force, so the shaft's travel is no
/// longer the encoder's. The encoder goes on counting the wheels' 10 mm/s; the shaft moves on
/// its own: in this straight start the tip hangs off the frictionless guide into the rectum and
/// its weight draws the shaft in (as a rope over a pulley; with gravity off the shaft instead
/// coasts and falls behind). After the episode the shaft follows the wheels again, but the
/// travel lost or gained during it stays: from then on the encoder's q3 misreads the true
/// insertion by a constant offset, which is what a slip detector (FBG vs encoder) must catch.
#[test]
fn wheel_slip_decouples_the_shaft_from_the_encoder_and_leaves_an_offset() {
    let (mut s, dir) = task3();
    s.faults.wheel_slip.start_s = 1.0;
    s.faults.wheel_slip.duration_s = 1.0;
    s.faults.wheel_slip.grip = 0.0;
    let (twin, _) = build(&s, &dir).unwrap();
    let mut p = FaultyPlant::new(twin, &s.faults, s.seed, 10_000_000_000);
    let period = s.control_period_ns();
    // (encoder q3, true insertion) at the end of each phase: before, during, after the slip.
    fn at(p: &mut FaultyPlant<Twin>, period: u64, from_s: f64, to_s: f64) -> (f64, f64) {
        let (a, b) = ((from_s * 1e9) as u64 / period, (to_s * 1e9) as u64 / period);
        for k in a + 1..=b {
            let st = Stamp::new(k * period, k);
            p.advance_to(st).unwrap();
            Motors::command(
                p,
                &MotorCommand {
                    stamp: st,
                    velocity: [0.0, 0.0, 0.01],
                },
            )
            .unwrap();
        }
        (
            Motors::state(p).unwrap().position[2],
            p.inner().truth().insertion_m,
        )
    }
    let start = (
        Motors::state(&mut p).unwrap().position[2],
        p.inner().truth().insertion_m,
    );
    let before = at(&mut p, period, 0.0, 0.9);
    let during = at(&mut p, period, 0.9, 2.1);
    let after = at(&mut p, period, 2.1, 3.0);
    let d = |a: (f64, f64), b: (f64, f64)| (b.0 - a.0, b.1 - a.1);
    let (enc, ins) = d(start, before);
    assert!(
        enc > 0.006 && (ins - enc).abs() < 0.05 * enc,
        "before the slip the shaft follows the wheels: encoder {enc}, shaft {ins}"
    );
    let (enc, ins) = d(before, during);
    assert!(
        enc > 0.011,
        "the wheels keep turning during the slip: {enc}"
    );
    assert!(
        (ins - enc).abs() > 0.3 * enc,
        "during the slip the shaft does not move with the wheels: encoder {enc}, shaft {ins}"
    );
    let (enc, ins) = d(during, after);
    assert!(
        enc > 0.008 && (ins - enc).abs() < 0.05 * enc,
        "after the slip the shaft follows the wheels again: encoder {enc}, shaft {ins}"
    );
    let offset = |x: (f64, f64)| x.1 - x.0;
    assert!(
        (offset(after) - offset(during)).abs() < 0.5e-3 && offset(after).abs() > 3e-3,
        "the slip leaves a lasting offset between encoder and shaft: {} mm at its end, {} mm later",
        offset(during) * 1e3,
        offset(after) * 1e3
    );
}

fn column(trace: &str, name: &str) -> Vec<String> {
    let mut r = csv::Reader::from_reader(trace.as_bytes());
    let i = r
        .headers()
        .unwrap()
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name}"));
    r.records()
        .map(|x| x.unwrap().get(i).unwrap().to_string())
        .collect()
}

#[test]
fn non_finite_sensor_values_never_reach_a_command() {
    let (mut s, dir) = task3();
    s.goal.progress_m = Some(s.twin.endoscope.initial_insertion_m + 0.03);
    s.faults.fbg_non_finite.start_s = 0.5;
    s.faults.fbg_non_finite.duration_s = 2.0;
    s.faults.fbg_non_finite.probability = 0.5;
    s.faults.encoder_glitch.start_s = 2.0;
    s.faults.encoder_glitch.duration_s = 0.1;
    s.faults.encoder_glitch.non_finite = true;
    s.faults.encoder_glitch.probability = 1.0;
    let r = run_scenario(&s, &dir, &RunOptions::default()).expect("the run completes");
    let m = &r.metrics;
    assert!(
        m.success || m.reason.starts_with("stopped safely"),
        "{}",
        m.reason
    );
    for c in ["cmd1_rad_s", "cmd2_rad_s", "cmd3_m_s"] {
        assert!(
            column(&r.trace, c)
                .iter()
                .all(|v| v.parse::<f64>().is_ok_and(f64::is_finite)),
            "column {c} has a non-finite command"
        );
    }
    let det = column(&r.trace, "detections").join(" ");
    assert!(
        det.contains("fbg_non_finite"),
        "the corrupt wavelengths were seen"
    );
    assert!(
        det.contains("motor_non_finite"),
        "the corrupt encoder reading was seen"
    );
}

#[test]
fn a_blackout_holds_the_motors_then_navigation_resumes() {
    let (mut s, dir) = task3();
    s.faults.camera_blackout.start_s = 3.0;
    s.faults.camera_blackout.duration_s = 2.0;
    let r = run_scenario(&s, &dir, &RunOptions::default()).expect("the run completes");
    assert!(r.metrics.success, "{}", r.metrics.reason);
    let t: Vec<f64> = column(&r.trace, "t_ns")
        .iter()
        .map(|v| v.parse::<f64>().unwrap() * 1e-9)
        .collect();
    let mode = column(&r.trace, "supervisor_mode");
    let cmd: Vec<f64> = column(&r.trace, "cmd3_m_s")
        .iter()
        .map(|v| v.parse().unwrap())
        .collect();
    let held: Vec<usize> = (0..t.len()).filter(|&i| mode[i] == "hold").collect();
    assert!(!held.is_empty(), "the supervisor held the motors");
    assert!(
        held.iter()
            .all(|&i| t[i] > 3.4 && t[i] < 5.1 && cmd[i] == 0.0),
        "held only during the blackout, with insertion stopped"
    );
    assert!(
        mode.iter()
            .zip(&t)
            .all(|(m, t)| *t < 3.0 || *t > 5.4 || m != "nominal"),
        "no nominal steps during the blackout (and 0.4 s after)"
    );
}

#[test]
fn a_crashed_run_leaves_a_readable_partial_trace() {
    let (s, dir) = task3();
    let out = std::env::temp_dir().join(format!("endotwin-crash-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let opts = RunOptions {
        out: Some(out.clone()),
        panic_at_s: Some(1.0),
        ..Default::default()
    };
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        run_scenario(&s, &dir, &opts)
    }));
    assert!(r.is_err(), "the injected crash panicked");
    let text = std::fs::read_to_string(out.join("trace.csv")).expect("trace.csv is there");
    let mut rdr = csv::Reader::from_reader(text.as_bytes());
    let cols = rdr.headers().unwrap().len();
    let rows: Vec<csv::StringRecord> = rdr
        .records()
        .map(|x| x.expect("every row parses"))
        .collect();
    let period = s.control_period_ns();
    let want = (0u64..).take_while(|k| k * period < 1_000_000_000).count();
    assert_eq!(rows.len(), want, "one row per step up to the crash at 1 s");
    assert!(rows.iter().all(|x| x.len() == cols));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(m["complete"], false);
    assert_eq!(m["ending"], "panic");
    assert_eq!(m["trace_rows"], want as u64);
    let _ = std::fs::remove_dir_all(&out);
}
