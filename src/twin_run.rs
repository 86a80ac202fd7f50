//! `endotwin run`: one navigation run of a scenario in the twin, with trace and metrics.
//!
//! The twin is bound to the controller only through the hal traits (the runner's [`Plant`]);
//! ground truth is read beside the loop, by the observer, for metrics and the trace.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use endotwin_controller::depth::DepthKind;
use endotwin_controller::fbg::FbgShapeSensor;
use endotwin_controller::{DepthError, DepthEstimator, DepthMap, GivenDepth, Method, Navigator};
use endotwin_hal::{CameraFrame, Stamp};
use endotwin_sim::twin::Twin;

use crate::faults::FaultyPlant;
use crate::guard::RunGuard;
use crate::metrics::{deep_region_iou, Metrics, TelemetryStats};
use crate::runner::{run_loop_supervised, Flow, LoopConfig, Plant, PlantError, StepRecord};
use crate::scenario::{DepthSource, Scenario};

impl Plant for Twin {
    fn advance_to(&mut self, t: Stamp) -> Result<(), PlantError> {
        Twin::advance_to(self, t.t_ns);
        Ok(())
    }

    /// The renderer's true ray distance of the latest frame (for the oracle depth source).
    fn given_depth(&self) -> Option<GivenDepth<'_>> {
        self.camera_truth().map(|t| GivenDepth {
            stamp: t.stamp,
            ray_m: &t.depth_m,
        })
    }
}

/// The oracle depth "estimator": the renderer's true ray distance for the frame being
/// processed, handed to it with the frame by the loop ([`Plant::given_depth`],
/// [`Navigator::step_given`]). Sim-only; named `oracle` in every output.
pub struct OracleDepth;

impl DepthEstimator for OracleDepth {
    fn name(&self) -> &str {
        "oracle"
    }
    /// Without the truth there is no estimate.
    fn estimate(&mut self, frame: &CameraFrame) -> Result<DepthMap, DepthError> {
        Err(DepthError::Missing(frame.stamp.seq))
    }
    fn estimate_given(
        &mut self,
        frame: &CameraFrame,
        given: Option<GivenDepth<'_>>,
    ) -> Result<DepthMap, DepthError> {
        match given {
            Some(t) if t.stamp == frame.stamp => Ok(DepthMap {
                width: frame.width,
                height: frame.height,
                values: t.ray_m.to_vec(),
                kind: DepthKind::MetricRay,
            }),
            _ => Err(DepthError::Missing(frame.stamp.seq)),
        }
    }
}

/// Overrides from the command line.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// `--method`.
    pub method: Option<Method>,
    /// `--insertion-mode`.
    pub insertion_mode: Option<endotwin_controller::InsertionMode>,
    /// `--energy-scale-j`: E_s of the combined MPC, in J.
    pub energy_scale_j: Option<f64>,
    /// `--control-rate-hz`: the control (and camera) rate.
    pub control_rate_hz: Option<f64>,
    /// `--seed`.
    pub seed: Option<u64>,
    /// `--depth`.
    pub depth: Option<DepthSource>,
    /// `--out`: folder for `trace.csv` and `metrics.json`.
    pub out: Option<PathBuf>,
    /// `--rrd`: write a rerun recording of the run to this file.
    pub rrd: Option<PathBuf>,
    /// Crash testing: panic when the loop reaches this simulated time, in seconds.
    pub panic_at_s: Option<f64>,
}

/// Applies the command-line overrides to a scenario.
pub fn apply_overrides(s: &mut Scenario, o: &RunOptions) {
    if let Some(m) = o.method {
        s.controller.method = m;
    }
    if let Some(m) = o.insertion_mode {
        s.controller.insertion_mode = m;
    }
    if let Some(e) = o.energy_scale_j {
        s.controller.mpc.energy_scale_j = e;
    }
    if let Some(hz) = o.control_rate_hz {
        s.twin.camera.fps = hz;
    }
    if let Some(seed) = o.seed {
        s.seed = seed;
    }
    if let Some(d) = o.depth {
        s.depth.source = d;
    }
}

/// Builds the twin and a navigator bound to it (depth source, FBG shape sensor).
pub fn build(s: &Scenario, base_dir: &Path) -> Result<(Twin, Navigator)> {
    build_with(s, base_dir, |d| d)
}

