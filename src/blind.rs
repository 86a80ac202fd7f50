//! `endotwin blind`: a blind push (tip held straight, insertion only at a constant speed) into a
//! scenario's phantom, the experiment of issue 17 that shows loops forming in a mobile sigmoid.
//!
//! Per control period (the camera's rate; no image is used) the run records the true shaft's
//! loops and the FBG-reconstructed shaft's loops (the controller's own `FbgShapeSensor` on the
//! twin's interrogator samples), and the insertion efficiency: tip advance along the centreline
//! per unit of shaft insertion over a 50 mm window. A loop "forms" when the efficiency stays below
//! 0.3 over at least 100 mm of insertion; the report gives the first time each shape shows a loop.

use anyhow::{Context, Result};
use endotwin_controller::fbg::FbgShapeSensor;
use endotwin_controller::loops::{
    find_loops, turning_angle_rad, writhe, FollowTheLeader, LoopParams,
};
use endotwin_hal::{FbgInterrogator, MotorCommand, Motors, Stamp};
use serde::Serialize;

use crate::metrics::{
    LoopMetrics, FTL_STEP_M, LOOP_EFFICIENCY_WINDOW_M as FTL_WINDOW_M, LOW_EFFICIENCY,
};
use crate::scenario::Scenario;

/// Shaft insertion over which a low efficiency makes a loop, m (issue 17: 100 mm).
pub const LOOP_MIN_INSERTION_M: f64 = 0.10;

/// One blind push.
#[derive(Debug, Clone, Serialize)]
pub struct BlindRun {
    /// Scenario seed of the run.
    pub seed: u64,
    /// Simulated seconds.
    pub seconds: f64,
    /// Final shaft insertion past the entry, m.
    pub insertion_m: f64,
    /// Final tip progress along the centreline, m.
    pub progress_m: f64,
    /// Loop and efficiency figures of the true shape.
    pub min_efficiency: Option<f64>,
    /// Longest insertion with efficiency below 0.3, mm.
    pub low_efficiency_insertion_mm: f64,
    /// Whether a loop formed (efficiency < 0.3 over >= 100 mm).
    pub loop_formed: bool,
    /// Most loops at once (true shape) and the largest size, mm.
    pub max_loops_true: usize,
    /// Largest loop on the true shape, mm.
    pub max_loop_size_true_mm: f64,
    /// First time a loop showed on the true shape, s.
    pub first_loop_true_s: Option<f64>,
    /// First time a loop showed on the FBG shape, s.
    pub first_loop_fbg_s: Option<f64>,
    /// Most loops at once on the FBG shape.
    pub max_loops_fbg: usize,
    /// Largest tissue force on one patch, N, and the largest summed tissue force, N.
    pub max_patch_force_n: f64,
    /// Largest summed tissue force, N.
    pub max_total_force_n: f64,
    /// Largest centreline displacement of the colon, mm.
    pub max_centreline_displacement_mm: f64,
    /// Largest tether force, N.
    pub max_tether_force_n: f64,
    /// Largest total turning of the true shaft's tangent, rad (a straight shaft: 0; one
    /// closed loop adds 2 pi).
    pub max_turning_true_rad: f64,
    /// Largest total turning of the FBG-reconstructed shaft, rad.
    pub max_turning_fbg_rad: f64,
    /// Largest |writhe| of the true shaft (an alpha loop: near 1; planar N or S: near 0).
    pub max_abs_writhe_true: f64,
    /// Per control step, when a trace was asked for.
    #[serde(skip)]
    pub trace: Vec<BlindSample>,
    /// The true shaft's joint points at the end, m (proximal first).
    #[serde(skip)]
    pub final_shape_true_m: Vec<[f64; 3]>,
    /// The FBG-reconstructed shaft at the end, m (in the fibre's base frame).
    #[serde(skip)]
    pub final_shape_fbg_m: Vec<[f64; 3]>,
    /// First time the true efficiency fell below 0.3 (the start of the stall), s.
    pub stall_true_s: Option<f64>,
    /// Time the loop formed by the criterion (efficiency below 0.3 over 100 mm), s.
    pub loop_formed_s: Option<f64>,
    /// First time the FBG shape's follow-the-leader efficiency fell below 0.3, s: the robot's
    /// detection of the stall (FBG shape and the wheels' encoder only).
    pub stall_fbg_s: Option<f64>,
    /// The same detector on the true shape, s.
    pub stall_ftl_true_s: Option<f64>,
    /// The state at the end of the push (before any withdrawal).
    pub at_push_end: Option<BlindState>,
    /// The state at the end of the withdrawal, when one was asked for.
    pub at_withdrawal_end: Option<BlindState>,
}

