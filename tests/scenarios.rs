//! Headless scenario tests: the whole loop (twin physics, camera, FBG fibre, motors ↔ the
//! controller through the hal traits) on each task, with a goal shortened so the suite fits in
//! CI. Depth is the oracle (the renderer's truth) until the VDEN model ships.

use std::path::Path;

use endotwin::scenario::Scenario;
use endotwin::twin_run::{run_scenario, RunOptions};
use endotwin_controller::Method;

fn run(task: u32, method: Method, advance_m: f64) -> endotwin::metrics::Metrics {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join(format!("task{task}.toml"))).expect("scenario loads");
    s.goal.progress_m = Some(s.twin.endoscope.initial_insertion_m + advance_m);
    s.goal.time_limit_s = 60.0;
    let r = run_scenario(
        &s,
        dir,
        &RunOptions {
            method: Some(method),
            ..Default::default()
        },
    )
    .expect("run completes");
    r.metrics
}

fn check(task: u32, method: Method) {
    let m = run(task, method, 0.10);
    let label = format!("task{task} {}", method.name());
    assert!(m.success, "{label}: {} ({m:?})", m.reason);
    assert_eq!(m.depth_source, "oracle");
    // 0.10 m at the 10 mm/s cap takes 10 s, after about 10.3 s of exploration (no insertion
    // meanwhile, until the identified Jacobian has converged); allow slow-downs.
    assert!(
        m.t_in_s > 13.0 && m.t_in_s < 40.0,
        "{label}: T_in {} s",
        m.t_in_s
    );
    // The tip path: the exploration's dither sweeps the tip over about 0.45-0.55 m, the servo
    // over 0.2-0.3 m (0.72-0.82 m in all). A servo that chatters doubles it (the MPC with a
    // damping fixed in mm^2 against the identified Jacobian: 1.66-1.94 m for the visual MPC on
    // Tasks 1-2, docs/measurements.md).
    assert!(
        m.l_et_mm > 90.0 && m.l_et_mm < 1000.0,
        "{label}: L_et {} mm",
        m.l_et_mm
    );
    assert!(
        m.e_norm.mean < 0.2,
        "{label}: mean normalised image error {}",
        m.e_norm.mean
    );
    assert!(
        m.max_penetration_mm < 1.0,
        "{label}: penetration {} mm",
        m.max_penetration_mm
    );
    assert!(
        m.contact_force_n.max < 5.0,
        "{label}: contact force {} N",
        m.contact_force_n.max
    );
    assert_eq!(
        m.supervised_commands, 0,
        "{label}: the supervisor had to clamp commands"
    );
    assert!(
        m.bending_energy_j.mean > 0.0 && m.bending_energy_j.max < 0.5,
        "{label}: bending energy {:?}",
        m.bending_energy_j
    );
    assert!(
        m.fbg_energy_j.samples > 0,
        "{label}: the FBG energy reached the controller"
    );
    assert!(
        (m.deep_region_iou.mean - 1.0).abs() < 1e-9,
        "{label}: the oracle's deep-region IoU is 1"
    );
}

#[test]
fn task1_planning() {
    check(1, Method::Planning);
}

#[test]
fn task1_no_planning() {
    check(1, Method::NoPlanning);
}

#[test]
fn task2_planning() {
    check(2, Method::Planning);
}

#[test]
fn task2_no_planning() {
    check(2, Method::NoPlanning);
}

#[test]
fn task3_planning() {
    check(3, Method::Planning);
}

#[test]
fn task3_no_planning() {
    check(3, Method::NoPlanning);
}
