//! Start-up with the lumen at the image edge (issue 18, item 5): the tip starts bent
//! (`endoscope.initial_deflection_rad`) so that the lumen lies near the edge of the 128 px
//! image, the controller starts from zero weights (no a-priori Jacobian), and the start-up must
//! keep the lumen in view, identify the Jacobian, centre the lumen and start inserting, from
//! each of the four edges and with both of the paper's methods.

use std::collections::HashMap;
use std::path::Path;

use endotwin::scenario::{DepthSource, Scenario};
use endotwin::trace::TraceHeader;
use endotwin::twin_run::{run_scenario, RunOptions};
use endotwin_controller::Method;

/// The deflection that puts the lumen 51-56 px (0.8-0.9 half-widths) off-centre in Task 1.
const DEFLECTION_RAD: f64 = 0.75;

/// The trace's columns by name (`endotwin::trace::TraceHeader`), one vector per column.
fn columns(trace: &str) -> HashMap<&'static str, Vec<String>> {
    const NAMES: [&str; 6] = ["t_ns", "e_u_px", "e_v_px", "q3_m", "roi_found", "law"];
    let (header, rows) = TraceHeader::split(trace).expect("a trace");
    let idx: Vec<usize> = NAMES
        .iter()
        .map(|n| header.col(n).expect("a column"))
        .collect();
    let mut cols: HashMap<&'static str, Vec<String>> =
        NAMES.iter().map(|n| (*n, Vec::new())).collect();
    for line in rows {
        let fields: Vec<&str> = line.split(',').collect();
        for (n, &i) in NAMES.iter().zip(&idx) {
            cols.get_mut(n).unwrap().push(fields[i].to_string());
        }
    }
    cols
}

fn num(v: &str) -> f64 {
    v.parse().unwrap_or(f64::NAN)
}

#[test]
fn the_lumen_at_each_image_edge_is_kept_centred_and_inserted_along() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let d = DEFLECTION_RAD;
    for method in [Method::Planning, Method::NoPlanning] {
        for q0 in [[d, 0.0], [-d, 0.0], [0.0, d], [0.0, -d]] {
            let mut s = Scenario::load(&dir.join("task1.toml")).expect("task1 loads");
            s.twin.endoscope.initial_deflection_rad = q0;
            s.depth.source = DepthSource::Oracle;
            s.goal.time_limit_s = 15.0;
            let label = format!("{}, tip bent to {q0:?} rad", method.name());
            let r = run_scenario(
                &s,
                dir,
                &RunOptions {
                    method: Some(method),
                    ..Default::default()
                },
            )
            .unwrap_or_else(|e| panic!("{label}: {e:#}"));
            let c = columns(&r.trace);
            let t: Vec<f64> = c["t_ns"].iter().map(|v| num(v) * 1e-9).collect();
            let e: Vec<f64> = c["e_u_px"]
                .iter()
                .zip(&c["e_v_px"])
                .map(|(u, v)| num(u).hypot(num(v)))
                .collect();
            let q3: Vec<f64> = c["q3_m"].iter().map(|v| num(v)).collect();
            // The set-up: the lumen really starts near the edge (the tip bends within ~1 s).
            let early = t
                .iter()
                .zip(&e)
                .filter(|(t, _)| **t < 2.0)
                .map(|(_, e)| *e)
                .fold(0.0, f64::max);
            assert!(
                early > 50.0,
                "{label}: the lumen started only {early:.1} px off-centre"
            );
            // Never lost from view.
            let lost = c["roi_found"].iter().filter(|v| v.as_str() != "1").count();
            assert_eq!(lost, 0, "{label}: lumen lost in {lost} frames");
            // The servo takes over after the exploration and centres the lumen within 2 s.
            let servo = c["law"]
                .iter()
                .position(|l| l != "Explore" && l != "Stop")
                .unwrap_or_else(|| panic!("{label}: never left the exploration"));
            assert!(t[servo] < 12.0, "{label}: servo from {:.1} s", t[servo]);
            let centred = (servo..e.len()).find(|&k| e[k] < 6.4).unwrap_or_else(|| {
                panic!("{label}: never centred (last {:.1} px)", e[e.len() - 1])
            });
            assert!(
                t[centred] - t[servo] < 2.0,
                "{label}: centred {:.1} s after the servo began",
                t[centred] - t[servo]
            );
            let worst_after = e[centred..].iter().copied().fold(0.0, f64::max);
            assert!(
                worst_after < 19.2,
                "{label}: the lumen went {worst_after:.1} px off-centre again"
            );
            // And the insertion began: at least 20 mm by 15 s.
            let gained = q3[q3.len() - 1] - q3[0];
            assert!(
                gained > 0.02,
                "{label}: inserted only {:.1} mm",
                gained * 1e3
            );
        }
    }
}

#[test]
fn an_initial_deflection_outside_the_motor_range_is_refused_by_name() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join("task1.toml")).expect("task1 loads");
    s.twin.endoscope.initial_deflection_rad = [0.0, 9.0];
    let Err(err) = run_scenario(&s, dir, &RunOptions::default()) else {
        panic!("a deflection beyond the motor limit is refused");
    };
    let msg = format!("{err:#}");
    assert!(
        msg.contains("endoscope.initial_deflection_rad") && msg.contains("q2"),
        "{msg}"
    );
}