/// The colon and the shaft at one instant of a blind push.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct BlindState {
    /// Shaft insertion past the entry, m.
    pub insertion_m: f64,
    /// Tip progress along the centreline, m.
    pub progress_m: f64,
    /// Largest displacement of the colon's centreline from rest now, m.
    pub colon_displacement_m: f64,
    /// Largest tether force now, N.
    pub tether_force_n: f64,
    /// Total turning of the true shaft now, rad.
    pub turning_true_rad: f64,
}

/// One control step of a blind push (the `--trace` CSV).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct BlindSample {
    /// Simulated time, s.
    pub t_s: f64,
    /// Shaft insertion past the entry, m.
    pub insertion_m: f64,
    /// Tip progress along the (material) centreline, m.
    pub progress_m: f64,
    /// Insertion efficiency over the last 50 mm of insertion (NaN until 50 mm are inserted).
    pub efficiency: f64,
    /// Loops on the true shape now.
    pub loops_true: usize,
    /// Loops on the FBG shape now (NaN-free: 0 without an estimate).
    pub loops_fbg: usize,
    /// Total turning of the true shaft, rad.
    pub turning_true_rad: f64,
    /// Total turning of the FBG shaft, rad (NaN without an estimate).
    pub turning_fbg_rad: f64,
    /// Writhe of the true shaft.
    pub writhe_true: f64,
    /// Tip position, m.
    pub tip_x_m: f64,
    /// Tip position, m.
    pub tip_y_m: f64,
    /// Tip position, m.
    pub tip_z_m: f64,
    /// Largest centreline displacement of the colon now, m.
    pub colon_displacement_m: f64,
    /// Summed tissue force now, N.
    pub tissue_force_total_n: f64,
    /// Follow-the-leader efficiency of the FBG shape (NaN until a window is inserted).
    pub ftl_efficiency_fbg: f64,
    /// Follow-the-leader efficiency of the true shape.
    pub ftl_efficiency_true: f64,
}