/// [`build`], with the depth estimator passed through `wrap` first (e.g. to time it).
pub fn build_with(
    s: &Scenario,
    base_dir: &Path,
    wrap: impl FnOnce(Box<dyn DepthEstimator>) -> Box<dyn DepthEstimator>,
) -> Result<(Twin, Navigator)> {
    let twin = Twin::new(&s.twin, s.seed, base_dir).context("building the twin")?;
    let depth: Box<dyn DepthEstimator> = match s.depth.source {
        DepthSource::Oracle => Box::new(OracleDepth),
        DepthSource::Shading => Box::new(
            endotwin_controller::shading_depth::ShadingDepth::new(s.depth.shading.clone())
                .context("building the shading depth estimator")?,
        ),
        DepthSource::Vden => {
            let cfg = crate::depth_eval::vden_config(s, base_dir);
            Box::new(
                endotwin_controller::vden::VdenEstimator::load(&cfg)
                    .map_err(|e| anyhow::anyhow!("depth.source = \"vden\": {e}"))?,
            )
        }
    };
    let depth = wrap(depth);
    let model = s.elastic_model();
    let sensor = FbgShapeSensor::new(
        twin.fbg_calibration().clone(),
        model.clone(),
        s.shape_sensing.clone(),
    )
    .context("building the FBG shape sensor from the fibre's calibration")?;
    let nav = Navigator::new(s.controller.clone(), s.twin.motors.clone(), depth)
        .context("building the navigator")?
        .with_shape_sensor(Box::new(sensor), model)
        .with_stopwatch(crate::runner::wall_stopwatch());
    Ok((twin, nav))
}

pub use crate::trace::{TraceRow, TRACE_HEADER};

/// One trace row (CSV, without its line end): [`trace_record`] written out.
pub fn trace_row(r: &StepRecord<'_>, truth: &endotwin_sim::truth::ScopeTruth) -> String {
    trace_record(r, truth).to_csv()
}

/// One step's [`TraceRow`]: the loop's record and the twin's truth.
pub fn trace_record(r: &StepRecord<'_>, truth: &endotwin_sim::truth::ScopeTruth) -> TraceRow {
    let tip = truth.camera.translation.vector;
    let fmax = truth.max_contact_force_n();
    let loop_params = endotwin_controller::loops::LoopParams::default();
    TraceRow {
        tip_x_m: tip[0],
        tip_y_m: tip[1],
        tip_z_m: tip[2],
        insertion_m: truth.insertion_m,
        progress_m: truth.progress_m,
        bending_j: truth.bending_energy_j,
        torsion_j: truth.torsion_energy_j,
        max_contact_n: fmax,
        max_penetration_m: truth.max_penetration_m,
        true_q1_rad: truth.q[0],
        true_q2_rad: truth.q[1],
        true_q3_m: truth.q[2],
        tissue_force_total_n: truth.tissue.as_ref().map(|t| t.total_normal_force_n),
        wall_displacement_max_m: truth.tissue.as_ref().map(|t| t.max_wall_displacement_m),
        loops: endotwin_controller::loops::find_loops(&truth.joint_points_m, &loop_params).len(),
        turning_rad: endotwin_controller::loops::turning_angle_rad(&truth.joint_points_m),
        contact_behind_tip_m: truth.strongest_contact_behind_tip_m(),
        ..crate::trace::loop_record(r)
    }
}

/// The result of a run: metrics plus where the files went.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// The metrics (also written to `metrics.json`).
    pub metrics: Metrics,
    /// The trace (CSV text), kept in memory too for tests.
    pub trace: String,
    /// The recording's figures, when `--rrd` was given.
    pub recording: Option<crate::record::RecordingStats>,
}

