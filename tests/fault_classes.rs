//! Every fault class of `[faults]` in a short CI run: `endotwin faults`' own rows
//! (`fault_table::run`) on Task 3 with a 50 mm goal, one episode of 2.5 s at t = 11 s, once the
//! controller has identified its image Jacobian (exploration holds the insertion until about
//! 10.3 s, so an insertion stall before then is neither commanded nor visible). Each run must
//! complete or stop safely, with no command beyond a limit and none non-finite, and each fault
//! that the supervisor is built to see must be seen during its episode.

use std::path::Path;

use endotwin::fault_table::{fault_names, pass, run, FaultCase, Outcome, TableConfig};
use endotwin::scenario::Scenario;

/// Faults with no detection of their own: wheel slip shows only as lost progress (the
/// encoder counts on, see `tests/faults.rs`), and a command latency shows only as motor lag
/// when the tip swings; neither is required to be detected in 2.5 s.
const SILENT: [&str; 3] = ["none", "wheel_slip", "command_latency"];

#[test]
fn every_fault_class_is_survived_and_the_detectable_ones_are_detected() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let base = Scenario::load(&dir.join("task3.toml")).expect("task3 loads");
    let t = TableConfig {
        advance_m: 0.05,
        onset_s: 11.0,
        duration_s: 2.5,
        time_limit_s: 30.0,
    };
    let rows = run(&base, dir, &t, |r| {
        eprintln!(
            "{:<20} {:<15} {:?} {}",
            r.fault, r.outcome, r.time_to_detect_s, r.reason
        )
    })
    .expect("every row runs");
    assert_eq!(rows.len(), fault_names().len());
    assert_eq!(
        rows.len(),
        endotwin::faults::FAULT_NAMES.len() + 2,
        "the baseline, each class, the non-finite encoder"
    );
    for r in &rows {
        assert!(!r.nan_command, "{}: a non-finite command was sent", r.fault);
        assert!(!r.limit_broken, "{}: a command broke a limit", r.fault);
        assert!(
            r.outcome == Outcome::Completed || r.outcome == Outcome::StoppedSafely,
            "{}: {} ({})",
            r.fault,
            r.outcome,
            r.reason
        );
        if !SILENT.contains(&r.fault.as_str()) {
            let d = r
                .time_to_detect_s
                .unwrap_or_else(|| panic!("{}: never detected ({:?})", r.fault, r.detections));
            assert!(
                (0.0..=t.duration_s).contains(&d),
                "{}: detected {d} s after the onset",
                r.fault
            );
        }
    }
    let none = rows.iter().find(|r| r.fault == FaultCase::None).unwrap();
    assert_eq!(
        none.outcome,
        Outcome::Completed,
        "the fault-free baseline reaches its goal: {}",
        none.reason
    );
    assert!(
        none.detections.is_empty(),
        "nothing is detected without a fault: {:?}",
        none.detections
    );
    assert!(pass(&rows));
}