/// Runs one blind push of `travel_m` at `speed_m_s` on `s` (its seed), then pulls the shaft
/// back by `withdraw_m` at the same speed (0: no withdrawal; the sigmoid reduction manoeuvre).
pub fn run_one(
    s: &Scenario,
    base_dir: &std::path::Path,
    travel_m: f64,
    withdraw_m: f64,
    speed_m_s: f64,
    keep_trace: bool,
) -> Result<BlindRun> {
    anyhow::ensure!(
        speed_m_s > 0.0 && travel_m >= 0.0 && withdraw_m >= 0.0,
        "blind push: speed must be > 0 and travel and withdrawal >= 0 (got {speed_m_s} m/s, {travel_m} m, {withdraw_m} m)"
    );
    let mut twin =
        endotwin_sim::twin::Twin::new(&s.twin, s.seed, base_dir).context("building the twin")?;
    let mut sensor = FbgShapeSensor::new(
        twin.fbg_calibration().clone(),
        s.elastic_model(),
        s.shape_sensing.clone(),
    )
    .context("building the FBG shape sensor")?;
    let period_ns = s.control_period_ns();
    let dt_s = period_ns as f64 * 1e-9;
    let push_steps = (travel_m / speed_m_s / dt_s).round() as u64;
    let steps = push_steps + (withdraw_m / speed_m_s / dt_s).round() as u64;
    let seconds = steps as f64 * dt_s;
    let params = LoopParams::default();
    let mut lm = LoopMetrics::default();
    let mut out = BlindRun {
        seed: s.seed,
        seconds,
        insertion_m: 0.0,
        progress_m: 0.0,
        min_efficiency: None,
        low_efficiency_insertion_mm: 0.0,
        loop_formed: false,
        max_loops_true: 0,
        max_loop_size_true_mm: 0.0,
        first_loop_true_s: None,
        first_loop_fbg_s: None,
        max_loops_fbg: 0,
        max_patch_force_n: 0.0,
        max_total_force_n: 0.0,
        max_centreline_displacement_mm: 0.0,
        max_tether_force_n: 0.0,
        max_turning_true_rad: 0.0,
        max_turning_fbg_rad: 0.0,
        max_abs_writhe_true: 0.0,
        trace: Vec::new(),
        final_shape_true_m: Vec::new(),
        final_shape_fbg_m: Vec::new(),
        at_push_end: None,
        at_withdrawal_end: None,
        stall_true_s: None,
        loop_formed_s: None,
        stall_fbg_s: None,
        stall_ftl_true_s: None,
    };
    let active_m = s.twin.endoscope.active_length_m;
    let mut ftl_fbg = FollowTheLeader::new(FTL_WINDOW_M, FTL_STEP_M, active_m);
    let mut ftl_true = FollowTheLeader::new(FTL_WINDOW_M, FTL_STEP_M, active_m);
    let mut true_s: Vec<f64> = Vec::new();
    let mut last_fbg: Vec<[f64; 3]> = Vec::new();
    for k in 1..=steps {
        let now = Stamp::new(k * period_ns, k);
        let cmd = MotorCommand {
            stamp: now,
            velocity: [
                0.0,
                0.0,
                if k <= push_steps {
                    speed_m_s
                } else {
                    -speed_m_s
                },
            ],
        };
        Motors::command(&mut twin, &cmd).context("commanding the twin")?;
        twin.advance_to(now.t_ns);
        let mut est = None;
        while let Some(sample) = twin.read(now).context("reading the fibre")? {
            if let Ok(e) = sensor.update(&sample) {
                est = Some(e);
            }
        }
        let t = k as f64 * dt_s;
        let truth = twin.truth();
        let (loops, eff) = lm.push(
            &truth.joint_points_m,
            truth.insertion_m,
            truth.progress_m,
            dt_s,
        );
        if !loops.is_empty() && out.first_loop_true_s.is_none() {
            out.first_loop_true_s = Some(t);
        }
        if eff.is_some_and(|v| v < LOW_EFFICIENCY) && k <= push_steps {
            out.stall_true_s.get_or_insert(t);
        }
        if out.loop_formed_s.is_none()
            && lm.max_low_efficiency_insertion_mm >= LOOP_MIN_INSERTION_M * 1e3
        {
            out.loop_formed_s = Some(t);
        }
        // The same follow-the-leader detector on the true shape (joint points, arc length
        // from the proximal joint) with the true insertion.
        true_s.clear();
        let mut acc = 0.0;
        for (i, p) in truth.joint_points_m.iter().enumerate() {
            if i > 0 {
                let q = truth.joint_points_m[i - 1];
                acc +=
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
            }
            true_s.push(acc);
        }
        ftl_true.push(&truth.joint_points_m, &true_s, truth.insertion_m);
        let ftl_eff_true = ftl_true.efficiency();
        if ftl_eff_true.is_some_and(|v| v < LOW_EFFICIENCY) && k <= push_steps {
            out.stall_ftl_true_s.get_or_insert(t);
        }
        let turning_true = turning_angle_rad(&truth.joint_points_m);
        let writhe_true = writhe(&truth.joint_points_m);
        out.max_turning_true_rad = out.max_turning_true_rad.max(turning_true);
        out.max_abs_writhe_true = out.max_abs_writhe_true.max(writhe_true.abs());
        let (mut loops_fbg, mut turning_fbg) = (0, f64::NAN);
        if let Some(e) = est {
            let fl = find_loops(&e.points_m, &params);
            loops_fbg = fl.len();
            turning_fbg = turning_angle_rad(&e.points_m);
            out.max_turning_fbg_rad = out.max_turning_fbg_rad.max(turning_fbg);
            out.max_loops_fbg = out.max_loops_fbg.max(fl.len());
            if !fl.is_empty() && out.first_loop_fbg_s.is_none() {
                out.first_loop_fbg_s = Some(t);
            }
            // What the robot knows of the insertion: the wheels' encoder.
            ftl_fbg.push(&e.points_m, &e.s_m, truth.q[2]);
            if ftl_fbg.efficiency().is_some_and(|v| v < LOW_EFFICIENCY) && k <= push_steps {
                out.stall_fbg_s.get_or_insert(t);
            }
            last_fbg = e.points_m;
        }
        let fmax = truth.max_contact_force_n();
        out.max_patch_force_n = out.max_patch_force_n.max(fmax);
        if let Some(tt) = &truth.tissue {
            out.max_total_force_n = out.max_total_force_n.max(tt.total_normal_force_n);
            out.max_centreline_displacement_mm = out
                .max_centreline_displacement_mm
                .max(tt.max_centreline_displacement_m * 1e3);
            out.max_tether_force_n = out.max_tether_force_n.max(tt.max_tether_force_n);
        }
        out.insertion_m = truth.insertion_m;
        out.progress_m = truth.progress_m;
        if keep_trace {
            let tip = truth.camera.translation.vector;
            let tt = truth.tissue.as_ref();
            out.trace.push(BlindSample {
                t_s: t,
                insertion_m: truth.insertion_m,
                progress_m: truth.progress_m,
                efficiency: eff.unwrap_or(f64::NAN),
                loops_true: loops.len(),
                loops_fbg,
                turning_true_rad: turning_true,
                turning_fbg_rad: turning_fbg,
                writhe_true,
                tip_x_m: tip.x,
                tip_y_m: tip.y,
                tip_z_m: tip.z,
                colon_displacement_m: tt.map_or(0.0, |c| c.max_centreline_displacement_m),
                tissue_force_total_n: tt.map_or(0.0, |c| c.total_normal_force_n),
                ftl_efficiency_fbg: ftl_fbg.efficiency().unwrap_or(f64::NAN),
                ftl_efficiency_true: ftl_eff_true.unwrap_or(f64::NAN),
            });
        }
        if k == push_steps || (k == steps && steps > push_steps) {
            let st = BlindState {
                insertion_m: truth.insertion_m,
                progress_m: truth.progress_m,
                colon_displacement_m: truth
                    .tissue
                    .as_ref()
                    .map_or(0.0, |c| c.max_centreline_displacement_m),
                tether_force_n: truth.tissue.as_ref().map_or(0.0, |c| c.max_tether_force_n),
                turning_true_rad: turning_true,
            };
            if k == push_steps {
                out.at_push_end = Some(st);
            } else {
                out.at_withdrawal_end = Some(st);
            }
        }
        if k == steps {
            out.final_shape_true_m = truth.joint_points_m.clone();
            out.final_shape_fbg_m = last_fbg.clone();
        }
        if !truth.progress_m.is_finite() {
            anyhow::bail!(
                "seed {}: physics produced a non-finite state at {t:.2} s",
                s.seed
            );
        }
    }
    out.min_efficiency = lm.min_insertion_efficiency;
    out.low_efficiency_insertion_mm = lm.max_low_efficiency_insertion_mm;
    out.loop_formed = lm.max_low_efficiency_insertion_mm >= LOOP_MIN_INSERTION_M * 1e3;
    out.max_loops_true = lm.max_loop_count;
    out.max_loop_size_true_mm = lm.max_loop_size_mm;
    Ok(out)
}

