//! Each safety stop of the twin's runner (`twin_run::run_scenario`) fires, with its own reason,
//! when its limit is exceeded: the wall contact force averaged over its window, the
//! penetration into the wall, the elastic energy and the time without a lumen. The limits are
//! set below what a short Task 3 run reaches (or, for the lumen, a blackout is injected), so
//! the test is about the stop, not about the navigation; the figures a stop reports are
//! checked against the trace.

use std::path::{Path, PathBuf};

use endotwin::metrics::Metrics;
use endotwin::scenario::Scenario;
use endotwin::twin_run::{run_scenario, RunOptions};

fn task3() -> (Scenario, PathBuf) {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join("task3.toml")).expect("scenario loads");
    s.goal.progress_m = Some(s.twin.endoscope.initial_insertion_m + 0.05);
    s.goal.time_limit_s = 20.0;
    (s, dir.to_path_buf())
}

/// The same Task 3 start driven blind (insertion only, tip straight) 10 cm in: the straight
/// tip sags onto the rectum's floor within about 3 s and drags along it (contact forces up to
/// about 0.5 N, penetration up to about 0.1 mm into the rigid wall), so the wall stops have a
/// run to act on whatever the steering controllers do.
fn task3_blind() -> (Scenario, PathBuf) {
    let (mut s, dir) = task3();
    s.controller.method = endotwin_controller::ControlMethod::Blind;
    s.goal.progress_m = Some(s.twin.endoscope.initial_insertion_m + 0.10);
    s.goal.time_limit_s = 30.0;
    (s, dir)
}

fn run(s: &Scenario, dir: &Path) -> (Metrics, String) {
    let r = run_scenario(s, dir, &RunOptions::default()).expect("the run completes");
    (r.metrics, r.trace)
}

fn column(trace: &str, name: &str) -> Vec<f64> {
    let mut r = csv::Reader::from_reader(trace.as_bytes());
    let i = r
        .headers()
        .unwrap()
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name}"));
    r.records()
        .map(|x| x.unwrap().get(i).unwrap().parse().unwrap_or(f64::NAN))
        .collect()
}

/// The same short run without any stop of interest: it must reach its goal, so the stops
/// below are caused by their limits and not by the run itself.
#[test]
fn the_unmodified_run_reaches_its_goal() {
    let (s, dir) = task3();
    let (m, _) = run(&s, &dir);
    assert!(m.success, "{}", m.reason);
}

#[test]
fn contact_force_over_its_window_stops_the_run() {
    let (s, dir) = task3_blind();
    let (free, trace) = run(&s, &dir);
    assert!(
        free.success,
        "without a lower limit the blind run arrives: {}",
        free.reason
    );
    let f = column(&trace, "max_contact_n");
    let peak = f.iter().cloned().fold(0.0, f64::max);
    assert!(peak > 0.0, "the short run touches the phantom's wall");
    // A limit at a third of the run's sustained maximum: the window average crosses it.
    let limit = free.max_sustained_contact_n / 3.0;
    let mut w = s.clone();
    w.safety.max_contact_force_n = limit;
    let (m, trace) = run(&w, &dir);
    assert!(!m.success);
    assert!(
        m.reason.starts_with("safety: contact force"),
        "{}",
        m.reason
    );
    assert!(
        m.reason.contains("over 0.10 s"),
        "the reason names the window: {}",
        m.reason
    );
    // The stopping step is the first whose window average (the last 0.1 s of rows) exceeds the
    // limit: recompute it from the trace.
    let f = column(&trace, "max_contact_n");
    let n = ((w.safety.contact_force_window_s * w.twin.camera.fps).round() as usize).max(1);
    let first = (0..f.len()).find(|&k| {
        let a = k.saturating_sub(n - 1);
        f[a..=k].iter().sum::<f64>() / (k + 1 - a) as f64 > limit
    });
    assert_eq!(
        first,
        Some(f.len() - 1),
        "the run stops at the first step over the limit, not before or after"
    );
    // Without the window (every step's own value), the same limit stops the run no later.
    let mut per_step = w.clone();
    per_step.safety.contact_force_window_s = 0.0;
    let (p, _) = run(&per_step, &dir);
    assert!(
        p.reason.starts_with("safety: contact force"),
        "{}",
        p.reason
    );
    assert!(
        p.steps <= m.steps,
        "per-step limit stopped at {} steps, the windowed one at {}",
        p.steps,
        m.steps
    );
}

