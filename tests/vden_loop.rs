//! The whole loop with VDEN depth (assets/vden-small.onnx through ONNX Runtime) on a shortened
//! Task 1 goal: the network's depth reaches the controller, outputs name the source `vden`, and
//! the lumen is followed. Needs ORT_DYLIB_PATH (scripts/setup.sh, which scripts/test runs).

use std::path::Path;

use endotwin::scenario::{DepthSource, Scenario};
use endotwin::twin_run::{run_scenario, RunOptions};

#[test]
fn task1_with_vden_depth_advances_and_names_its_source() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join("task1.toml")).expect("scenario loads");
    s.goal.progress_m = Some(s.endoscope.initial_insertion_m + 0.05);
    s.goal.time_limit_s = 30.0;
    let r = run_scenario(&s, dir, &RunOptions { depth: Some(DepthSource::Vden), ..Default::default() }).expect("run completes");
    let m = r.metrics;
    assert_eq!(m.depth_source, "vden");
    assert!(m.success, "{} ({m:?})", m.reason);
    assert!(m.deep_region_iou.samples > 0, "the deep-region IoU of the network's depth was measured");
    assert!(m.deep_region_iou.mean > 0.5, "VDEN's deep region against the truth: IoU {}", m.deep_region_iou.mean);
    assert!(m.max_penetration_mm < 1.0, "penetration {} mm", m.max_penetration_mm);
}

#[test]
fn a_missing_vden_model_is_one_error_naming_it() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join("task1.toml")).expect("scenario loads");
    s.depth.source = DepthSource::Vden;
    s.depth.model = "/nonexistent/vden.onnx".into();
    let e = run_scenario(&s, dir, &RunOptions::default()).unwrap_err();
    let msg = format!("{e:#}");
    assert!(msg.contains("/nonexistent/vden.onnx") && msg.contains("depth.source"), "{msg}");
}
