//! `endotwin faults`: every fault class injected into a shortened Task 3 run, one run each,
//! with the outcome and what the supervisor did.
//!
//! Each row starts from the same scenario (Task 3, goal shortened to a small progress like
//! `tests/scenarios.rs`), turns one fault on for one scheduled episode, runs it through
//! [`run_scenario`] (the same path as `endotwin run`), and reads the trace: the outcome
//! (`completed`, `stopped safely`, `failed`), the time from the fault's onset to the
//! supervisor's first detection, the worst contact force and elastic energy (the twin's
//! truth), and whether any sent command broke a limit (non-finite, beyond a speed limit, above
//! the insertion speed limit, or driving a deflection beyond its range over one period).

use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

use crate::faults::{FaultKind, FaultsConfig};
use crate::scenario::Scenario;
use crate::twin_run::{run_scenario, RunOptions};

/// Settings of the table.
#[derive(Debug, Clone)]
pub struct TableConfig {
    /// Progress beyond the initial insertion each run must make, m.
    pub advance_m: f64,
    /// Onset of every fault episode, s.
    pub onset_s: f64,
    /// Length of every fault episode, s.
    pub duration_s: f64,
    /// Time limit of each run, s.
    pub time_limit_s: f64,
}

impl Default for TableConfig {
    fn default() -> Self {
        Self {
            advance_m: 0.10,
            // After the exploration (which holds the insertion until about 10.3 s on the
            // paper's tasks), so that every axis is commanded when its fault starts.
            onset_s: 12.0,
            duration_s: 3.0,
            time_limit_s: 60.0,
        }
    }
}

/// A row's case: the fault-free baseline, one fault class, or the non-finite encoder
/// variant of `encoder_glitch`. Named by [`FaultCase::as_str`] in every output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultCase {
    /// `none`: no fault (the baseline).
    None,
    /// One fault class, one episode.
    Class(FaultKind),
    /// `encoder_non_finite`: `encoder_glitch` with non-finite readings.
    EncoderNonFinite,
}

impl FaultCase {
    /// The name in every output (`none`, a `[faults]` sub-table, `encoder_non_finite`).
    pub fn as_str(self) -> &'static str {
        match self {
            FaultCase::None => "none",
            FaultCase::Class(k) => k.as_str(),
            FaultCase::EncoderNonFinite => "encoder_non_finite",
        }
    }
}

impl std::fmt::Display for FaultCase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(self.as_str())
    }
}

impl Serialize for FaultCase {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// How a row's run ended. Named by [`Outcome::as_str`] in every output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// `completed`: the goal was reached.
    Completed,
    /// `stopped safely`: the run ended on a safe stop (the metrics' reason says so).
    StoppedSafely,
    /// `failed`: any other ending.
    Failed,
}

impl Outcome {
    /// The name in every output.
    pub fn as_str(self) -> &'static str {
        match self {
            Outcome::Completed => "completed",
            Outcome::StoppedSafely => "stopped safely",
            Outcome::Failed => "failed",
        }
    }
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(self.as_str())
    }
}