/// Runs a scenario in the twin. Writes `trace.csv` and `metrics.json` into `opts.out` if
/// given. The trace is written even when the run fails.
pub fn run_scenario(scenario: &Scenario, base_dir: &Path, opts: &RunOptions) -> Result<RunResult> {
    let mut s = scenario.clone();
    apply_overrides(&mut s, opts);
    if !(s.twin.camera.fps.is_finite() && s.twin.camera.fps > 0.0) {
        anyhow::bail!(
            "--control-rate-hz must be positive and finite, got {}",
            s.twin.camera.fps
        );
    }
    let (twin, mut nav) = build(&s, base_dir)?;
    let goal_m = s
        .goal
        .progress_m
        .unwrap_or_else(|| twin.phantom().goal_s_m());
    let period_ns = s.control_period_ns();
    let cfg = LoopConfig {
        period_ns,
        time_limit_ns: Stamp::ns_from_seconds(s.goal.time_limit_s),
        limits: s.twin.motors.clone(),
    };
    // Faults (none by default: then the wrapper is transparent) and the safety supervisor.
    let mut twin = FaultyPlant::new(twin, &s.faults, s.seed, cfg.time_limit_ns);
    if let Some(t) = opts.panic_at_s {
        twin.panic_at(Stamp::ns_from_seconds(t));
    }
    let mut supervisor = s.supervisor();
    // Every ending writes the outputs: rows go to trace.csv as they are made.
    let mut guard = RunGuard::new(opts.out.as_deref(), TRACE_HEADER, &s.name)?;
    let dt_s = period_ns as f64 * 1e-9;
    let mut metrics = Metrics {
        scenario: s.name.clone(),
        method: s.controller.method.name().to_string(),
        insertion_mode: s.controller.insertion_mode.as_str().to_string(),
        depth_source: nav_depth_name(&s),
        seed: s.seed,
        goal_m,
        e_mm_per_unit: 1.2,
        loops: crate::metrics::LoopMetrics::for_scope(s.twin.endoscope.active_length_m),
        reduction: s
            .controller
            .reduction
            .enabled
            .then(crate::metrics::ReductionMetrics::default),
        ..Default::default()
    };
    let mut trace = String::with_capacity(1 << 20);
    trace.push_str(TRACE_HEADER);
    trace.push('\n');
    let mut prev_tip: Option<nalgebra::Vector3<f64>> = None;
    let mut lost_s = 0.0;
    let mut max_pen: f64 = 0.0;
    let mut fallbacks = 0u64;
    let deep_fraction = s.controller.roi.deep_fraction;
    let safety = s.safety.clone();
    // The recording (if any) is flushed and finalised on every exit path (its Drop).
    let mut recorder = opts
        .rrd
        .as_deref()
        .map(|p| crate::record_twin::open(p, &s, &twin, &nav, &nav_depth_name(&s)))
        .transpose()?;
    let mut record_error: Option<anyhow::Error> = None;
    let force_window = ((safety.contact_force_window_s / dt_s).round() as usize).max(1);
    let mut recent_force: std::collections::VecDeque<f64> =
        std::collections::VecDeque::with_capacity(force_window);
    let wall = Instant::now();
    let summary = run_loop_supervised(&mut twin, &mut nav, &cfg, &mut supervisor, |twin, r| {
        let truth = twin.truth();
        if let (Some(rec), None) = (recorder.as_mut(), record_error.as_ref()) {
            let view = crate::record_twin::truth_view(
                &truth,
                twin.camera_truth(),
                r.frame.camera.as_ref(),
            );
            record_error = rec.log_step(r, Some(&view)).err();
        }
        let row = trace_row(r, &truth);
        guard.row(&row);
        trace.push_str(&row);
        trace.push('\n');
        let t = &r.step.telemetry;
        let tip = truth.camera.translation.vector;
        if let Some(p) = prev_tip {
            metrics.l_et_mm += (tip - p).norm() * 1e3;
        }
        prev_tip = Some(tip);
        if (TelemetryStats {
            e_px: &mut metrics.e_px,
            e_norm: &mut metrics.e_norm,
            fbg_energy_j: &mut metrics.fbg_energy_j,
            shape_flow_error: &mut metrics.shape_flow_error,
        })
        .push(t, dt_s)
        {
            fallbacks += 1;
        }
        if let Some(e) = t.e_norm {
            metrics.e_mm.push(e[0].hypot(e[1]) * 1.2, dt_s);
        }
        metrics.bending_energy_j.push(truth.bending_energy_j, dt_s);
        metrics.torsion_energy_j.push(truth.torsion_energy_j, dt_s);
        if let (Some(d), Some(ct)) = (&r.step.depth, twin.camera_truth()) {
            if let Some(iou) = deep_region_iou(d, &ct.depth_m, deep_fraction) {
                metrics.deep_region_iou.push(iou, dt_s);
            }
        }
        let fmax = truth.max_contact_force_n();
        metrics.contact_force_n.push(fmax, dt_s);
        if let Some(tt) = &truth.tissue {
            metrics
                .tissue
                .get_or_insert_with(Default::default)
                .push(tt, dt_s);
        }
        metrics.loops.push(
            &truth.joint_points_m,
            truth.insertion_m,
            truth.progress_m,
            dt_s,
        );
        if let Some(est) = &r.step.shape {
            metrics
                .loops
                .push_fbg(&est.points_m, &est.s_m, r.frame.motors.position[2]);
        }
        if let (Some(rm), Some(rt)) = (metrics.reduction.as_mut(), t.reduction.as_ref()) {
            rm.push(
                rt,
                r.frame.stamp.seconds(),
                r.frame.motors.position[2],
                truth.progress_m,
                truth
                    .tissue
                    .as_ref()
                    .map(|tt| tt.max_centreline_displacement_m),
            );
        }
        max_pen = max_pen.max(truth.max_penetration_m);
        metrics.progress_m = truth.progress_m;
        metrics.insertion_m = truth.insertion_m;
        metrics.encoder_insertion_m = r.frame.motors.position[2];
        // A black or saturated frame that arrived is a step without a lumen, whatever the
        // navigator's last feature says (the supervisor drops the frame, so the navigator holds
        // its previous one; with oracle depth that feature would even come from the truth).
        if t.roi_found == Some(false) || t.y.is_none() || r.supervisor.lumen_occluded() {
            lost_s += dt_s;
        } else {
            lost_s = 0.0;
        }
        let time_s = r.frame.stamp.seconds();
        if truth.progress_m >= goal_m {
            metrics.t_in_s = time_s;
            return Flow::Stop {
                success: true,
                reason: format!(
                    "goal reached: progress {:.3} m >= {:.3} m",
                    truth.progress_m, goal_m
                ),
            };
        }
        if !truth.progress_m.is_finite() || !tip.iter().all(|v| v.is_finite()) {
            return Flow::Stop {
                success: false,
                reason: "physics produced a non-finite state".into(),
            };
        }
        if recent_force.len() == force_window {
            recent_force.pop_front();
        }
        recent_force.push_back(fmax);
        let f_sustained = recent_force.iter().sum::<f64>() / recent_force.len() as f64;
        metrics.max_sustained_contact_n = metrics.max_sustained_contact_n.max(f_sustained);
        if f_sustained > safety.max_contact_force_n {
            return Flow::Stop {
                success: false,
                reason: format!("safety: contact force {f_sustained:.2} N over {:.2} s > {:.2} N (this step {fmax:.2} N)", safety.contact_force_window_s, safety.max_contact_force_n),
            };
        }
        if truth.max_penetration_m > safety.max_penetration_m {
            return Flow::Stop {
                success: false,
                reason: format!(
                    "safety: penetration {:.2} mm > {:.2} mm",
                    truth.max_penetration_m * 1e3,
                    safety.max_penetration_m * 1e3
                ),
            };
        }
        let energy = truth.bending_energy_j + truth.torsion_energy_j;
        if energy > safety.max_elastic_energy_j {
            return Flow::Stop {
                success: false,
                reason: format!(
                    "safety: elastic energy {energy:.3} J > {:.3} J",
                    safety.max_elastic_energy_j
                ),
            };
        }
        if lost_s > safety.lost_lumen_timeout_s {
            return Flow::Stop {
                success: false,
                reason: format!("stopped safely: lumen lost for {lost_s:.1} s"),
            };
        }
        Flow::Continue
    });
    let wall_s = wall.elapsed().as_secs_f64();
    let recording = match recorder.take() {
        Some(rec) => {
            let outcome = match &summary {
                Ok(sm) => format!(
                    "{}: {}",
                    if sm.success { "success" } else { "failed" },
                    sm.reason
                ),
                Err(e) => format!("error: {e}"),
            };
            let path = rec.path().to_path_buf();
            let stats = rec.finish(&outcome)?;
            if let Some(e) = record_error {
                return Err(e.context(format!("writing the recording {}", path.display())));
            }
            Some(stats)
        }
        None => None,
    };
    let summary = summary.context("the navigation loop failed")?;
    metrics.success = summary.success;
    metrics.reason = summary.reason.clone();
    if !summary.success {
        metrics.t_in_s = summary.end_ns as f64 * 1e-9;
    }
    metrics.steps = summary.steps;
    metrics.supervised_commands = summary.supervised_commands;
    metrics.mpc_fallbacks = fallbacks;
    metrics.max_penetration_mm = max_pen * 1e3;
    metrics.wall_time_s = wall_s;
    metrics.real_time_factor = if wall_s > 0.0 {
        summary.end_ns as f64 * 1e-9 / wall_s
    } else {
        0.0
    };
    guard.finish(&metrics)?;
    Ok(RunResult {
        metrics,
        trace,
        recording,
    })
}

fn nav_depth_name(s: &Scenario) -> String {
    match s.depth.source {
        DepthSource::Oracle => "oracle".into(),
        DepthSource::Vden => "vden".into(),
        DepthSource::Shading => "shading".into(),
    }
}

/// Writes `trace.csv` and `metrics.json` into `out`.
pub fn write_outputs(out: &Path, trace: &str, metrics: &Metrics) -> Result<()> {
    fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let tp = out.join("trace.csv");
    let mut f = BufWriter::new(
        fs::File::create(&tp).with_context(|| format!("creating {}", tp.display()))?,
    );
    f.write_all(trace.as_bytes())
        .and_then(|_| f.flush())
        .with_context(|| format!("writing {}", tp.display()))?;
    let mp = out.join("metrics.json");
    fs::write(&mp, serde_json::to_string_pretty(metrics)?)
        .with_context(|| format!("writing {}", mp.display()))?;
    Ok(())
}
