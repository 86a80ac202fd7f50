//! Run metrics (`metrics.json`): the paper's Table I figures and the twin's ground truth.

use serde::{Deserialize, Serialize};

/// Deep-region IoU of an estimated depth map against the truth (both through the ROI's
/// deep-set rule, before the largest-component step).
pub fn deep_region_iou(
    est: &endotwin_controller::DepthMap,
    truth_m: &[f32],
    fraction: f64,
) -> Option<f64> {
    if est.values.len() != truth_m.len() {
        return None;
    }
    let (a, b) = (
        endotwin_controller::roi::deep_set(&est.values, fraction)?,
        endotwin_controller::roi::deep_set(truth_m, fraction)?,
    );
    let inter = a.iter().zip(&b).filter(|(x, y)| **x && **y).count();
    let union = a.iter().zip(&b).filter(|(x, y)| **x || **y).count();
    (union > 0).then(|| inter as f64 / union as f64)
}

/// Running mean / standard deviation / max / time integral of one signal.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Stat {
    /// Mean over samples.
    pub mean: f64,
    /// Population standard deviation over samples.
    pub std: f64,
    /// Largest sample.
    pub max: f64,
    /// Time integral (sum of value x dt), in the signal's unit times seconds.
    pub integral: f64,
    /// Number of samples.
    pub samples: u64,
    #[serde(skip)]
    sum: f64,
    #[serde(skip)]
    sum_sq: f64,
}

impl Stat {
    /// The mean, or NaN when nothing was sampled (a statistic that is not defined).
    pub fn mean_or_nan(&self) -> f64 {
        if self.samples > 0 {
            self.mean
        } else {
            f64::NAN
        }
    }

    /// The maximum, or NaN when nothing was sampled.
    pub fn max_or_nan(&self) -> f64 {
        if self.samples > 0 {
            self.max
        } else {
            f64::NAN
        }
    }

    /// Adds one sample held for `dt_s` seconds. Non-finite samples are ignored.
    pub fn push(&mut self, v: f64, dt_s: f64) {
        if !v.is_finite() {
            return;
        }
        if self.samples == 0 || v > self.max {
            self.max = v;
        }
        self.samples += 1;
        self.sum += v;
        self.sum_sq += v * v;
        self.integral += v * dt_s;
        let n = self.samples as f64;
        self.mean = self.sum / n;
        self.std = (self.sum_sq / n - self.mean * self.mean).max(0.0).sqrt();
    }
}

/// The statistics of the controller's own telemetry that the twin's and the robot's runners
/// both keep, pushed once per control step of `dt_s` seconds.
pub struct TelemetryStats<'a> {
    /// ||e|| in pixels.
    pub e_px: &'a mut Stat,
    /// ||e|| in normalised image units.
    pub e_norm: &'a mut Stat,
    /// Elastic energy measured by the FBG shape sensor, J.
    pub fbg_energy_j: &'a mut Stat,
    /// Shape-flow prediction error.
    pub shape_flow_error: &'a mut Stat,
}

impl TelemetryStats<'_> {
    /// Pushes what `t` carries; returns whether the step fell back to a simpler law.
    pub fn push(&mut self, t: &endotwin_controller::Telemetry, dt_s: f64) -> bool {
        if let Some(e) = t.e_px {
            self.e_px.push(e[0].hypot(e[1]), dt_s);
        }
        if let Some(e) = t.e_norm {
            self.e_norm.push(e[0].hypot(e[1]), dt_s);
        }
        if let Some(e) = t.energy_fbg_j {
            self.fbg_energy_j.push(e, dt_s);
        }
        if let Some(f) = t.shape_flow_error {
            self.shape_flow_error.push(f, dt_s);
        }
        t.fallback.is_some()
    }
}

