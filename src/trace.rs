//! The twin's trace (`trace.csv`): one [`TraceRow`] per control step, written as CSV.
//!
//! The row is one serialisable struct: its fields, in order, are the columns of
//! [`TRACE_HEADER`] (checked by a test), and every value is written as Rust's `Display` writes
//! it (shortest round-trip decimal, no exponent), an absent value as an empty field.

use anyhow::{Context, Result};
use serde::{Serialize, Serializer};

/// The trace's columns (CSV, one row per control step). Deterministic: no wall-clock field.
/// The field names of [`TraceRow`], in order.
pub const TRACE_HEADER: &str = "t_ns,seq,q1_rad,q2_rad,q3_m,qd1_rad_s,qd2_rad_s,qd3_m_s,cmd1_rad_s,cmd2_rad_s,cmd3_m_s,supervised,law,roi_found,y_u_px,y_v_px,e_u_px,e_v_px,insertion_scale,mpc_cost,mpc_iterations,fallback,energy_fbg_j,energy_predicted_j,shape_flow_error,tip_x_m,tip_y_m,tip_z_m,insertion_m,progress_m,bending_j,torsion_j,max_contact_n,max_penetration_m,supervisor_mode,detections,true_q1_rad,true_q2_rad,true_q3_m,tissue_force_total_n,wall_displacement_max_m,loops,turning_rad,reduction,reductions,contact_behind_tip_m,held_tip";

/// A number as `Display` writes it (`0.15`, `0`, `0.0000000012`, `NaN`).
fn num<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(v)
}

/// An optional number: `Display`, or an empty field.
fn opt<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        Some(v) => s.collect_str(v),
        None => s.serialize_str(""),
    }
}

/// A flag as `1` or `0`.
fn flag<S: Serializer>(v: &bool, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_u8(*v as u8)
}

/// An optional flag: `1`, `0` or an empty field.
fn opt_flag<S: Serializer>(v: &Option<bool>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        Some(b) => s.serialize_u8(*b as u8),
        None => s.serialize_str(""),
    }
}

/// The law as its `Debug` name (`Mpc`, `Explore`, ...), as the trace has always named it.
fn law<S: Serializer>(v: &endotwin_controller::Law, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&format_args!("{v:?}"))
}

