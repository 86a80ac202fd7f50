//! Ctrl-C: an interrupt stops the run at the next step with every output written (its own
//! test binary: the interrupt flag is process-wide).

use std::path::Path;

use endotwin::scenario::Scenario;
use endotwin::twin_run::{run_scenario, RunOptions};

#[test]
fn an_interrupt_stops_the_run_and_writes_everything() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
    let s = Scenario::load(&dir.join("task1.toml")).unwrap();
    let out = std::env::temp_dir().join(format!("endotwin-interrupt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    endotwin::guard::request_interrupt();
    let r = run_scenario(&s, dir, &RunOptions { out: Some(out.clone()), ..Default::default() }).unwrap();
    endotwin::guard::clear_interrupt();
    assert_eq!(r.metrics.reason, "interrupted (Ctrl-C)");
    assert!(!r.metrics.success);
    assert_eq!(r.metrics.steps, 1);
    assert_eq!(std::fs::read_to_string(out.join("trace.csv")).unwrap(), r.trace, "the trace on disk is the whole trace");
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(m["reason"], "interrupted (Ctrl-C)");
    let _ = std::fs::remove_dir_all(&out);
}