/// Everything `endotwin run` reports.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Metrics {
    /// Scenario name.
    pub scenario: String,
    /// The controller (`endotwin_controller::ControlMethod::as_str`).
    pub method: String,
    /// Who decided the insertion speed (`optimised`: the MPC; `shared-policy`).
    pub insertion_mode: String,
    /// Depth source (`oracle` when the renderer's truth was used).
    pub depth_source: String,
    /// Seed.
    pub seed: u64,
    /// Whether the goal was reached within the time limit without breaking a safety limit.
    pub success: bool,
    /// Why the run ended.
    pub reason: String,
    /// Insertion time T_in: simulated time until the goal (or the end), in s.
    pub t_in_s: f64,
    /// Endpoint trajectory length L_et: path length of the tip, in mm.
    pub l_et_mm: f64,
    /// Image error norm ||e|| in pixels.
    pub e_px: Stat,
    /// Image error norm in normalised image units (e / (width / 2)).
    pub e_norm: Stat,
    /// Image error norm in millimetres on the image sensor: e_mm = |e_norm| x `e_mm_per_unit`.
    /// The paper reports ||e|| in mm without saying on which plane; we state ours.
    pub e_mm: Stat,
    /// The conversion used for `e_mm`: the sensor's half-width in mm (1.2 mm, a 1/6-inch
    /// endoscope CMOS sensor 2.4 mm wide), i.e. millimetres per normalised image unit.
    pub e_mm_per_unit: f64,
    /// True bending energy E_b (J).
    pub bending_energy_j: Stat,
    /// True torsion energy E_t (J).
    pub torsion_energy_j: Stat,
    /// Total elastic energy as the controller's FBG reconstruction measured it (J).
    pub fbg_energy_j: Stat,
    /// Shape-flow prediction error norm (controller telemetry), when available.
    pub shape_flow_error: Stat,
    /// Deep-region IoU between the depth estimate and the truth per frame (1 for the oracle).
    pub deep_region_iou: Stat,
    /// Largest wall contact force per step (N), from ground truth: the phantom's wall only,
    /// not the guide tube behind the entry (the robot's hardware).
    pub contact_force_n: Stat,
    /// Largest contact force averaged over the safety window (`safety.contact_force_window_s`),
    /// the value the safety limit applies to, in N.
    pub max_sustained_contact_n: f64,
    /// Largest penetration into the wall over the run, in mm.
    pub max_penetration_mm: f64,
    /// Final progress along the centreline, in m.
    pub progress_m: f64,
    /// Goal progress, in m.
    pub goal_m: f64,
    /// Final true insertion, in m.
    pub insertion_m: f64,
    /// Final encoder insertion q3, in m (differs from the truth when the wheels slip).
    pub encoder_insertion_m: f64,
    /// Control steps.
    pub steps: u64,
    /// Commands the supervisor had to change (limits or NaN); 0 in a healthy run.
    pub supervised_commands: u64,
    /// Steps where the MPC fell back to the velocity law.
    pub mpc_fallbacks: u64,
    /// Wall-clock time of the run, in s (not deterministic; excluded from the trace).
    pub wall_time_s: f64,
    /// Simulated seconds per wall-clock second.
    pub real_time_factor: f64,
    /// The colon's deformation and the tissue forces (compliant phantoms only).
    pub tissue: Option<TissueMetrics>,
    /// Loops of the true shaft shape and the insertion efficiency.
    pub loops: LoopMetrics,
    /// The loop-reduction supervisor's withdrawals (only with `controller.reduction.enabled`).
    pub reduction: Option<ReductionMetrics>,
}

/// The loop-reduction supervisor over a run ([`endotwin_controller::reduction`]).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ReductionMetrics {
    /// Withdrawals started.
    pub count: u32,
    /// Shaft withdrawn by completed withdrawals (encoder), m.
    pub withdrawn_m: f64,
    /// Each withdrawal, in order.
    pub events: Vec<ReductionEvent>,
}

/// One withdrawal of the loop reduction, with the truth around it.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ReductionEvent {
    /// When it started, s.
    pub start_s: f64,
    /// Encoder insertion q3 when it started, m.
    pub start_q3_m: f64,
    /// The tip's progress along the colon when it started (truth), m.
    pub start_progress_m: f64,
    /// When the supervisor handed q3 back, s (`None`: the run ended during the withdrawal).
    pub end_s: Option<f64>,
    /// Encoder insertion at hand-back, m.
    pub end_q3_m: Option<f64>,
    /// The tip's progress at hand-back (truth), m: above `start_progress_m` when the tip
    /// advanced while the shaft came back (the paradoxical advance of loop reduction).
    pub end_progress_m: Option<f64>,
    /// The colon's largest centreline displacement from rest at the start (truth), mm.
    pub start_colon_displacement_mm: Option<f64>,
    /// The same at hand-back, mm.
    pub end_colon_displacement_mm: Option<f64>,
}