/// Blind pushes over `seeds` consecutive seeds (scenario seed + 0, 1, ...). Each seed draws the
/// scope's initial roll and insertion offset from its own stream, so the pushes differ.
pub fn run(
    s: &Scenario,
    base_dir: &std::path::Path,
    seeds: u64,
    travel_m: f64,
    withdraw_m: f64,
    speed_m_s: f64,
    keep_trace: bool,
) -> Result<Vec<BlindRun>> {
    let mut out = Vec::new();
    for i in 0..seeds {
        let mut si = s.clone();
        si.seed = s.seed + i;
        let mut rng = endotwin_sim::rng::SimRng::new(si.seed).fork("blind");
        // Up to +-0.5 rad of roll and +-20 mm of initial insertion: the trials differ in how the
        // shaft meets the sigmoid.
        si.twin.endoscope.initial_roll_rad += rng.range(-0.5, 0.5);
        si.twin.endoscope.initial_insertion_m =
            (si.twin.endoscope.initial_insertion_m + rng.range(-0.02, 0.02)).max(0.05);
        out.push(run_one(
            &si, base_dir, travel_m, withdraw_m, speed_m_s, keep_trace,
        )?);
    }
    Ok(out)
}

/// Writes each run's per-step trace (`blind_seed<N>.csv`) and its final true and FBG shapes
/// (`shape_seed<N>.csv`: `which,x_m,y_m,z_m`) into `dir`.
pub fn write_traces(dir: &std::path::Path, runs: &[BlindRun]) -> Result<()> {
    use std::fmt::Write as _;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for r in runs {
        let mut csv = String::from(
            "t_s,insertion_m,progress_m,efficiency,loops_true,loops_fbg,turning_true_rad,turning_fbg_rad,writhe_true,tip_x_m,tip_y_m,tip_z_m,colon_displacement_m,tissue_force_total_n,ftl_efficiency_fbg,ftl_efficiency_true\n",
        );
        for b in &r.trace {
            let _ = writeln!(
                csv,
                "{:.4},{:.5},{:.5},{:.4},{},{},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.5},{:.4},{:.4},{:.4}",
                b.t_s,
                b.insertion_m,
                b.progress_m,
                b.efficiency,
                b.loops_true,
                b.loops_fbg,
                b.turning_true_rad,
                b.turning_fbg_rad,
                b.writhe_true,
                b.tip_x_m,
                b.tip_y_m,
                b.tip_z_m,
                b.colon_displacement_m,
                b.tissue_force_total_n,
                b.ftl_efficiency_fbg,
                b.ftl_efficiency_true
            );
        }
        let p = dir.join(format!("blind_seed{}.csv", r.seed));
        std::fs::write(&p, csv).with_context(|| format!("writing {}", p.display()))?;
        let mut sh = String::from("which,x_m,y_m,z_m\n");
        for (which, pts) in [
            ("true", &r.final_shape_true_m),
            ("fbg", &r.final_shape_fbg_m),
        ] {
            for q in pts.iter() {
                let _ = writeln!(sh, "{which},{:.5},{:.5},{:.5}", q[0], q[1], q[2]);
            }
        }
        let p = dir.join(format!("shape_seed{}.csv", r.seed));
        std::fs::write(&p, sh).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