/// One row of `trace.csv`: the loop's reading and command, the controller's telemetry, the
/// safety supervisor and the twin's truth (sim-only) at one control step.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TraceRow {
    /// Time of the step, ns.
    pub t_ns: u64,
    /// Step number.
    pub seq: u64,
    /// Encoder q1, rad.
    #[serde(serialize_with = "num")]
    pub q1_rad: f64,
    /// Encoder q2, rad.
    #[serde(serialize_with = "num")]
    pub q2_rad: f64,
    /// Encoder q3, m.
    #[serde(serialize_with = "num")]
    pub q3_m: f64,
    /// Motor speed qdot1, rad/s.
    #[serde(serialize_with = "num")]
    pub qd1_rad_s: f64,
    /// Motor speed qdot2, rad/s.
    #[serde(serialize_with = "num")]
    pub qd2_rad_s: f64,
    /// Motor speed qdot3, m/s.
    #[serde(serialize_with = "num")]
    pub qd3_m_s: f64,
    /// Sent command, axis 1, rad/s.
    #[serde(serialize_with = "num")]
    pub cmd1_rad_s: f64,
    /// Sent command, axis 2, rad/s.
    #[serde(serialize_with = "num")]
    pub cmd2_rad_s: f64,
    /// Sent command, axis 3, m/s.
    #[serde(serialize_with = "num")]
    pub cmd3_m_s: f64,
    /// Whether the safety supervisor changed the navigator's command.
    #[serde(serialize_with = "flag")]
    pub supervised: bool,
    /// The law that produced the command.
    #[serde(serialize_with = "law")]
    pub law: endotwin_controller::Law,
    /// Whether the lumen was found in this step's frame (empty: no new frame).
    #[serde(serialize_with = "opt_flag")]
    pub roi_found: Option<bool>,
    /// Feature y, u, px.
    #[serde(serialize_with = "opt")]
    pub y_u_px: Option<f64>,
    /// Feature y, v, px.
    #[serde(serialize_with = "opt")]
    pub y_v_px: Option<f64>,
    /// Image error e, u, px.
    #[serde(serialize_with = "opt")]
    pub e_u_px: Option<f64>,
    /// Image error e, v, px.
    #[serde(serialize_with = "opt")]
    pub e_v_px: Option<f64>,
    /// Insertion speed scale, in [0, 1].
    #[serde(serialize_with = "num")]
    pub insertion_scale: f64,
    /// MPC cost at the solution.
    #[serde(serialize_with = "opt")]
    pub mpc_cost: Option<f64>,
    /// Interior-point iterations of the step's QPs.
    pub mpc_iterations: u32,
    /// Whether the MPC fell back to the velocity law.
    #[serde(serialize_with = "flag")]
    pub fallback: bool,
    /// Energy reported by the FBG reconstruction, J.
    #[serde(serialize_with = "opt")]
    pub energy_fbg_j: Option<f64>,
    /// E(t) predicted one step earlier, J.
    #[serde(serialize_with = "opt")]
    pub energy_predicted_j: Option<f64>,
    /// |sdot~_a|, 1/(m s).
    #[serde(serialize_with = "opt")]
    pub shape_flow_error: Option<f64>,
    /// True tip position x, m.
    #[serde(serialize_with = "num")]
    pub tip_x_m: f64,
    /// True tip position y, m.
    #[serde(serialize_with = "num")]
    pub tip_y_m: f64,
    /// True tip position z, m.
    #[serde(serialize_with = "num")]
    pub tip_z_m: f64,
    /// True insertion, m.
    #[serde(serialize_with = "num")]
    pub insertion_m: f64,
    /// True progress along the lumen, m.
    #[serde(serialize_with = "num")]
    pub progress_m: f64,
    /// True bending energy, J.
    #[serde(serialize_with = "num")]
    pub bending_j: f64,
    /// True torsion energy, J.
    #[serde(serialize_with = "num")]
    pub torsion_j: f64,
    /// Largest wall contact force, N.
    #[serde(serialize_with = "num")]
    pub max_contact_n: f64,
    /// Largest penetration, m.
    #[serde(serialize_with = "num")]
    pub max_penetration_m: f64,
    /// The safety supervisor's mode.
    pub supervisor_mode: &'static str,
    /// The supervisor's detections, space-separated.
    pub detections: String,
    /// True q1, rad.
    #[serde(serialize_with = "num")]
    pub true_q1_rad: f64,
    /// True q2, rad.
    #[serde(serialize_with = "num")]
    pub true_q2_rad: f64,
    /// True q3, m.
    #[serde(serialize_with = "num")]
    pub true_q3_m: f64,
    /// Total tissue normal force (living colon), N.
    #[serde(serialize_with = "opt")]
    pub tissue_force_total_n: Option<f64>,
    /// Largest wall displacement (living colon), m.
    #[serde(serialize_with = "opt")]
    pub wall_displacement_max_m: Option<f64>,
    /// Loops in the true shape.
    pub loops: usize,
    /// Total turning angle of the true shape, rad.
    #[serde(serialize_with = "num")]
    pub turning_rad: f64,
    /// The loop reduction's phase (empty when off).
    pub reduction: &'static str,
    /// Reductions so far (empty when off).
    #[serde(serialize_with = "opt")]
    pub reductions: Option<f64>,
    /// How far behind the tip, along the scope, the strongest wall contact is, m (empty
    /// without contact; `ScopeTruth::strongest_contact_behind_tip_m`).
    #[serde(serialize_with = "opt")]
    pub contact_behind_tip_m: Option<f64>,
    /// The held-tip guard: 1 while it holds the deflection, 0 while not (empty when off).
    #[serde(serialize_with = "opt")]
    pub held_tip: Option<f64>,
}

/// The columns of [`TRACE_HEADER`] a robot knows too (the loop's reading and command and the
/// controller's telemetry, `t_ns` to `shape_flow_error`): the robot's trace starts with them.
pub const LOOP_COLUMNS: usize = 25;