impl ReductionMetrics {
    /// Adds one step's supervisor telemetry at time `t_s`, with the truth's progress and colon
    /// displacement (m).
    pub fn push(
        &mut self,
        r: &endotwin_controller::ReductionTelemetry,
        t_s: f64,
        q3_m: f64,
        progress_m: f64,
        colon_displacement_m: Option<f64>,
    ) {
        let withdrawing = matches!(
            r.phase,
            endotwin_controller::ReductionPhase::Withdrawing { .. }
        );
        if r.triggered {
            self.events.push(ReductionEvent {
                start_s: t_s,
                start_q3_m: q3_m,
                start_progress_m: progress_m,
                start_colon_displacement_mm: colon_displacement_m.map(|d| d * 1e3),
                ..Default::default()
            });
        } else if !withdrawing {
            if let Some(e) = self.events.last_mut().filter(|e| e.end_s.is_none()) {
                e.end_s = Some(t_s);
                e.end_q3_m = Some(q3_m);
                e.end_progress_m = Some(progress_m);
                e.end_colon_displacement_mm = colon_displacement_m.map(|d| d * 1e3);
            }
        }
        self.count = r.count;
        self.withdrawn_m = r.withdrawn_m;
    }
}

/// The colon's deformation over a run (`tissue.model = "compliant"`).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct TissueMetrics {
    /// Largest wall displacement (centreline displacement plus local yield), mm.
    pub max_wall_displacement_mm: f64,
    /// Largest local yield (indentation) of the wall, mm.
    pub max_wall_indentation_mm: f64,
    /// Largest displacement of the colon's centreline from rest, mm.
    pub max_centreline_displacement_mm: f64,
    /// Largest tether force on one node, N.
    pub max_tether_force_n: f64,
    /// Summed normal force of the scope on the tissue per step, N (per-patch forces are
    /// `contact_force_n`).
    pub total_tissue_force_n: Stat,
}

impl TissueMetrics {
    /// Adds one control step's state.
    pub fn push(&mut self, t: &endotwin_sim::tissue::TissueTruth, dt_s: f64) {
        self.max_wall_displacement_mm = self
            .max_wall_displacement_mm
            .max(t.max_wall_displacement_m * 1e3);
        self.max_wall_indentation_mm = self
            .max_wall_indentation_mm
            .max(t.max_wall_indentation_m * 1e3);
        self.max_centreline_displacement_mm = self
            .max_centreline_displacement_mm
            .max(t.max_centreline_displacement_m * 1e3);
        self.max_tether_force_n = self.max_tether_force_n.max(t.max_tether_force_n);
        self.total_tissue_force_n.push(t.total_normal_force_n, dt_s);
    }
}

/// Loops of the shaft (true shape, [`endotwin_controller::loops`]) and insertion efficiency.
// Read back by `experiment::gather` (a trial's `result.toml`): the skipped running state
// comes from `Default`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct LoopMetrics {
    /// Most loops seen at once on the true shape.
    pub max_loop_count: usize,
    /// Largest loop size (largest distance between two of its points), mm.
    pub max_loop_size_mm: f64,
    /// Seconds with at least one loop on the true shape.
    pub looped_s: f64,
    /// Lowest insertion efficiency over a 50 mm window of insertion (tip advance along the
    /// centreline per unit of shaft insertion); `None` if the shaft never advanced 50 mm.
    pub min_insertion_efficiency: Option<f64>,
    /// Longest shaft insertion over which the efficiency stayed below 0.3, mm.
    pub max_low_efficiency_insertion_mm: f64,
    /// First time the efficiency fell below 0.3 (the tip stalled), s.
    pub stall_true_s: Option<f64>,
    /// The robot's view: the lowest follow-the-leader efficiency of the FBG shape against the
    /// wheels' encoder ([`endotwin_controller::loops::FollowTheLeader`], 50 mm window).
    pub min_ftl_efficiency_fbg: Option<f64>,
    /// Longest insertion (encoder) over which the FBG follow-the-leader efficiency stayed
    /// below 0.3, mm.
    pub max_low_ftl_efficiency_fbg_insertion_mm: f64,
    /// First time the FBG follow-the-leader efficiency fell below 0.3 (the robot's detection
    /// of a stall), s. Lags `stall_true_s` while the tip carries a mobile colon ahead of a
    /// shaft that still slides along its own path (docs/tissue.md).
    pub stall_fbg_s: Option<f64>,
    #[serde(skip)]
    eff: endotwin_controller::loops::InsertionEfficiency,
    #[serde(skip)]
    low_since_m: Option<f64>,
    #[serde(skip)]
    elapsed_s: f64,
    #[serde(skip)]
    ftl: endotwin_controller::loops::FollowTheLeader,
    #[serde(skip)]
    ftl_low_since_m: Option<f64>,
}