#[test]
fn penetration_beyond_its_limit_stops_the_run() {
    let (s, dir) = task3_blind();
    let (free, _) = run(&s, &dir);
    assert!(
        free.max_penetration_mm > 0.0,
        "the short run presses into the wall at some point"
    );
    let mut p = s.clone();
    p.safety.max_penetration_m = 0.5 * free.max_penetration_mm * 1e-3;
    let (m, trace) = run(&p, &dir);
    assert!(!m.success);
    assert!(m.reason.starts_with("safety: penetration"), "{}", m.reason);
    let pen = column(&trace, "max_penetration_m");
    assert!(
        *pen.last().unwrap() > p.safety.max_penetration_m,
        "the last row is over the limit"
    );
    assert!(
        pen[..pen.len() - 1]
            .iter()
            .all(|&x| x <= p.safety.max_penetration_m),
        "no earlier row was"
    );
}

#[test]
fn elastic_energy_beyond_its_limit_stops_the_run() {
    let (s, dir) = task3();
    let (free, _) = run(&s, &dir);
    let e_max = free.bending_energy_j.max + free.torsion_energy_j.max;
    assert!(e_max > 0.0);
    let mut e = s.clone();
    // Below the run's largest energy. The same limit also reaches the controller's supervisor
    // (on the FBG's measured energy, which may cross it a step earlier and halt); either way
    // the run must end on the energy.
    e.safety.max_elastic_energy_j = 0.5 * e_max;
    let (m, trace) = run(&e, &dir);
    assert!(!m.success);
    assert!(
        m.reason.starts_with("safety: elastic energy") || m.reason.contains("energy"),
        "{}",
        m.reason
    );
    let total: Vec<f64> = column(&trace, "bending_j")
        .iter()
        .zip(column(&trace, "torsion_j"))
        .map(|(b, t)| b + t)
        .collect();
    if m.reason.starts_with("safety: elastic energy") {
        assert!(*total.last().unwrap() > e.safety.max_elastic_energy_j);
        assert!(total[..total.len() - 1]
            .iter()
            .all(|&x| x <= e.safety.max_elastic_energy_j));
    }
}

/// A blackout is a camera that works and sees no lumen: the black frames arrive (the
/// supervisor drops them and the navigator holds its last feature, which with oracle depth
/// would still come from the truth), so the runner counts each as a step without a lumen.
#[test]
fn a_lost_lumen_stops_the_run_after_its_timeout() {
    let (mut s, dir) = task3();
    // The image goes black for 3 s at t = 1 s: no lumen can be found.
    s.faults.camera_blackout.start_s = 1.0;
    s.faults.camera_blackout.duration_s = 3.0;
    s.safety.lost_lumen_timeout_s = 1.0;
    let (m, trace) = run(&s, &dir);
    assert!(!m.success);
    assert!(
        m.reason.starts_with("stopped safely: lumen lost for"),
        "{}",
        m.reason
    );
    let t = column(&trace, "t_ns");
    let end_s = t.last().unwrap() * 1e-9;
    assert!(
        end_s > 1.9 && end_s < 4.0,
        "stopped {end_s} s into the run: after 1 s of the blackout, before it ended"
    );
    // A longer timeout than the blackout: the run rides it out.
    s.safety.lost_lumen_timeout_s = 5.0;
    let (m, _) = run(&s, &dir);
    assert!(
        !m.reason.starts_with("stopped safely: lumen lost"),
        "{}",
        m.reason
    );
}
