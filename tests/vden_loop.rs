//! The whole loop with VDEN depth (the default assets/vden-small-int8.onnx through ONNX Runtime) on a shortened
//! Task 1 run: the network's depth reaches the controller, outputs name the source `vden`, and
//! its deep region matches the truth. Needs ORT_DYLIB_PATH (scripts/setup.sh, which scripts/test runs).

use std::path::Path;

use endotwin::scenario::{DepthSource, Scenario};
use endotwin::twin_run::{run_scenario, RunOptions};

#[test]
fn task1_navigates_on_vden_depth_to_a_shortened_goal() {
    // The network's depth (not the renderer's) drives the whole loop: the run must reach a goal
    // 10 cm past the start, centre the lumen as well as the oracle-depth tests require (on the
    // same run length as theirs, tests/scenarios.rs), and stay inside the safety limits; the
    // network's deep region must match the truth on every frame. (On a 5 cm run the mean error
    // is mostly the start-up transient: 0.152 with oracle depth, and with VDEN 0.207 on an AMD
    // EPYC without AVX-512 against under 0.2 on an AVX-512 Xeon, whose ONNX Runtime int8
    // kernels differ; on 10 cm VDEN gives 0.139 on the former.)
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join("task1.toml")).expect("scenario loads");
    s.goal.progress_m = Some(s.twin.endoscope.initial_insertion_m + 0.10);
    s.goal.time_limit_s = 60.0;
    let r = run_scenario(
        &s,
        dir,
        &RunOptions {
            depth: Some(DepthSource::Vden),
            ..Default::default()
        },
    )
    .expect("run completes");
    let m = r.metrics;
    assert_eq!(m.depth_source, "vden");
    assert!(m.success, "navigation on VDEN depth: {} ({m:?})", m.reason);
    // About 10.3 s of exploration (no insertion), then 0.10 m at the 10 mm/s cap.
    assert!(m.t_in_s > 13.0 && m.t_in_s < 30.0, "T_in {} s", m.t_in_s);
    assert!(
        m.e_norm.mean < 0.2,
        "mean normalised image error {}",
        m.e_norm.mean
    );
    assert!(
        m.contact_force_n.max < 5.0,
        "contact force {} N",
        m.contact_force_n.max
    );
    assert!(
        m.deep_region_iou.samples + 1 >= m.steps,
        "IoU measured on every frame: {} of {}",
        m.deep_region_iou.samples,
        m.steps
    );
    assert!(
        m.deep_region_iou.mean > 0.85,
        "VDEN's deep region against the truth: IoU {}",
        m.deep_region_iou.mean
    );
}

#[test]
fn a_missing_vden_model_is_one_error_naming_it() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join("task1.toml")).expect("scenario loads");
    s.depth.source = DepthSource::Vden;
    s.depth.model = "/nonexistent/vden.onnx".into();
    let e = run_scenario(&s, dir, &RunOptions::default()).unwrap_err();
    let msg = format!("{e:#}");
    assert!(
        msg.contains("/nonexistent/vden.onnx") && msg.contains("depth.source"),
        "{msg}"
    );
}