/// A trace row with what the loop knows at one step (reading, sent command, telemetry, the
/// supervisor, the loop reduction); the twin's truth left at its defaults. Shared by the
/// twin's trace (which adds the truth) and the robot's.
pub fn loop_record(r: &crate::runner::StepRecord<'_>) -> TraceRow {
    let m = &r.frame.motors;
    let t = &r.step.telemetry;
    TraceRow {
        t_ns: r.frame.stamp.t_ns,
        seq: r.frame.stamp.seq,
        q1_rad: m.position[0],
        q2_rad: m.position[1],
        q3_m: m.position[2],
        qd1_rad_s: m.velocity[0],
        qd2_rad_s: m.velocity[1],
        qd3_m_s: m.velocity[2],
        cmd1_rad_s: r.sent.velocity[0],
        cmd2_rad_s: r.sent.velocity[1],
        cmd3_m_s: r.sent.velocity[2],
        supervised: r.supervised,
        law: t.law,
        roi_found: t.roi_found,
        y_u_px: t.y.map(|y| y[0]),
        y_v_px: t.y.map(|y| y[1]),
        e_u_px: t.e_px.map(|e| e[0]),
        e_v_px: t.e_px.map(|e| e[1]),
        insertion_scale: t.insertion_scale,
        mpc_cost: t.mpc_cost,
        mpc_iterations: t.mpc_iterations,
        fallback: t.fallback.is_some(),
        energy_fbg_j: t.energy_fbg_j,
        energy_predicted_j: t.energy_predicted_j,
        shape_flow_error: t.shape_flow_error,
        supervisor_mode: r.supervisor.mode.name(),
        detections: r
            .supervisor
            .detections
            .iter()
            .map(|d| d.name())
            .collect::<Vec<_>>()
            .join(" "),
        reduction: t.reduction.map(|r| r.phase.name()).unwrap_or_default(),
        reductions: t.reduction.map(|r| r.count as f64),
        held_tip: t.held_tip.map(|h| if h { 1.0 } else { 0.0 }),
        ..TraceRow::default()
    }
}

impl TraceRow {
    /// The first [`LOOP_COLUMNS`] columns as CSV (no field of them holds a comma).
    pub fn loop_csv(&self) -> String {
        let line = self.to_csv();
        let mut fields = line.split(',');
        (&mut fields)
            .take(LOOP_COLUMNS)
            .collect::<Vec<_>>()
            .join(",")
    }

    /// The row as one CSV line, without its line end.
    pub fn to_csv(&self) -> String {
        let mut w = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(Vec::with_capacity(512));
        // Writing into memory fails only on a serialiser bug, which the tests would show.
        w.serialize(self).expect("a trace row serialises");
        let bytes = w.into_inner().expect("writing into memory");
        let mut line = String::from_utf8(bytes).expect("the row is UTF-8");
        while line.ends_with(['\n', '\r']) {
            line.pop();
        }
        line
    }

    /// The header the struct's fields give (equal to [`TRACE_HEADER`]).
    pub fn header() -> String {
        let mut w = csv::Writer::from_writer(vec![]);
        w.serialize(TraceRow::default())
            .expect("a trace row serialises");
        let text = String::from_utf8(w.into_inner().expect("in memory")).expect("UTF-8");
        text.lines().next().unwrap_or_default().to_string()
    }
}

/// A trace's header, to find its columns by name (for readers of `trace.csv`).
pub struct TraceHeader<'a> {
    names: Vec<&'a str>,
}

impl<'a> TraceHeader<'a> {
    /// Splits a trace into its header and its data rows.
    pub fn split(trace: &'a str) -> Result<(Self, std::str::Lines<'a>)> {
        let mut lines = trace.lines();
        let names = lines.next().context("empty trace")?.split(',').collect();
        Ok((Self { names }, lines))
    }

    /// The index of column `name`.
    pub fn col(&self, name: &str) -> Result<usize> {
        self.names
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("trace has no column `{name}`"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fields_give_the_header() {
        assert_eq!(TraceRow::header(), TRACE_HEADER);
        let names: Vec<&str> = TRACE_HEADER.split(',').collect();
        assert_eq!(names[LOOP_COLUMNS - 1], "shape_flow_error");
        assert_eq!(
            names[LOOP_COLUMNS], "tip_x_m",
            "the truth follows the loop's columns"
        );
    }

    #[test]
    fn values_are_written_as_display_writes_them() {
        let row = TraceRow {
            t_ns: 33_333_333,
            seq: 1,
            q1_rad: 0.44999999999999996,
            q2_rad: 3.5e-41,
            q3_m: 0.15,
            roi_found: Some(true),
            e_u_px: Some(-0.5),
            supervised: true,
            supervisor_mode: "nominal",
            detections: "camera_missing lumen_lost".into(),
            ..TraceRow::default()
        };
        let line = row.to_csv();
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), TRACE_HEADER.split(',').count());
        assert_eq!(
            &fields[..5],
            [
                "33333333",
                "1",
                "0.44999999999999996",
                &format!("{}", 3.5e-41),
                "0.15"
            ]
        );
        assert_eq!(fields[5], "0");
        assert_eq!(fields[11], "1");
        assert_eq!(fields[12], "Stop");
        assert_eq!(fields[13], "1");
        assert_eq!(fields[14], "");
        assert_eq!(fields[16], "-0.5");
        assert_eq!(fields[34], "nominal");
        assert_eq!(fields[35], "camera_missing lumen_lost");
    }
}