impl Default for LoopMetrics {
    fn default() -> Self {
        Self {
            max_loop_count: 0,
            max_loop_size_mm: 0.0,
            looped_s: 0.0,
            min_insertion_efficiency: None,
            max_low_efficiency_insertion_mm: 0.0,
            stall_true_s: None,
            min_ftl_efficiency_fbg: None,
            max_low_ftl_efficiency_fbg_insertion_mm: 0.0,
            stall_fbg_s: None,
            eff: endotwin_controller::loops::InsertionEfficiency::new(LOOP_EFFICIENCY_WINDOW_M),
            low_since_m: None,
            elapsed_s: 0.0,
            ftl: endotwin_controller::loops::FollowTheLeader::new(
                LOOP_EFFICIENCY_WINDOW_M,
                FTL_STEP_M,
                0.0,
            ),
            ftl_low_since_m: None,
        }
    }
}

/// Window of insertion of the efficiency, m (issue 17: 50 mm).
pub const LOOP_EFFICIENCY_WINDOW_M: f64 = 0.05;

/// Efficiency below which the shaft counts as looping rather than advancing the tip.
pub const LOW_EFFICIENCY: f64 = 0.3;

/// Arc-length step at which the follow-the-leader detector compares shapes, m.
pub const FTL_STEP_M: f64 = 0.01;

impl LoopMetrics {
    /// Loop metrics for a scope whose distal `active_length_m` is steered (left out of the
    /// follow-the-leader comparison: the controller moves it on purpose).
    pub fn for_scope(active_length_m: f64) -> Self {
        Self {
            ftl: endotwin_controller::loops::FollowTheLeader::new(
                LOOP_EFFICIENCY_WINDOW_M,
                FTL_STEP_M,
                active_length_m,
            ),
            ..Default::default()
        }
    }

    /// Adds one control step: the true shaft shape (joint points, proximal first), the shaft's
    /// insertion and the tip's progress along the centreline; returns (loops now, efficiency).
    pub fn push(
        &mut self,
        shape: &[[f64; 3]],
        insertion_m: f64,
        progress_m: f64,
        dt_s: f64,
    ) -> (Vec<endotwin_controller::loops::ShaftLoop>, Option<f64>) {
        let loops = endotwin_controller::loops::find_loops(
            shape,
            &endotwin_controller::loops::LoopParams::default(),
        );
        self.max_loop_count = self.max_loop_count.max(loops.len());
        for l in &loops {
            self.max_loop_size_mm = self.max_loop_size_mm.max(l.size_m * 1e3);
        }
        if !loops.is_empty() {
            self.looped_s += dt_s;
        }
        self.elapsed_s += dt_s;
        let e = self.eff.push(insertion_m, progress_m);
        if let Some(v) = e {
            self.min_insertion_efficiency =
                Some(self.min_insertion_efficiency.map_or(v, |m: f64| m.min(v)));
            low_stretch(
                v,
                insertion_m,
                self.elapsed_s,
                &mut self.low_since_m,
                &mut self.stall_true_s,
                &mut self.max_low_efficiency_insertion_mm,
            );
        }
        (loops, e)
    }

    /// Adds the step's FBG-reconstructed shape (node positions and arc lengths from the
    /// proximal end) and the wheels' encoder insertion, after [`LoopMetrics::push`] of the same
    /// step; returns the follow-the-leader efficiency once a window has been inserted.
    pub fn push_fbg(
        &mut self,
        points_m: &[[f64; 3]],
        s_m: &[f64],
        encoder_insertion_m: f64,
    ) -> Option<f64> {
        self.ftl.push(points_m, s_m, encoder_insertion_m);
        let v = self.ftl.efficiency()?;
        self.min_ftl_efficiency_fbg = Some(self.min_ftl_efficiency_fbg.map_or(v, |m| m.min(v)));
        low_stretch(
            v,
            encoder_insertion_m,
            self.elapsed_s,
            &mut self.ftl_low_since_m,
            &mut self.stall_fbg_s,
            &mut self.max_low_ftl_efficiency_fbg_insertion_mm,
        );
        Some(v)
    }
}

/// One efficiency reading `v` at `insertion_m` and time `t_s`: while it is below
/// [`LOW_EFFICIENCY`] the low stretch grows (it started a window before its first low reading,
/// kept in `since_m`), `first_s` keeps the time of the first low reading and `longest_mm` the
/// longest stretch, in mm; a reading at or above it ends the stretch.
fn low_stretch(
    v: f64,
    insertion_m: f64,
    t_s: f64,
    since_m: &mut Option<f64>,
    first_s: &mut Option<f64>,
    longest_mm: &mut f64,
) {
    if v < LOW_EFFICIENCY {
        first_s.get_or_insert(t_s);
        let start = *since_m.get_or_insert(insertion_m - LOOP_EFFICIENCY_WINDOW_M);
        *longest_mm = longest_mm.max((insertion_m - start) * 1e3);
    } else {
        *since_m = None;
    }
}
