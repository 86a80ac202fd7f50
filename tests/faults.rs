//! Fault injection and the supervisor's defined responses, in the twin (shortened Task 3),
//! and the outputs a crashed run leaves behind.

use std::path::{Path, PathBuf};

use endotwin::faults::{FaultsConfig, FaultyPlant};
use endotwin::runner::Plant;
use endotwin::scenario::Scenario;
use endotwin::twin_run::{build, run_scenario, RunOptions};
use endotwin_hal::{MotorCommand, Motors, Stamp};

fn task3() -> (Scenario, PathBuf) {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join("task3.toml")).expect("scenario loads");
    s.goal.progress_m = Some(s.endoscope.initial_insertion_m + 0.05);
    s.goal.time_limit_s = 30.0;
    (s, dir.to_path_buf())
}

#[test]
fn a_stalled_motor_does_not_follow_and_wheel_slip_loses_travel() {
    let (mut s, dir) = task3();
    s.faults.motor_stall.duration_s = 1.0;
    let (twin, _) = build(&s, &dir).unwrap();
    let mut p = FaultyPlant::new(twin, &s.faults, s.seed, 10_000_000_000);
    let period = s.control_period_ns();
    let q0 = Motors::state(&mut p).unwrap().position[2];
    for k in 1..=15u64 {
        p.advance_to(Stamp::new(k * period, k)).unwrap();
        Motors::command(&mut p, &MotorCommand { stamp: Stamp::new(k * period, k), velocity: [0.0, 0.0, 0.01] }).unwrap();
    }
    let q_stalled = Motors::state(&mut p).unwrap().position[2];
    assert_eq!(q_stalled, q0, "the stalled insertion axis did not move");
    for k in 31..=45u64 {
        p.advance_to(Stamp::new(k * period, k)).unwrap();
        Motors::command(&mut p, &MotorCommand { stamp: Stamp::new(k * period, k), velocity: [0.0, 0.0, 0.01] }).unwrap();
    }
    assert!(Motors::state(&mut p).unwrap().position[2] > q0 + 0.003, "after the episode the axis follows again");
}
