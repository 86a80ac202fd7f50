//! Replay of a run: every `SensorFrame` the navigator saw in a twin run is logged (JSON lines,
//! the frames' own serde form), read back and fed to a freshly built `Navigator`; its commands
//! must equal the run's bit for bit. This is what makes a recorded session reproducible off the
//! robot: the navigator's commands are a function of its inputs (the frames), its parameters
//! and its seedless state, not of the plant or the wall clock.

use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::Path;

use endotwin::runner::{run_loop_supervised, Flow, LoopConfig};
use endotwin::scenario::{DepthSource, Scenario};
use endotwin::twin_run::build;
use endotwin_hal::{SensorFrame, Stamp};

fn scenario(method: endotwin_controller::Method) -> (Scenario, &'static Path) {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join("task1.toml")).expect("task1 loads");
    // Shading depth: the navigator's depth then comes from the image in the frame alone (the
    // oracle's is the renderer's truth, handed to the navigator beside the frame).
    s.depth.source = DepthSource::Shading;
    s.controller.method = method;
    // Past the exploration (about 10.3 s, the same for both methods and without insertion),
    // so that the log holds MPC steps in which the methods differ.
    s.goal.time_limit_s = 12.0;
    (s, dir)
}

/// Runs the twin, logs each frame to `log`, returns the commands the navigator produced.
fn record(s: &Scenario, dir: &Path, log: &Path) -> Vec<[f64; 3]> {
    let (mut twin, mut nav) = build(s, dir).expect("the twin builds");
    let cfg = LoopConfig {
        period_ns: s.control_period_ns(),
        time_limit_ns: Stamp::ns_from_seconds(s.goal.time_limit_s),
        limits: s.twin.motors.clone(),
    };
    let mut supervisor = s.supervisor();
    let mut out = BufWriter::new(std::fs::File::create(log).unwrap());
    let mut commands = Vec::new();
    run_loop_supervised(&mut twin, &mut nav, &cfg, &mut supervisor, |_, r| {
        serde_json::to_writer(&mut out, r.frame).unwrap();
        out.write_all(b"\n").unwrap();
        commands.push(r.step.command.velocity);
        Flow::Continue
    })
    .expect("the run completes");
    out.flush().unwrap();
    commands
}

/// Reads the log back and replays it through a new navigator built from the same scenario.
fn replay(s: &Scenario, dir: &Path, log: &Path) -> Vec<[f64; 3]> {
    let (_, mut nav) = build(s, dir).expect("the navigator builds");
    BufReader::new(std::fs::File::open(log).unwrap())
        .lines()
        .map(|line| {
            let frame: SensorFrame =
                serde_json::from_str(&line.unwrap()).expect("a logged frame parses");
            nav.step(&frame).command.velocity
        })
        .collect()
}

fn replay_matches(method: endotwin_controller::Method) {
    let (s, dir) = scenario(method);
    let log = std::env::temp_dir().join(format!(
        "endotwin-replay-{}-{}.jsonl",
        method.name(),
        std::process::id()
    ));
    let recorded = record(&s, dir, &log);
    assert!(recorded.len() >= 90, "{} steps", recorded.len());
    assert!(
        recorded.iter().any(|c| c[2] > 0.0) && recorded.iter().any(|c| c[0] != 0.0 || c[1] != 0.0),
        "the run steered and inserted"
    );
    let replayed = replay(&s, dir, &log);
    assert_eq!(replayed.len(), recorded.len());
    for (k, (a, b)) in recorded.iter().zip(&replayed).enumerate() {
        let bits = |v: &[f64; 3]| v.map(f64::to_bits);
        assert_eq!(
            bits(a),
            bits(b),
            "step {k}: the run commanded {a:?}, the replay {b:?}"
        );
    }
    let _ = std::fs::remove_file(&log);
}

#[test]
fn a_logged_twin_run_replays_bit_for_bit_with_planning() {
    replay_matches(endotwin_controller::Method::Planning);
}

#[test]
fn a_logged_twin_run_replays_bit_for_bit_without_planning() {
    replay_matches(endotwin_controller::Method::NoPlanning);
}

/// The comparison is not vacuous: replaying the log with a different controller parameter
/// gives different commands.
#[test]
fn a_different_navigator_does_not_replay_the_log() {
    let (s, dir) = scenario(endotwin_controller::Method::Planning);
    let log = std::env::temp_dir().join(format!(
        "endotwin-replay-other-{}.jsonl",
        std::process::id()
    ));
    let recorded = record(&s, dir, &log);
    let (other, _) = scenario(endotwin_controller::Method::NoPlanning);
    let replayed = replay(&other, dir, &log);
    let _ = std::fs::remove_file(&log);
    assert!(
        recorded.iter().zip(&replayed).any(|(a, b)| a != b),
        "another method gave the same commands"
    );
}