impl Serialize for Outcome {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// One row of the table.
#[derive(Debug, Clone, Serialize)]
pub struct FaultRow {
    /// The fault (a `[faults]` sub-table; `none` is the fault-free baseline).
    pub fault: FaultCase,
    /// `completed`, `stopped safely` or `failed`.
    pub outcome: Outcome,
    /// Why the run ended.
    pub reason: String,
    /// Seconds from the fault's onset to the supervisor's first detection (none: not seen).
    pub time_to_detect_s: Option<f64>,
    /// What the supervisor detected, first detection first.
    pub detections: Vec<String>,
    /// Supervisor modes visited.
    pub modes: Vec<String>,
    /// Worst wall contact force (twin truth), N.
    pub max_contact_force_n: f64,
    /// Worst elastic energy, bending plus torsion (twin truth), J.
    pub max_elastic_energy_j: f64,
    /// Whether any sent command broke a limit.
    pub limit_broken: bool,
    /// Whether any sent command was non-finite.
    pub nan_command: bool,
    /// Simulated duration, s.
    pub sim_time_s: f64,
}

fn faults_with(case: FaultCase, onset_s: f64, duration_s: f64) -> FaultsConfig {
    let mut f = FaultsConfig::default();
    macro_rules! on {
        ($field:ident) => {{
            f.$field.start_s = onset_s;
            f.$field.duration_s = duration_s;
        }};
    }
    match case {
        FaultCase::None => {}
        FaultCase::Class(kind) => match kind {
            FaultKind::CameraDrop => on!(camera_drop),
            FaultKind::CameraFreeze => on!(camera_freeze),
            FaultKind::CameraBlackout => on!(camera_blackout),
            FaultKind::CameraSaturation => on!(camera_saturation),
            FaultKind::FbgDropout => on!(fbg_dropout),
            FaultKind::FbgNoise => on!(fbg_noise),
            FaultKind::FbgDrift => on!(fbg_drift),
            FaultKind::FbgNonFinite => on!(fbg_non_finite),
            FaultKind::MotorStall => on!(motor_stall),
            FaultKind::WheelSlip => on!(wheel_slip),
            FaultKind::EncoderGlitch => on!(encoder_glitch),
            FaultKind::CommandLatency => on!(command_latency),
        },
        FaultCase::EncoderNonFinite => {
            on!(encoder_glitch);
            f.encoder_glitch.non_finite = true;
        }
    }
    f
}

/// The rows of the table, in order: the baseline, each fault class, and the non-finite
/// encoder variant.
pub fn fault_names() -> Vec<FaultCase> {
    let mut v = vec![FaultCase::None];
    v.extend(FaultKind::ALL.map(FaultCase::Class));
    v.push(FaultCase::EncoderNonFinite);
    v
}

/// Runs one row.
pub fn run_row(
    base: &Scenario,
    base_dir: &Path,
    fault: FaultCase,
    t: &TableConfig,
) -> Result<FaultRow> {
    let mut s = base.clone();
    s.goal.progress_m = Some(s.twin.endoscope.initial_insertion_m + t.advance_m);
    s.goal.time_limit_s = t.time_limit_s;
    s.faults = faults_with(fault, t.onset_s, t.duration_s);
    let r = run_scenario(&s, base_dir, &RunOptions::default())
        .with_context(|| format!("fault `{fault}`"))?;
    let m = &r.metrics;
    let outcome = if m.success {
        Outcome::Completed
    } else if m.reason.starts_with("stopped safely") {
        Outcome::StoppedSafely
    } else {
        Outcome::Failed
    };
    let lim = s.safety_limits();
    let dt = s.control_period_ns() as f64 * 1e-9;
    let mut rdr = csv::Reader::from_reader(r.trace.as_bytes());
    let h = rdr.headers()?.clone();
    let col = |name: &str| {
        h.iter()
            .position(|c| c == name)
            .with_context(|| format!("trace column {name}"))
    };
    let (c_t, c_cmd, c_q) = (col("t_ns")?, col("cmd1_rad_s")?, col("true_q1_rad")?);
    let (c_f, c_b, c_tor, c_mode, c_det) = (
        col("max_contact_n")?,
        col("bending_j")?,
        col("torsion_j")?,
        col("supervisor_mode")?,
        col("detections")?,
    );
    let onset_ns = (t.onset_s * 1e9) as u64;
    let mut row = FaultRow {
        fault,
        outcome,
        reason: m.reason.clone(),
        time_to_detect_s: None,
        detections: vec![],
        modes: vec![],
        max_contact_force_n: 0.0,
        max_elastic_energy_j: 0.0,
        limit_broken: false,
        nan_command: false,
        sim_time_s: 0.0,
    };
    for rec in rdr.records() {
        let rec = rec?;
        let num = |i: usize| {
            rec.get(i)
                .and_then(|v| v.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        let t_ns: u64 = rec.get(c_t).and_then(|v| v.parse().ok()).unwrap_or(0);
        row.sim_time_s = t_ns as f64 * 1e-9;
        let cmd = [num(c_cmd), num(c_cmd + 1), num(c_cmd + 2)];
        let q = [num(c_q), num(c_q + 1), num(c_q + 2)];
        if !cmd.iter().all(|v| v.is_finite()) {
            row.nan_command = true;
            row.limit_broken = true;
        }
        let tol = 1e-9;
        for (i, c) in cmd.iter().enumerate() {
            if c.abs() > lim.motors.velocity_max[i] * (1.0 + tol) {
                row.limit_broken = true;
            }
        }
        if cmd[2] > lim.max_insertion_speed_m_s * (1.0 + tol) {
            row.limit_broken = true;
        }
        for i in 0..2 {
            // The command may not drive a deflection further out of range over one period.
            let next = q[i] + cmd[i] * dt;
            if next.abs() > lim.max_deflection_rad + 0.01 && next.abs() > q[i].abs() {
                row.limit_broken = true;
            }
        }
        row.max_contact_force_n = row.max_contact_force_n.max(num(c_f));
        row.max_elastic_energy_j = row.max_elastic_energy_j.max(num(c_b) + num(c_tor));
        let mode = rec.get(c_mode).unwrap_or("").to_string();
        if !mode.is_empty() && !row.modes.contains(&mode) {
            row.modes.push(mode);
        }
        for d in rec.get(c_det).unwrap_or("").split_whitespace() {
            if t_ns >= onset_ns && row.time_to_detect_s.is_none() && fault != FaultCase::None {
                row.time_to_detect_s = Some((t_ns - onset_ns) as f64 * 1e-9);
            }
            if !row.detections.iter().any(|x| x == d) {
                row.detections.push(d.to_string());
            }
        }
    }
    Ok(row)
}

/// Runs every row (see [`fault_names`]).
pub fn run(
    base: &Scenario,
    base_dir: &Path,
    t: &TableConfig,
    mut progress: impl FnMut(&FaultRow),
) -> Result<Vec<FaultRow>> {
    let mut rows = vec![];
    for f in fault_names() {
        let row = run_row(base, base_dir, f, t)?;
        progress(&row);
        rows.push(row);
    }
    Ok(rows)
}

/// Whether the table meets its goal: no limit broken, no non-finite command, every run
/// completed or stopped safely.
pub fn pass(rows: &[FaultRow]) -> bool {
    rows.iter()
        .all(|r| !r.limit_broken && !r.nan_command && r.outcome != Outcome::Failed)
}

/// The table as text.
pub fn format_table(rows: &[FaultRow]) -> String {
    let mut out = format!(
        "{:<20} {:<15} {:>9} {:>9} {:>9} {:>6} {:>4}  {}\n",
        "fault",
        "outcome",
        "detect_s",
        "force_N",
        "energy_J",
        "limit",
        "NaN",
        "detections / reason"
    );
    for r in rows {
        let detect = r
            .time_to_detect_s
            .map(|t| format!("{t:.3}"))
            .unwrap_or_else(|| "-".into());
        out.push_str(&format!(
            "{:<20} {:<15} {:>9} {:>9.3} {:>9.4} {:>6} {:>4}  {} | {}\n",
            r.fault,
            r.outcome,
            detect,
            r.max_contact_force_n,
            r.max_elastic_energy_j,
            if r.limit_broken { "BROKE" } else { "ok" },
            if r.nan_command { "yes" } else { "no" },
            if r.detections.is_empty() {
                "-".to_string()
            } else {
                r.detections.join(" ")
            },
            r.reason
        ));
    }
    out
}
