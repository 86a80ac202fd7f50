//! The whole loop with VDEN depth (assets/vden-small.onnx through ONNX Runtime) on a shortened
//! Task 1 run: the network's depth reaches the controller, outputs name the source `vden`, and
//! its deep region matches the truth. Needs ORT_DYLIB_PATH (scripts/setup.sh, which scripts/test runs).

use std::path::Path;

use endotwin::scenario::{DepthSource, Scenario};
use endotwin::twin_run::{run_scenario, RunOptions};

#[test]
fn task1_with_vden_depth_names_its_source_and_finds_the_deep_region() {
    // Closed-loop navigation on VDEN depth does not yet reach the goal reliably (on Task 1 it
    // hit the 5 N contact-force stop after 5.7 s, see the README); this test checks the seam:
    // the network's depth drives the controller for 3 s and its deep region matches the truth.
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join("task1.toml")).expect("scenario loads");
    s.goal.time_limit_s = 3.0;
    let r = run_scenario(&s, dir, &RunOptions { depth: Some(DepthSource::Vden), ..Default::default() }).expect("run completes");
    let m = r.metrics;
    assert_eq!(m.depth_source, "vden");
    assert!(m.steps >= 80, "{} steps", m.steps);
    assert!(m.deep_region_iou.samples >= 80, "the deep-region IoU of the network's depth was measured every frame");
    assert!(m.deep_region_iou.mean > 0.8, "VDEN's deep region against the truth: IoU {}", m.deep_region_iou.mean);
    assert!(m.e_norm.samples > 0, "the ROI from VDEN reached the servo");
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
