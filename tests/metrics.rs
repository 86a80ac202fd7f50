//! The Table I metrics of `metrics.json` (T_in, L_et, ||e||) recomputed from the trace with
//! an independent reader: first on hand-made traces whose answers are known in closed form,
//! then on a real twin run, whose `metrics.json` must agree with its own `trace.csv`.

use std::path::Path;

use endotwin::scenario::Scenario;
use endotwin::twin_run::{run_scenario, RunOptions, TRACE_HEADER};

/// What this reader makes of a trace: T_in (the stamp of the last row, in s), L_et (the tip's
/// path length, in mm) and the mean and maximum of ||e|| in pixels over the rows that have one.
#[derive(Debug, PartialEq)]
struct FromTrace {
    t_in_s: f64,
    l_et_mm: f64,
    e_px_mean: f64,
    e_px_max: f64,
    e_rows: usize,
}

fn read(trace: &str) -> FromTrace {
    let mut r = csv::Reader::from_reader(trace.as_bytes());
    let h = r.headers().unwrap().clone();
    let col = |name: &str| {
        h.iter()
            .position(|x| x == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    };
    let (t, ex, ey, eu, ev) = (
        col("t_ns"),
        col("tip_x_m"),
        col("tip_y_m"),
        col("e_u_px"),
        col("e_v_px"),
    );
    let ez = col("tip_z_m");
    let mut out = FromTrace {
        t_in_s: 0.0,
        l_et_mm: 0.0,
        e_px_mean: 0.0,
        e_px_max: 0.0,
        e_rows: 0,
    };
    let mut prev: Option<[f64; 3]> = None;
    let mut e_sum = 0.0;
    for row in r.records() {
        let row = row.unwrap();
        let f = |i: usize| row.get(i).unwrap().parse::<f64>().unwrap();
        out.t_in_s = f(t) * 1e-9;
        let p = [f(ex), f(ey), f(ez)];
        if let Some(q) = prev {
            out.l_et_mm += ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2))
                .sqrt()
                * 1e3;
        }
        prev = Some(p);
        if !row.get(eu).unwrap().is_empty() {
            let e = f(eu).hypot(f(ev));
            e_sum += e;
            out.e_px_max = out.e_px_max.max(e);
            out.e_rows += 1;
        }
    }
    if out.e_rows > 0 {
        out.e_px_mean = e_sum / out.e_rows as f64;
    }
    out
}

/// One hand-made trace row: t (ns), tip position (m), image error e (px; `None`: absent).
type Row = (u64, [f64; 3], Option<[f64; 2]>);

/// A trace with the real header: one row per (t, tip, e) given, every other column empty.
fn hand_made(rows: &[Row]) -> String {
    let header: Vec<&str> = TRACE_HEADER.split(',').collect();
    let mut s = format!("{TRACE_HEADER}\n");
    for (t_ns, tip, e) in rows {
        let cells: Vec<String> = header
            .iter()
            .map(|c| match *c {
                "t_ns" => t_ns.to_string(),
                "tip_x_m" => tip[0].to_string(),
                "tip_y_m" => tip[1].to_string(),
                "tip_z_m" => tip[2].to_string(),
                "e_u_px" => e.map(|e| e[0].to_string()).unwrap_or_default(),
                "e_v_px" => e.map(|e| e[1].to_string()).unwrap_or_default(),
                _ => String::new(),
            })
            .collect();
        s.push_str(&cells.join(","));
        s.push('\n');
    }
    s
}

#[test]
fn metrics_of_hand_made_traces() {
    // The tip goes round a 10 mm square in the x-y plane (40 mm), then 30 mm up z (70 mm in
    // all), one row per 0.5 s; the image error is a 3-4-5 triangle, then absent, then 0.
    let rows = [
        (0, [0.0, 0.0, 0.0], Some([3.0, 4.0])),
        (500_000_000, [0.01, 0.0, 0.0], Some([-3.0, 4.0])),
        (1_000_000_000, [0.01, 0.01, 0.0], None),
        (1_500_000_000, [0.0, 0.01, 0.0], Some([0.0, 0.0])),
        (2_000_000_000, [0.0, 0.0, 0.0], Some([6.0, -8.0])),
        (2_500_000_000, [0.0, 0.0, 0.03], None),
    ];
    let m = read(&hand_made(&rows));
    assert!((m.t_in_s - 2.5).abs() < 1e-12, "{m:?}");
    assert!((m.l_et_mm - 70.0).abs() < 1e-9, "{m:?}");
    assert_eq!(m.e_rows, 4);
    assert!(
        (m.e_px_mean - (5.0 + 5.0 + 0.0 + 10.0) / 4.0).abs() < 1e-12,
        "{m:?}"
    );
    assert!((m.e_px_max - 10.0).abs() < 1e-12, "{m:?}");
    // A tip that stands still has no path, whatever the time.
    let still = read(&hand_made(&[
        (0, [0.1, 0.2, 0.3], None),
        (9_000_000_000, [0.1, 0.2, 0.3], None),
    ]));
    assert_eq!(still.l_et_mm, 0.0);
    assert!((still.t_in_s - 9.0).abs() < 1e-12);
}

#[test]
fn stat_of_hand_made_samples() {
    // ||e|| samples 5, 5, 0, 10 held for 0.5 s each, and a NaN that must be ignored.
    let mut s = endotwin::metrics::Stat::default();
    for v in [5.0, 5.0, f64::NAN, 0.0, 10.0] {
        s.push(v, 0.5);
    }
    assert_eq!(s.samples, 4);
    assert!((s.mean - 5.0).abs() < 1e-12);
    // Population standard deviation: sqrt(((0 + 0 + 25 + 25) / 4)).
    assert!((s.std - 12.5f64.sqrt()).abs() < 1e-12, "{s:?}");
    assert_eq!(s.max, 10.0);
    assert!((s.integral - 10.0).abs() < 1e-12);
    // A signal that is negative throughout keeps its own maximum (not 0).
    let mut n = endotwin::metrics::Stat::default();
    n.push(-2.0, 1.0);
    n.push(-3.0, 1.0);
    assert_eq!(n.max, -2.0);
}

#[test]
fn metrics_json_agrees_with_its_own_trace() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let mut s = Scenario::load(&dir.join("task1.toml")).expect("task1 loads");
    s.goal.progress_m = Some(s.twin.endoscope.initial_insertion_m + 0.02);
    s.goal.time_limit_s = 20.0;
    let r = run_scenario(&s, dir, &RunOptions::default()).expect("the run completes");
    let m = &r.metrics;
    assert!(m.success, "{}", m.reason);
    let t = read(&r.trace);
    assert_eq!(
        t.t_in_s, m.t_in_s,
        "T_in is the stamp of the step that reached the goal"
    );
    assert!(
        m.l_et_mm > 15.0,
        "the tip moved at least most of the 20 mm: {}",
        m.l_et_mm
    );
    assert!(
        (t.l_et_mm - m.l_et_mm).abs() <= 1e-9 * m.l_et_mm,
        "L_et {} from the trace, {} in metrics",
        t.l_et_mm,
        m.l_et_mm
    );
    assert_eq!(t.e_rows as u64, m.e_px.samples);
    assert!(
        (t.e_px_mean - m.e_px.mean).abs() <= 1e-9 * m.e_px.mean.max(1.0),
        "||e|| mean {} vs {}",
        t.e_px_mean,
        m.e_px.mean
    );
    assert_eq!(t.e_px_max, m.e_px.max);
}
