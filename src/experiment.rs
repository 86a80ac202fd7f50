//! `endotwin experiment`: a navigation benchmark over controllers, randomised anatomies and
//! the paper's three tasks (Table I, section IV.B).
//!
//! **Cases.** The paper's tasks 1-3 (`scenarios/task<N>.toml`) stay as fixed cases; `anatomies`
//! adds that many randomised colons ([`endotwin_sim::anatomy`], drawn from the experiment seed),
//! each run with Task 3's scope and settings. **Controllers** are named in every output (see
//! [`parse_controller`]). Each case runs `trials` seeded trials, and each trial randomises the
//! scenario from named streams of one generator seeded by the experiment seed, the case and
//! the trial index (never by the controller, so trial k of every controller sees the same draws
//! and the comparison is paired):
//!
//! * `start_pose`: initial insertion (default +- 10 mm) and roll of the scope about its axis in
//!   the wheels (+- 15 degrees; the controller learns its image Jacobian online, so the roll
//!   changes what it must learn);
//! * `wall_friction`: endoscope-wall Coulomb friction, uniform in [0.05, 0.2] (lubricated
//!   mucosa / silicone);
//! * `lighting`: tip light intensity x [0.8, 1.25] and specular weight x [0.7, 1.3];
//! * `tendon_slack`: tendon backlash, uniform in [0.1, 0.6] mm of tendon travel;
//! * `seed`: the run's own scenario seed (camera and FBG noise streams).
//!
//! Trials run in parallel on `jobs` worker threads; each worker builds its own twin and
//! navigator (neither is `Send`) inside [`crate::twin_run::run_scenario`]. A trial is a pure
//! function of its [`TrialSpec`] ([`run_trial`]) and the outputs a function of the list of
//! results ([`gather`], [`write_outputs`]), so that results, table and plots are byte-identical
//! for equal seeds whatever `jobs` is; wall times go to `timing.json` only. Outputs: `table.md`,
//! `results.csv` (one row per trial), `results.json`, `stats.csv` (the paired comparisons),
//! `boxplots.png`, `difficulty.png`, `fig7.png` (see [`crate::plots`]), `timing.json` and, per
//! trial, `trials/<case>-<controller>-<k>/metrics.json`.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use endotwin_controller::supervisor::Mode;
use endotwin_controller::{ControlMethod, InsertionMode, Method};
use endotwin_sim::anatomy::{Anatomy, AnatomyShape};
use endotwin_sim::config::WallModel;
use endotwin_sim::rng::SimRng;
use serde::{Deserialize, Serialize};

use crate::metrics::Metrics;
use crate::scenario::{DepthSource, Scenario};
pub use crate::series::Series;
use crate::stats::{self, PairedComparison};
use crate::twin_run::{self, RunOptions};

/// A navigation controller of the benchmark: a name (in every output) and the navigator law
/// it runs (the controller crate's [`ControlMethod`]; this is the one place that maps names to
/// controllers). `<method>+reduce` (e.g. `planning+reduce`, `visual-mpc+reduce`) is the same law
/// with the loop-reduction supervisor on ([`endotwin_controller::reduction`], beyond the paper;
/// its parameters are the scenario's `controller.reduction`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Controller {
    /// The name used on the command line and in outputs ([`ControlMethod::as_str`], with
    /// `+reduce` for the loop-reduction variants).
    pub name: &'static str,
    /// The navigator law.
    #[serde(skip)]
    pub method: ControlMethod,
    /// Whether the loop-reduction supervisor runs (`controller.reduction.enabled`).
    #[serde(skip)]
    pub reduce: bool,
}

impl Controller {
    /// The paper's combined MPC with energy-motivated shape planning.
    pub const PLANNING: Controller = Controller::of(ControlMethod::Planning);
    /// The paper's "without planning": the visual MPC of eq. visOpti.
    pub const VISUAL_MPC: Controller = Controller::of(ControlMethod::VisualMpc);
    /// The paper's adaptive velocity law qdot = -mu_c J^+ e (section II.C).
    pub const VELOCITY_LAW: Controller = Controller::of(ControlMethod::VelocityLaw);
    /// Classical lumen centring toward the darkest region (no depth network, no adaptation).
    pub const CENTROID: Controller = Controller::of(ControlMethod::Centroid);
    /// Insertion only, tip held straight: the floor of the benchmark.
    pub const BLIND: Controller = Controller::of(ControlMethod::Blind);
    /// The default comparison of the experiment (the paper's two methods and its baseline law).
    pub const DEFAULT: [Controller; 3] = [
        Controller::PLANNING,
        Controller::VISUAL_MPC,
        Controller::VELOCITY_LAW,
    ];
    /// Every controller this build has, in benchmark order (floor first).
    pub const ALL: [Controller; 5] = [
        Controller::BLIND,
        Controller::CENTROID,
        Controller::VELOCITY_LAW,
        Controller::VISUAL_MPC,
        Controller::PLANNING,
    ];

    /// The paper's combined MPC with the loop-reduction supervisor (beyond the paper).
    pub const PLANNING_REDUCE: Controller = Controller::reducing(ControlMethod::Planning);
    /// The visual MPC with the loop-reduction supervisor (beyond the paper).
    pub const VISUAL_MPC_REDUCE: Controller = Controller::reducing(ControlMethod::VisualMpc);

    /// The controller that runs `method` (loop reduction off: the paper's method as published).
    pub const fn of(method: ControlMethod) -> Controller {
        Controller {
            name: method.as_str(),
            method,
            reduce: false,
        }
    }

    /// `method` with the loop-reduction supervisor on, named `<method>+reduce`.
    pub const fn reducing(method: ControlMethod) -> Controller {
        Controller {
            name: match method {
                ControlMethod::Blind => "blind+reduce",
                ControlMethod::Centroid => "centroid+reduce",
                ControlMethod::VelocityLaw => "velocity-law+reduce",
                ControlMethod::VisualMpc => "visual-mpc+reduce",
                ControlMethod::Planning => "planning+reduce",
            },
            method,
            reduce: true,
        }
    }

    /// Sets the scenario's navigator to this controller: its law, and the loop reduction on
    /// or off (its other parameters stay the scenario's).
    pub fn apply(&self, s: &mut Scenario) {
        s.controller.method = self.method;
        s.controller.reduction.enabled = self.reduce;
    }

    /// The paper's Table I row this controller reproduces (`planning` / `no-planning`; none
    /// for the `+reduce` variants, which the paper does not have).
    pub fn paper_row(&self) -> Option<&'static str> {
        if self.reduce {
            return None;
        }
        match self.method {
            ControlMethod::Planning => Some("planning"),
            ControlMethod::VisualMpc => Some("no-planning"),
            _ => None,
        }
    }
}

/// Parses one controller name (`no-planning` is an alias of `visual-mpc`; a `+reduce` suffix
/// turns the loop reduction on).
pub fn parse_controller(name: &str) -> Result<Controller> {
    let name = name.trim();
    let (law, reduce) = match name.strip_suffix("+reduce") {
        Some(law) => (law.trim(), true),
        None => (name, false),
    };
    law.parse::<ControlMethod>()
        .map(|m| {
            if reduce {
                Controller::reducing(m)
            } else {
                Controller::of(m)
            }
        })
        .map_err(|e| anyhow::anyhow!("--controllers: {e} (each may end in `+reduce`)"))
}

/// Parses a comma-separated controller list (duplicates removed, order kept).
pub fn parse_controllers(list: &str) -> Result<Vec<Controller>> {
    let mut out: Vec<Controller> = Vec::new();
    for name in list.split(',').filter(|s| !s.trim().is_empty()) {
        let c = parse_controller(name)?;
        if !out.contains(&c) {
            out.push(c);
        }
    }
    if out.is_empty() {
        bail!("--controllers: no controller named");
    }
    Ok(out)
}

/// One case of the benchmark: a paper task or a generated anatomy.
#[derive(Debug, Clone, PartialEq)]
pub enum Case {
    /// The paper's task N (fixed phantom).
    Task(u32),
    /// Generated anatomy (boxed: the generator config is large).
    Anatomy(Box<Anatomy>),
    /// A scenario file, named by its stem.
    File {
        /// The case's name: the file's stem.
        label: String,
        /// The scenario file.
        path: PathBuf,
    },
}

impl Case {
    /// `task1`, `anatomy07`, or a scenario file's stem (`ct-colon`).
    pub fn label(&self) -> String {
        match self {
            Case::Task(t) => format!("task{t}"),
            Case::Anatomy(a) => format!("anatomy{:02}", a.index),
            Case::File { label, .. } => label.clone(),
        }
    }
}

/// What to run.
#[derive(Debug, Clone)]
pub struct ExperimentOptions {
    /// Task numbers (1, 2, 3): `scenarios/task<N>.toml` in `scenario_dir`, run in this order
    /// (outputs are sorted by task).
    pub tasks: Vec<u32>,
    /// Randomised anatomies (each a case run with `scenarios/task3.toml`'s settings).
    pub anatomies: usize,
    /// Scenario files run as cases of their own (after the tasks, before the anatomies), each
    /// named by its file stem (`ct-colon.toml` -> `ct-colon`), its relative paths resolved
    /// against its own folder. They get Table I's cells and the benchmark's statistics, with
    /// no paper figures beside them.
    pub scenario_files: Vec<PathBuf>,
    /// Trials per case and controller.
    pub trials: usize,
    /// Parallel worker threads.
    pub jobs: usize,
    /// Controllers to compare.
    pub controllers: Vec<Controller>,
    /// Depth source override (default: each scenario's `depth.source`).
    pub depth: Option<DepthSource>,
    /// Experiment seed (root of every trial's streams and of the anatomies).
    pub seed: u64,
    /// Folder with `task1.toml` .. `task3.toml`.
    pub scenario_dir: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// Shortened goal for quick checks and tests: the goal becomes the initial insertion plus
    /// this advance (m) instead of the phantom's goal. Marked in every output.
    pub goal_advance_m: Option<f64>,
    /// Time limit override, in simulated seconds.
    pub time_limit_s: Option<f64>,
    /// E_s override (J): the energy change per step that costs as much as 1 mm of image error
    /// in the combined MPC (`controller.mpc.energy_scale_j`; the energy-weight sweep).
    pub energy_scale_j: Option<f64>,
    /// Who decides the insertion speed, overriding each scenario's `controller.insertion_mode`.
    pub insertion_mode: Option<InsertionMode>,
    /// Wall model of the anatomy cases, overriding `task3.toml`'s `tissue.model`. Whenever an
    /// anatomy runs on the compliant colon, its segments and their tethers come from the
    /// anatomy ([`Anatomy::tissue_segments`]), never from the scenario file's arc lengths.
    pub anatomy_tissue: Option<WallModel>,
    /// Show progress bars (stderr).
    pub progress: bool,
}

impl Default for ExperimentOptions {
    fn default() -> Self {
        Self {
            tasks: vec![1, 2, 3],
            anatomies: 0,
            scenario_files: Vec::new(),
            trials: 8,
            jobs: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1),
            controllers: Controller::DEFAULT.to_vec(),
            depth: None,
            seed: 1,
            scenario_dir: PathBuf::from("scenarios"),
            out: PathBuf::from("out/experiment"),
            goal_advance_m: None,
            time_limit_s: None,
            energy_scale_j: None,
            insertion_mode: None,
            anatomy_tissue: None,
            progress: true,
        }
    }
}

/// The randomised values of one trial (shared by every controller).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Randomisation {
    /// The run's scenario seed.
    pub seed: u64,
    /// Initial insertion, m.
    pub initial_insertion_m: f64,
    /// Initial roll of the scope about its axis, rad.
    pub initial_roll_rad: f64,
    /// Endoscope-wall friction coefficient.
    pub wall_friction: f64,
    /// Light intensity scale.
    pub light_intensity: f64,
    /// Specular weight.
    pub light_specular: f64,
    /// Tendon slack, m.
    pub tendon_slack_m: f64,
}

/// Draws trial `trial` of the case labelled `case` (`task3`, `anatomy02`) and applies it to
/// `s` (the case's scenario).
pub fn randomise(
    s: &mut Scenario,
    experiment_seed: u64,
    case: &str,
    trial: usize,
) -> Randomisation {
    let root = SimRng::new(experiment_seed).fork(&format!("experiment/{case}/trial{trial}"));
    let mut pose = root.fork("start_pose");
    let mut fric = root.fork("wall_friction");
    let mut light = root.fork("lighting");
    let mut slack = root.fork("tendon_slack");
    let r = Randomisation {
        seed: root.fork("seed").next_u64() >> 1,
        initial_insertion_m: (s.twin.endoscope.initial_insertion_m + pose.range(-0.01, 0.01))
            .max(0.0),
        initial_roll_rad: s.twin.endoscope.initial_roll_rad
            + pose.range(-15f64.to_radians(), 15f64.to_radians()),
        wall_friction: fric.range(0.05, 0.2),
        light_intensity: s.twin.lights.intensity * light.range(0.8, 1.25),
        light_specular: s.twin.lights.specular * light.range(0.7, 1.3),
        tendon_slack_m: slack.range(0.0001, 0.0006),
    };
    s.seed = r.seed;
    s.twin.endoscope.initial_insertion_m = r.initial_insertion_m;
    s.twin.endoscope.initial_roll_rad = r.initial_roll_rad;
    s.twin.physics.wall_friction = r.wall_friction;
    s.twin.lights.intensity = r.light_intensity;
    s.twin.lights.specular = r.light_specular;
    s.twin.tendons.slack_m = r.tendon_slack_m;
    r
}

/// One trial to run.
#[derive(Debug, Clone)]
pub struct TrialSpec {
    /// Case label (`task1`, `anatomy03`).
    pub case: String,
    /// Task number for the paper's tasks.
    pub task: Option<u32>,
    /// The anatomy's measured shape for generated cases.
    pub anatomy: Option<AnatomyShape>,
    /// Controller.
    pub controller: Controller,
    /// Trial index (0-based).
    pub trial: usize,
    /// Whether the goal is the phantom's own (the caecum), not a shortened one.
    pub full_goal: bool,
    /// The randomised values.
    pub randomisation: Randomisation,
    /// The scenario to run (randomised, controller set).
    pub scenario: Scenario,
}

impl TrialSpec {
    /// `task3-planning-2`.
    pub fn label(&self) -> String {
        format!("{}-{}-{}", self.case, self.controller.name, self.trial)
    }
}

/// The clinical metrics of one trial (computed from its trace and metrics; the loop fields
/// come from `metrics.json` when the compliant colon reports them).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Clinical {
    /// The run reached its goal within the time limit without breaking a safety limit.
    pub reached_goal: bool,
    /// Caecal intubation: the goal reached was the caecum (the phantom's own goal,
    /// [`endotwin_sim::phantom::GOAL_MARGIN_M`] before the caecal pole); `None` with a
    /// shortened goal.
    pub caecal_intubation: Option<bool>,
    /// Time to the goal, s (NaN when not reached).
    pub time_to_goal_s: f64,
    /// Insertion efficiency: advance of the tip along the centreline over the shaft's true
    /// insertion through the entry, over the run (1 = every millimetre pushed moves the tip
    /// forward; loops and wall buckling lower it). NaN with under 1 mm of insertion.
    pub insertion_efficiency: f64,
    /// Most loops at once on the true shaft shape (`Metrics::loops`; `None` without steps).
    pub loop_count: Option<f64>,
    /// Largest loop on the true shaft shape, m (`None` without steps).
    pub max_loop_size_m: Option<f64>,
    /// Peak wall contact force over the control steps, N.
    pub peak_force_n: f64,
    /// Time the wall force exceeded 5 N, s.
    pub time_above_5n_s: f64,
    /// Time the wall force exceeded 10 N, s.
    pub time_above_10n_s: f64,
    /// Mean true elastic energy (bending + torsion), J.
    pub elastic_energy_mean_j: f64,
    /// Largest true elastic energy, J.
    pub elastic_energy_max_j: f64,
    /// Tip path length L_et, mm.
    pub l_et_mm: f64,
    /// Mean image error ||e||, mm on the sensor (NaN without a feature).
    pub image_error_mm: f64,
    /// Time without a lumen detection, s.
    pub lumen_lost_s: f64,
    /// Retractions: episodes of a negative insertion command or of the supervisor's retract
    /// mode.
    pub retractions: u32,
    /// Supervisor stops: episodes of the hold or halted mode.
    pub supervisor_stops: u32,
}

impl Clinical {
    /// From a run's metrics and trace (CSV with [`twin_run::TRACE_HEADER`]).
    pub fn from_run(m: &Metrics, trace: &str, full_goal: bool) -> Result<Clinical> {
        let (header, lines) = crate::trace::TraceHeader::split(trace)?;
        let col = |name: &str| header.col(name);
        let (ct, cf, cb, ctr, croi, ccmd, cmode, cins, cprog) = (
            col("t_ns")?,
            col("max_contact_n")?,
            col("bending_j")?,
            col("torsion_j")?,
            col("roi_found")?,
            col("cmd3_m_s")?,
            col("supervisor_mode")?,
            col("insertion_m")?,
            col("progress_m")?,
        );
        let num = |f: &[&str], i: usize| {
            f.get(i)
                .and_then(|v| v.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        let mut c = Clinical {
            reached_goal: m.success,
            caecal_intubation: full_goal.then_some(m.success),
            ..Default::default()
        };
        c.time_to_goal_s = if m.success { m.t_in_s } else { f64::NAN };
        c.l_et_mm = m.l_et_mm;
        c.image_error_mm = m.e_mm.mean_or_nan();
        c.peak_force_n = if m.contact_force_n.samples > 0 {
            m.contact_force_n.max
        } else {
            0.0
        };
        let (mut t_prev, mut e_sum, mut e_n) = (0.0f64, 0.0, 0u64);
        let (mut retracting, mut stopped) = (false, false);
        let mut first: Option<(f64, f64)> = None;
        let mut last = (f64::NAN, f64::NAN);
        for line in lines {
            let f: Vec<&str> = line.split(',').collect();
            let t = num(&f, ct) * 1e-9;
            let dt = if t.is_finite() {
                (t - t_prev).max(0.0)
            } else {
                0.0
            };
            t_prev = if t.is_finite() { t } else { t_prev };
            let force = num(&f, cf);
            if force > 5.0 {
                c.time_above_5n_s += dt;
            }
            if force > 10.0 {
                c.time_above_10n_s += dt;
            }
            let e = num(&f, cb) + num(&f, ctr);
            if e.is_finite() {
                e_sum += e;
                e_n += 1;
                c.elastic_energy_max_j = c.elastic_energy_max_j.max(e);
            }
            if f.get(croi).map(|v| *v != "1").unwrap_or(true) {
                c.lumen_lost_s += dt;
            }
            let mode = f.get(cmode).copied().and_then(Mode::from_name);
            let now_retracting = num(&f, ccmd) < -1e-6 || mode == Some(Mode::Retract);
            if now_retracting && !retracting {
                c.retractions += 1;
            }
            retracting = now_retracting;
            let now_stopped = matches!(mode, Some(Mode::Hold | Mode::Halted));
            if now_stopped && !stopped {
                c.supervisor_stops += 1;
            }
            stopped = now_stopped;
            let (ins, prog) = (num(&f, cins), num(&f, cprog));
            if ins.is_finite() && prog.is_finite() {
                first.get_or_insert((ins, prog));
                last = (ins, prog);
            }
        }
        c.elastic_energy_mean_j = if e_n > 0 {
            e_sum / e_n as f64
        } else {
            f64::NAN
        };
        c.insertion_efficiency = match first {
            Some((i0, p0)) if last.0 - i0 > 1e-3 => (last.1 - p0) / (last.0 - i0),
            _ => f64::NAN,
        };
        // Loops of the true shaft shape (`Metrics::loops`, endotwin_controller::loops), for
        // runs that stepped at all.
        if m.steps > 0 {
            c.loop_count = Some(m.loops.max_loop_count as f64);
            c.max_loop_size_m = Some(m.loops.max_loop_size_mm * 1e-3);
        }
        Ok(c)
    }
}

/// A metric of the benchmark's statistics: name, unit, whether higher is better, accessor.
pub type MetricDef = (&'static str, &'static str, bool, fn(&TrialResult) -> f64);

/// The metrics compared between controllers, in the order of the outputs.
pub const METRICS: [MetricDef; 14] = [
    ("success", "0/1", true, |r| r.success() as u8 as f64),
    ("t_in_s", "s", false, |r| {
        if r.error.is_none() {
            r.metrics.t_in_s
        } else {
            f64::NAN
        }
    }),
    ("insertion_efficiency", "", true, |r| {
        r.clinical.insertion_efficiency
    }),
    ("loop_count", "", false, |r| {
        r.clinical.loop_count.unwrap_or(f64::NAN)
    }),
    ("max_loop_size_m", "m", false, |r| {
        r.clinical.max_loop_size_m.unwrap_or(f64::NAN)
    }),
    ("peak_force_n", "N", false, |r| r.clinical.peak_force_n),
    ("time_above_5n_s", "s", false, |r| {
        r.clinical.time_above_5n_s
    }),
    ("time_above_10n_s", "s", false, |r| {
        r.clinical.time_above_10n_s
    }),
    ("elastic_energy_mean_j", "J", false, |r| {
        r.clinical.elastic_energy_mean_j
    }),
    ("l_et_mm", "mm", false, |r| r.clinical.l_et_mm),
    ("image_error_mm", "mm", false, |r| r.clinical.image_error_mm),
    ("lumen_lost_s", "s", false, |r| r.clinical.lumen_lost_s),
    ("retractions", "", false, |r| r.clinical.retractions as f64),
    ("supervisor_stops", "", false, |r| {
        r.clinical.supervisor_stops as f64
    }),
];

/// The outcome of one trial.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrialResult {
    /// Case label.
    pub case: String,
    /// Task number for the paper's tasks.
    pub task: Option<u32>,
    /// The anatomy's measured shape for generated cases.
    pub anatomy: Option<AnatomyShape>,
    /// Controller name.
    pub controller: String,
    /// Who decided the insertion speed (`controller.insertion_mode`: `optimised`, `shared-policy`).
    pub insertion: String,
    /// The wall model the trial ran on (`tissue.model`: `rigid`, `compliant`).
    #[serde(default)]
    pub tissue_model: String,
    /// E_s of the combined MPC in this trial, J (`controller.mpc.energy_scale_j`).
    pub energy_scale_j: f64,
    /// Trial index.
    pub trial: usize,
    /// The randomised values.
    pub randomisation: Randomisation,
    /// The run's metrics (default when the run could not be built or crashed).
    pub metrics: Metrics,
    /// The clinical metrics.
    pub clinical: Clinical,
    /// An error that stopped the run before it could end normally (build failure, panic).
    pub error: Option<String>,
    /// Time series (not in results.json).
    #[serde(skip)]
    pub series: Option<Series>,
}

impl TrialResult {
    /// Whether the run reached its goal.
    pub fn success(&self) -> bool {
        self.error.is_none() && self.metrics.success
    }

    /// The anatomy difficulty (total turning of the centreline, in turns), NaN for tasks.
    pub fn difficulty(&self) -> f64 {
        self.anatomy.map(|a| a.turning_turns).unwrap_or(f64::NAN)
    }
}

/// Mean and (sample) standard deviation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (n - 1; 0 for one sample).
    pub std: f64,
    /// Samples.
    pub n: usize,
}

impl MeanStd {
    /// Of the finite values in `v`.
    pub fn of(v: impl IntoIterator<Item = f64>) -> MeanStd {
        let v: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
        let n = v.len();
        if n == 0 {
            return MeanStd {
                mean: f64::NAN,
                std: f64::NAN,
                n: 0,
            };
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        MeanStd { mean, std, n }
    }

    /// `mean +- std` with `prec` decimals ("n/a" without samples).
    pub fn fmt(&self, prec: usize) -> String {
        if self.n == 0 {
            "n/a".into()
        } else {
            format!("{:.*} ± {:.*}", prec, self.mean, prec, self.std)
        }
    }
}

/// One cell of Table I: a task and a controller over its trials.
#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    /// The case (`task3`, or a scenario file's stem).
    pub case: String,
    /// Task number, for the paper's tasks (their figures are printed beside the twin's).
    pub task: Option<u32>,
    /// Controller name.
    pub method: String,
    /// Trials run.
    pub trials: usize,
    /// Trials that reached the goal.
    pub successes: usize,
    /// Whether the statistics below are over the successful trials (true) or, when none
    /// succeeded, over all trials (false).
    pub over_successes: bool,
    /// T_in, s.
    pub t_in_s: MeanStd,
    /// L_et, mm.
    pub l_et_mm: MeanStd,
    /// Mean ||e|| per trial, mm on the sensor.
    pub e_mm: MeanStd,
    /// Mean ||e|| per trial, normalised image units.
    pub e_norm: MeanStd,
    /// Mean bending energy per trial, J.
    pub bending_j: MeanStd,
    /// Mean torsion energy per trial, J.
    pub torsion_j: MeanStd,
    /// Largest contact force per trial (one control step), N.
    pub max_contact_n: MeanStd,
    /// Largest contact force per trial over the safety window, N.
    pub max_sustained_contact_n: MeanStd,
    /// Why the failed trials ended.
    pub failures: Vec<String>,
}

/// Aggregates the trials of the paper's tasks (in task order) and of the scenario files (in the
/// order given) into Table I cells, case then controller.
pub fn aggregate(
    results: &[TrialResult],
    tasks: &[u32],
    files: &[String],
    controllers: &[Controller],
) -> Vec<Cell> {
    let mut cells = Vec::new();
    let mut sorted = tasks.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let cases = sorted
        .iter()
        .map(|&t| (format!("task{t}"), Some(t)))
        .chain(files.iter().map(|f| (f.clone(), None)));
    for (case, task) in cases {
        for c in controllers {
            let all: Vec<&TrialResult> = results
                .iter()
                .filter(|r| r.case == case && r.anatomy.is_none() && r.controller == c.name)
                .collect();
            if all.is_empty() {
                continue;
            }
            let ok: Vec<&TrialResult> = all.iter().copied().filter(|r| r.success()).collect();
            let over_successes = !ok.is_empty();
            let used = if over_successes { &ok } else { &all };
            let st = |f: &dyn Fn(&Metrics) -> f64| MeanStd::of(used.iter().map(|r| f(&r.metrics)));
            cells.push(Cell {
                case: case.clone(),
                task,
                method: c.name.to_string(),
                trials: all.len(),
                successes: ok.len(),
                over_successes,
                t_in_s: st(&|m| m.t_in_s),
                l_et_mm: st(&|m| m.l_et_mm),
                e_mm: st(&|m| m.e_mm.mean_or_nan()),
                e_norm: st(&|m| m.e_norm.mean_or_nan()),
                bending_j: st(&|m| m.bending_energy_j.mean_or_nan()),
                torsion_j: st(&|m| m.torsion_energy_j.mean_or_nan()),
                max_contact_n: st(&|m| m.contact_force_n.max_or_nan()),
                max_sustained_contact_n: st(&|m| {
                    if m.contact_force_n.samples > 0 {
                        m.max_sustained_contact_n
                    } else {
                        f64::NAN
                    }
                }),
                failures: all
                    .iter()
                    .filter(|r| !r.success())
                    .map(|r| {
                        format!(
                            "trial {}: {}",
                            r.trial,
                            r.error.clone().unwrap_or_else(|| r.metrics.reason.clone())
                        )
                    })
                    .collect(),
            });
        }
    }
    cells
}

/// One row of [`PAPER_TABLE_I`]: task, method, and T_in (s), L_et (mm), ||e|| (mm) as
/// (mean, std).
pub type PaperRow = (u32, Method, [(f64, f64); 3]);

/// The paper's Table I: (task, row) -> T_in (s), L_et (mm), ||e|| (mm) as (mean, std). The
/// paper's "no-planning" row is the `visual-mpc` controller.
pub const PAPER_TABLE_I: [PaperRow; 6] = [
    (
        1,
        Method::NoPlanning,
        [(179.0, 26.0), (1752.4, 449.3), (1.24, 0.27)],
    ),
    (
        1,
        Method::Planning,
        [(125.0, 11.0), (1181.0, 153.1), (0.70, 0.29)],
    ),
    (
        2,
        Method::NoPlanning,
        [(204.0, 13.0), (1668.3, 141.4), (1.25, 0.25)],
    ),
    (
        2,
        Method::Planning,
        [(159.0, 37.0), (1292.4, 173.2), (0.63, 0.23)],
    ),
    (
        3,
        Method::NoPlanning,
        [(334.0, 22.0), (1935.5, 397.1), (1.47, 0.21)],
    ),
    (
        3,
        Method::Planning,
        [(238.0, 17.0), (1485.6, 119.9), (0.87, 0.27)],
    ),
];

fn paper(task: u32, controller: &str) -> Option<[(f64, f64); 3]> {
    let c = parse_controller(controller).ok()?;
    c.paper_row()?;
    PAPER_TABLE_I
        .iter()
        .find(|(t, m, _)| *t == task && *m == c.method)
        .map(|(_, _, v)| *v)
}

/// Welch's t statistic of a - b (NaN when either has fewer than 2 samples or no spread).
pub fn welch_t(a: &MeanStd, b: &MeanStd) -> f64 {
    if a.n < 2 || b.n < 2 {
        return f64::NAN;
    }
    let se = (a.std * a.std / a.n as f64 + b.std * b.std / b.n as f64).sqrt();
    if se > 0.0 {
        (a.mean - b.mean) / se
    } else {
        f64::NAN
    }
}

/// What the experiment was run with (for the table's header and results.json). Holds no
/// wall-clock figure and no job count, so that the results are byte-identical across `jobs`.
#[derive(Debug, Clone, Serialize)]
pub struct RunInfo {
    /// Trials per case and controller.
    pub trials: usize,
    /// Experiment seed.
    pub seed: u64,
    /// Depth source name(s) used.
    pub depth: String,
    /// Shortened goal (advance from the start), if any.
    pub goal_advance_m: Option<f64>,
    /// Time limit override, if any.
    pub time_limit_s: Option<f64>,
    /// Controllers, in output order.
    pub controllers: Vec<String>,
    /// Who decides the insertion speed (`optimised`: the MPC; `shared-policy`).
    pub insertion: String,
    /// E_s of the combined MPC, J (`controller.mpc.energy_scale_j` of the first trial).
    pub energy_scale_j: f64,
    /// Paper tasks run.
    pub tasks: Vec<u32>,
    /// Scenario files run, by case name.
    pub scenario_files: Vec<String>,
    /// Generated anatomies run.
    pub anatomies: usize,
    /// Wall model of the anatomy cases (`rigid`, `compliant`; empty when none ran).
    pub anatomy_tissue: String,
}

/// Per-controller summary of one metric over the statistics' trials.
#[derive(Debug, Clone, Serialize)]
pub struct MetricSummary {
    /// Metric name.
    pub metric: String,
    /// Controller.
    pub controller: String,
    /// Mean, std and finite samples.
    pub value: MeanStd,
}

/// Which trials the statistics are over: the anatomies when any ran, otherwise the tasks.
pub fn stats_population(results: &[TrialResult]) -> (Vec<&TrialResult>, &'static str) {
    let anat: Vec<&TrialResult> = results.iter().filter(|r| r.anatomy.is_some()).collect();
    if !anat.is_empty() {
        (anat, "the randomised anatomies")
    } else {
        let what = if results.iter().any(|r| r.task.is_none()) {
            "the paper's tasks and the scenario files (no anatomy in this run)"
        } else {
            "the paper's tasks (no anatomy in this run)"
        };
        (results.iter().collect(), what)
    }
}

/// Per-controller summaries and the paired comparisons (every metric, every pair of
/// controllers, paired by case and trial, Holm-adjusted over the whole family).
pub fn compare_controllers(
    results: &[TrialResult],
    controllers: &[Controller],
    seed: u64,
) -> (Vec<MetricSummary>, Vec<PairedComparison>) {
    let (pop, _) = stats_population(results);
    let mut keys: Vec<(String, usize)> = pop.iter().map(|r| (r.case.clone(), r.trial)).collect();
    keys.sort();
    keys.dedup();
    let value = |c: &str, k: &(String, usize), f: fn(&TrialResult) -> f64| {
        pop.iter()
            .find(|r| r.controller == c && r.case == k.0 && r.trial == k.1)
            .map(|r| f(r))
            .unwrap_or(f64::NAN)
    };
    let mut summaries = Vec::new();
    let mut comps = Vec::new();
    for (name, _, _, f) in METRICS {
        for c in controllers {
            summaries.push(MetricSummary {
                metric: name.into(),
                controller: c.name.into(),
                value: MeanStd::of(keys.iter().map(|k| value(c.name, k, f))),
            });
        }
        for (i, a) in controllers.iter().enumerate() {
            for b in &controllers[i + 1..] {
                let va: Vec<f64> = keys.iter().map(|k| value(a.name, k, f)).collect();
                let vb: Vec<f64> = keys.iter().map(|k| value(b.name, k, f)).collect();
                comps.push(stats::compare(name, a.name, b.name, &va, &vb, seed));
            }
        }
    }
    stats::adjust_family(&mut comps);
    (summaries, comps)
}

fn g(v: f64) -> String {
    if !v.is_finite() {
        "n/a".into()
    } else if v == 0.0 {
        "0".into()
    } else if v.abs() >= 100.0 {
        format!("{v:.1}")
    } else if v.abs() >= 0.01 {
        format!("{v:.3}")
    } else {
        format!("{v:.2e}")
    }
}

fn p_fmt(p: f64) -> String {
    if !p.is_finite() {
        "n/a".into()
    } else if p < 1e-4 {
        format!("{p:.1e}")
    } else {
        format!("{p:.4}")
    }
}

/// The benchmark section: per-controller summaries, the paired comparisons, and plain
/// statements on the controllers' ranking and the paper's claim.
pub fn benchmark_section(
    results: &[TrialResult],
    controllers: &[Controller],
    summaries: &[MetricSummary],
    comps: &[PairedComparison],
) -> String {
    let mut s = String::new();
    let (pop, what) = stats_population(results);
    let cases: std::collections::BTreeSet<&str> = pop.iter().map(|r| r.case.as_str()).collect();
    let _ = writeln!(s, "## Benchmark: controllers over {what}\n");
    let _ = writeln!(
        s,
        "{} cases x {} trial(s) each, insertion `{}` (`optimised`: each MPC chooses q̇3 >= 0 itself, eq. visOpti; \
         `shared-policy`: every controller inserts at the shared hand-written policy's speed). \
         Cells: mean ± sample std over the trials where the metric is defined (n in brackets).\n",
        cases.len(),
        pop.iter().map(|r| r.trial).max().map(|t| t + 1).unwrap_or(0),
        distinct(pop.iter().map(|r| r.insertion.as_str()))
    );
    let _ = write!(s, "| metric |");
    for c in controllers {
        let _ = write!(s, " {} |", c.name);
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "|---|{}", "---|".repeat(controllers.len()));
    for (name, unit, _, _) in METRICS {
        let _ = write!(
            s,
            "| {name}{} |",
            if unit.is_empty() {
                String::new()
            } else {
                format!(" ({unit})")
            }
        );
        for c in controllers {
            let v = summaries
                .iter()
                .find(|m| m.metric == name && m.controller == c.name)
                .map(|m| m.value)
                .unwrap_or_default();
            if v.n == 0 {
                let _ = write!(s, " n/a |");
            } else {
                let _ = write!(s, " {} ± {} ({}) |", g(v.mean), g(v.std), v.n);
            }
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(
        s,
        "\n### Paired comparisons (a - b)\n\nPaired by case and trial. CI: percentile bootstrap of the mean difference \
         (2000 seeded resamples). p: two-sided Wilcoxon signed-rank (SciPy's method, zeros dropped); p_Holm: Holm-adjusted \
         over all {} comparisons of this table. MDD: the smallest mean difference this n and spread detect with 80 % power at \
         α = 0.05. A metric with no finite pair is left out.\n",
        comps.len()
    );
    let _ = writeln!(
        s,
        "| metric | a | b | n | mean diff | 95 % CI | p | p_Holm | MDD |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    for c in comps.iter().filter(|c| c.n > 0) {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | [{}, {}] | {} | {} | {} |",
            c.metric,
            c.a,
            c.b,
            c.n,
            g(c.mean_diff),
            g(c.ci_low),
            g(c.ci_high),
            p_fmt(c.wilcoxon.p_value),
            p_fmt(c.p_holm),
            g(c.min_detectable)
        );
    }
    s.push_str("\n### What the run shows\n\n");
    // Which controller ranks last on success and on loops, and whether every difference to it
    // is significant at p_Holm < 0.01.
    for (metric, higher_better) in [("success", true), ("loop_count", false)] {
        let mut ranked: Vec<(&str, f64)> = controllers
            .iter()
            .filter_map(|c| {
                summaries
                    .iter()
                    .find(|m| m.metric == metric && m.controller == c.name)
                    .filter(|m| m.value.n > 0)
                    .map(|m| (c.name, m.value.mean))
            })
            .collect();
        if ranked.len() < 2 {
            let _ = writeln!(
                s,
                "- {metric}: not measured for two controllers in this run."
            );
            continue;
        }
        ranked.sort_by(|a, b| {
            if higher_better {
                b.1.total_cmp(&a.1)
            } else {
                a.1.total_cmp(&b.1)
            }
        });
        let (last, lv) = ranked[ranked.len() - 1];
        let tied = ranked.iter().filter(|(_, v)| *v == lv).count() > 1;
        let sig = comps
            .iter()
            .filter(|c| c.metric == metric && (c.a == last || c.b == last) && c.n > 0)
            .all(|c| c.p_holm < 0.01);
        let order: Vec<String> = ranked
            .iter()
            .map(|(n, v)| format!("{n} {}", g(*v)))
            .collect();
        let _ = writeln!(
            s,
            "- {metric} (best first): {}. {}",
            order.join(", "),
            if tied {
                "The last place is shared: no controller ranks last on its own.".to_string()
            } else if sig {
                format!("`{last}` ranks last, and every difference to it has p_Holm < 0.01.")
            } else {
                format!("`{last}` ranks last, but not every difference to it has p_Holm < 0.01: the ranking is not established by this run.")
            }
        );
    }
    // The paper's claim: planning lowers T_in, L_et, ||e|| and the elastic energy against the
    // visual MPC.
    let (planning, visual) = (Controller::PLANNING.name, Controller::VISUAL_MPC.name);
    let has = |n: &str| controllers.iter().any(|c| c.name == n);
    if has(planning) && has(visual) {
        s.push_str("\nThe paper's claim (planning lower than without planning, i.e. than `visual-mpc`):\n\n");
        for metric in [
            "t_in_s",
            "l_et_mm",
            "image_error_mm",
            "elastic_energy_mean_j",
        ] {
            let Some(c) = comps.iter().find(|c| {
                c.metric == metric
                    && ((c.a == planning && c.b == visual) || (c.a == visual && c.b == planning))
            }) else {
                continue;
            };
            if c.n == 0 {
                let _ = writeln!(s, "- {metric}: no data.");
                continue;
            }
            let sign = if c.a == planning { 1.0 } else { -1.0 };
            let (d, lo, hi) = (
                sign * c.mean_diff,
                (sign * c.ci_low).min(sign * c.ci_high),
                (sign * c.ci_low).max(sign * c.ci_high),
            );
            let verdict = if hi < 0.0 && c.p_holm < 0.05 {
                "lower with planning, significant: agrees with the paper"
            } else if lo > 0.0 && c.p_holm < 0.05 {
                "higher with planning, significant: disagrees with the paper"
            } else if d < 0.0 {
                "lower with planning but not significant: the run does not establish the paper's claim"
            } else {
                "not lower with planning: the run does not support the paper's claim"
            };
            let _ = writeln!(
                s,
                "- {metric}: planning - visual-mpc = {} [{}, {}], p_Holm {} (MDD {}): {verdict}.",
                g(d),
                g(lo),
                g(hi),
                p_fmt(c.p_holm),
                g(c.min_detectable)
            );
        }
    }
    s
}

/// The whole `table.md`: Table I for the paper's tasks (when run) and the benchmark section.
pub fn render_table(report: &ExperimentReport) -> String {
    let info = &report.info;
    let mut s = String::new();
    let _ = writeln!(s, "# Navigation benchmark in the twin\n");
    let _ = writeln!(
        s,
        "Controllers: {}; insertion `{}`, E_s = {} mJ; {} trial(s) per case (experiment seed {}); paper tasks {:?}{}; {} randomised anatomies{}; depth `{}`{}.\n",
        info.controllers.join(", "),
        info.insertion,
        info.energy_scale_j * 1e3,
        info.trials,
        info.seed,
        info.tasks,
        if info.scenario_files.is_empty() {
            String::new()
        } else {
            format!("; scenario files {:?}", info.scenario_files)
        },
        info.anatomies,
        if info.anatomy_tissue.is_empty() {
            String::new()
        } else {
            format!(" (`{}` wall)", info.anatomy_tissue)
        },
        info.depth,
        match info.goal_advance_m {
            Some(a) => format!(", **shortened goal: initial insertion + {a:.2} m** (not the paper's task, no caecal intubation)"),
            None => ", goal: each phantom's own goal (far end, or the caecum)".into(),
        },
    );
    if !report.cells.is_empty() {
        s.push_str(&render_table_i(&report.cells));
        s.push('\n');
    }
    s.push_str(&benchmark_section(
        &report.trials,
        &report.controllers,
        &report.summaries,
        &report.comparisons,
    ));
    s
}

/// Table I with the paper's figures beside the twin's, and the per-task claim section.
pub fn render_table_i(cells: &[Cell]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "## Table I in the twin\n");
    let _ = writeln!(
        s,
        "Twin cells are mean ± sample std over the successful trials (over all trials, marked †, when none succeeded). \
         The paper's \"no-planning\" row is `visual-mpc`. \
         ||e|| is the per-trial mean image error in mm on the sensor (normalised error x 1.2 mm, the half-width of a \
         2.4 mm endoscope sensor; the paper does not say on which plane its mm are). E_b and E_t are the twin's true \
         bending and torsion energies, per-trial mean. The paper gives no energy figures in Table I (only Fig. 7).\n"
    );
    let _ = writeln!(s, "| Task | Method | success | T_in (s) twin | T_in (s) paper | L_et (mm) twin | L_et (mm) paper | ‖e‖ (mm) twin | ‖e‖ (mm) paper | ‖e‖ normalised | E_b (mJ) | E_t (mJ) | max contact (N): step / over safety window |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for c in cells {
        let p = c.task.and_then(|t| paper(t, &c.method));
        let pf = |i: usize, prec: usize| {
            p.map(|v| format!("{:.*} ± {:.*}", prec, v[i].0, prec, v[i].1))
                .unwrap_or_else(|| "n/a".into())
        };
        let mark = if c.over_successes { "" } else { " †" };
        let mj = |m: &MeanStd| MeanStd {
            mean: m.mean * 1e3,
            std: m.std * 1e3,
            n: m.n,
        };
        let _ = writeln!(
            s,
            "| {} | {} | {}/{} | {}{mark} | {} | {}{mark} | {} | {}{mark} | {} | {} | {} | {} | {} / {} |",
            c.name(),
            c.method,
            c.successes,
            c.trials,
            c.t_in_s.fmt(1),
            pf(0, 0),
            c.l_et_mm.fmt(1),
            pf(1, 1),
            c.e_mm.fmt(3),
            pf(2, 2),
            c.e_norm.fmt(3),
            mj(&c.bending_j).fmt(2),
            mj(&c.torsion_j).fmt(3),
            c.max_contact_n.fmt(2),
            c.max_sustained_contact_n.fmt(2),
        );
    }
    let fails: Vec<&Cell> = cells.iter().filter(|c| !c.failures.is_empty()).collect();
    if !fails.is_empty() {
        let _ = writeln!(s, "\nFailed trials:\n");
        for c in fails {
            for f in &c.failures {
                let case = c
                    .task
                    .map_or_else(|| c.case.clone(), |t| format!("task {t}"));
                let _ = writeln!(s, "- {case} {}: {}", c.method, f);
            }
        }
    }
    s.push('\n');
    s.push_str(&claim_section(cells));
    s
}

impl Cell {
    /// The Table I "Task" column: the task number, or the scenario file's case name.
    pub fn name(&self) -> String {
        self.task
            .map_or_else(|| self.case.clone(), |t| t.to_string())
    }

    /// `Task 3`, or the scenario file's case name.
    pub fn title(&self) -> String {
        self.task
            .map_or_else(|| self.case.clone(), |t| format!("Task {t}"))
    }
}

fn find_title(cells: &[Cell], case: &str) -> String {
    cells
        .iter()
        .find(|c| c.case == case)
        .map_or_else(|| case.to_string(), Cell::title)
}

/// The plain section on the paper's claim per task: planning lowers T_in, L_et, ||e|| and the
/// elastic energy relative to no-planning (`visual-mpc`), in each task.
pub fn claim_section(cells: &[Cell]) -> String {
    let mut s = String::from("### The paper's claim per task\n\n");
    s.push_str(
        "The paper claims that planning lowers T_in, L_et, ||e|| and the elastic (bending and torsion) energy \
         relative to no-planning in each task. For each task and quantity: planning's mean against visual-mpc's, \
         the relative change, and Welch's t (|t| < 2 with these few trials means the difference is within the \
         trial-to-trial spread).\n\n",
    );
    let mut cases: Vec<&str> = cells.iter().map(|c| c.case.as_str()).collect();
    cases.dedup();
    let (mut agree, mut total) = (0, 0);
    for case in cases {
        let find = |m: &str| cells.iter().find(|c| c.case == case && c.method == m);
        let title = find_title(cells, case);
        let (Some(p), Some(n)) = (
            find(Controller::PLANNING.name),
            find(Controller::VISUAL_MPC.name),
        ) else {
            let _ = writeln!(
                s,
                "- {title}: planning and visual-mpc are both needed for the comparison."
            );
            continue;
        };
        let _ = writeln!(
            s,
            "**{title}** (success: planning {}/{}, visual-mpc {}/{}):\n",
            p.successes, p.trials, n.successes, n.trials
        );
        if !(p.over_successes && n.over_successes) {
            let _ = writeln!(s, "- A method reached the goal in no trial, so its figures are over failed runs (†) and not comparable to the paper's.");
        }
        for (name, a, b, unit, k) in [
            ("T_in", p.t_in_s, n.t_in_s, "s", 1e0),
            ("L_et", p.l_et_mm, n.l_et_mm, "mm", 1e0),
            ("||e||", p.e_mm, n.e_mm, "mm", 1e0),
            ("E_b", p.bending_j, n.bending_j, "mJ", 1e3),
            ("E_t", p.torsion_j, n.torsion_j, "mJ", 1e3),
        ] {
            if a.n == 0 || b.n == 0 {
                let _ = writeln!(s, "- {name}: no data.");
                continue;
            }
            total += 1;
            let lower = a.mean < b.mean;
            if lower {
                agree += 1;
            }
            let rel = if b.mean != 0.0 {
                (a.mean - b.mean) / b.mean.abs() * 100.0
            } else {
                f64::NAN
            };
            let t = welch_t(&a, &b);
            let verdict = match (lower, t.is_finite() && t.abs() >= 2.0) {
                (true, true) => "lower with planning: agrees with the paper",
                (true, false) => "lower with planning, but within the spread: agrees weakly",
                (false, true) => "higher with planning: disagrees with the paper",
                (false, false) => {
                    "not lower with planning (within the spread): does not support the paper"
                }
            };
            let _ = writeln!(
                s,
                "- {name}: {:.4} vs {:.4} {unit} ({rel:+.1} %, t = {t:.2}): {verdict}.",
                a.mean * k,
                b.mean * k
            );
        }
        s.push('\n');
    }
    let _ = writeln!(
        s,
        "Overall: planning was lower in {agree} of {total} task-quantity comparisons."
    );
    s
}

/// The CSV header of `results.csv` (no wall-clock column: those are in `timing.json`).
pub const CSV_HEADER: &str = "case,task,controller,insertion,trial,seed,initial_insertion_m,initial_roll_rad,wall_friction,light_intensity,light_specular,tendon_slack_m,anatomy_length_m,anatomy_difficulty_turns,success,reason,caecal_intubation,time_to_goal_s,t_in_s,l_et_mm,insertion_efficiency,loop_count,max_loop_size_m,peak_force_n,time_above_5n_s,time_above_10n_s,contact_sustained_max_n,elastic_energy_mean_j,elastic_energy_max_j,bending_mean_j,torsion_mean_j,fbg_energy_mean_j,e_px_mean,e_norm_mean,e_mm_mean,e_mm_std,lumen_lost_s,retractions,supervisor_stops,supervised_commands,shape_flow_error_mean,deep_region_iou_mean,max_penetration_mm,progress_m,goal_m,insertion_m,encoder_insertion_m,mpc_fallbacks,steps,reductions";

fn csv_escape(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map(|x| x.to_string()).unwrap_or_default()
}

/// One `results.csv` row.
pub fn csv_row(r: &TrialResult) -> String {
    let m = &r.metrics;
    let z = &r.randomisation;
    let c = &r.clinical;
    let reason = r.error.clone().unwrap_or_else(|| m.reason.clone());
    let cols: Vec<String> = vec![
        r.case.clone(),
        opt(r.task),
        r.controller.clone(),
        r.insertion.clone(),
        r.trial.to_string(),
        z.seed.to_string(),
        z.initial_insertion_m.to_string(),
        z.initial_roll_rad.to_string(),
        z.wall_friction.to_string(),
        z.light_intensity.to_string(),
        z.light_specular.to_string(),
        z.tendon_slack_m.to_string(),
        opt(r.anatomy.map(|a| a.total_length_m)),
        opt(r.anatomy.map(|a| a.turning_turns)),
        (r.success() as u8).to_string(),
        csv_escape(&reason),
        opt(c.caecal_intubation.map(|b| b as u8)),
        c.time_to_goal_s.to_string(),
        m.t_in_s.to_string(),
        c.l_et_mm.to_string(),
        c.insertion_efficiency.to_string(),
        opt(c.loop_count),
        opt(c.max_loop_size_m),
        c.peak_force_n.to_string(),
        c.time_above_5n_s.to_string(),
        c.time_above_10n_s.to_string(),
        m.max_sustained_contact_n.to_string(),
        c.elastic_energy_mean_j.to_string(),
        c.elastic_energy_max_j.to_string(),
        m.bending_energy_j.mean.to_string(),
        m.torsion_energy_j.mean.to_string(),
        m.fbg_energy_j.mean.to_string(),
        m.e_px.mean.to_string(),
        m.e_norm.mean.to_string(),
        m.e_mm.mean.to_string(),
        m.e_mm.std.to_string(),
        c.lumen_lost_s.to_string(),
        c.retractions.to_string(),
        c.supervisor_stops.to_string(),
        m.supervised_commands.to_string(),
        m.shape_flow_error.mean.to_string(),
        m.deep_region_iou.mean.to_string(),
        m.max_penetration_mm.to_string(),
        m.progress_m.to_string(),
        m.goal_m.to_string(),
        m.insertion_m.to_string(),
        m.encoder_insertion_m.to_string(),
        m.mpc_fallbacks.to_string(),
        m.steps.to_string(),
        opt(m.reduction.as_ref().map(|r| r.count)),
    ];
    cols.join(",")
}

/// Makes a scenario's relative paths (the mesh phantom's files, the depth model) absolute,
/// resolved as a run of its file would resolve them from `base` (the file's folder), so that
/// it runs with the experiment's scenario folder as its base.
fn resolve_paths(s: &mut Scenario, base: &Path) {
    let abs = |p: PathBuf| std::path::absolute(&p).unwrap_or(p);
    if let endotwin_sim::config::PhantomConfig::Mesh {
        path, centreline, ..
    } = &mut s.twin.phantom
    {
        *path = abs(base.join(&*path));
        if let Some(c) = centreline {
            *c = abs(base.join(&*c));
        }
    }
    s.depth.model = abs(crate::depth_eval::resolve(&s.depth.model, base));
}

/// The case name of a scenario file: its stem (`ct-colon.toml` -> `ct-colon`).
pub fn file_case_label(path: &Path) -> Option<String> {
    path.file_stem()
        .and_then(|s| s.to_str())
        .filter(|s| !s.is_empty())
        .map(str::to_string)
}

/// The cases of a run: the paper's tasks, the scenario files, then the generated anatomies.
pub fn cases(opts: &ExperimentOptions) -> Result<Vec<Case>> {
    let mut out = Vec::new();
    for &task in &opts.tasks {
        if !(1..=3).contains(&task) {
            bail!("--tasks: task {task} does not exist (the paper has tasks 1, 2 and 3)");
        }
        out.push(Case::Task(task));
    }
    for path in &opts.scenario_files {
        let label = file_case_label(path).with_context(|| {
            format!(
                "--scenario-file {}: the file name gives no case name",
                path.display()
            )
        })?;
        out.push(Case::File {
            label,
            path: path.clone(),
        });
    }
    for k in 0..opts.anatomies {
        out.push(Case::Anatomy(Box::new(Anatomy::generate(opts.seed, k)?)));
    }
    let mut labels: Vec<String> = out.iter().map(Case::label).collect();
    labels.sort();
    if let Some(w) = labels.windows(2).find(|w| w[0] == w[1]) {
        bail!(
            "two cases are both named `{}`: a scenario file's stem names its case, and it must \
             differ from the tasks' (`task1`..`task3`), the anatomies' (`anatomy00`..) and the \
             other files'",
            w[0]
        );
    }
    Ok(out)
}

/// Builds the trial list (case-major, trial, then controller).
pub fn plan(opts: &ExperimentOptions) -> Result<Vec<TrialSpec>> {
    if opts.trials == 0 {
        bail!("--trials must be at least 1");
    }
    if opts.controllers.is_empty() {
        bail!("no controller to run");
    }
    let cases = cases(opts)?;
    if cases.is_empty() {
        bail!(
            "nothing to run: no task (--tasks), no scenario file (--scenario-file) and no \
             anatomy (--anatomies)"
        );
    }
    let mut specs = Vec::new();
    for case in &cases {
        let label = case.label();
        let (base, task, anatomy) = match case {
            Case::Task(t) => (
                Scenario::load(&opts.scenario_dir.join(format!("task{t}.toml")))?,
                Some(*t),
                None,
            ),
            Case::Anatomy(a) => (
                crate::anatomy_scenario::anatomy_scenario(
                    a,
                    &opts.scenario_dir,
                    opts.anatomy_tissue,
                )?,
                None,
                Some(a.as_ref()),
            ),
            Case::File { path, .. } => {
                let mut s = Scenario::load(path)?;
                resolve_paths(&mut s, &Scenario::base_dir(path));
                (s, None, None)
            }
        };
        for trial in 0..opts.trials {
            let mut s = base.clone();
            let z = randomise(&mut s, opts.seed, &label, trial);
            if let Some(a) = opts.goal_advance_m {
                s.goal.progress_m = Some(s.twin.endoscope.initial_insertion_m + a);
            }
            if let Some(t) = opts.time_limit_s {
                s.goal.time_limit_s = t;
            }
            if let Some(d) = opts.depth {
                s.depth.source = d;
            }
            if let Some(e) = opts.energy_scale_j {
                s.controller.mpc.energy_scale_j = e;
            }
            if let Some(m) = opts.insertion_mode {
                s.controller.insertion_mode = m;
            }
            s.name = label.clone();
            for &controller in &opts.controllers {
                let mut s = s.clone();
                controller.apply(&mut s);
                specs.push(TrialSpec {
                    case: label.clone(),
                    task,
                    anatomy: anatomy.map(|a| a.shape),
                    controller,
                    trial,
                    full_goal: s.goal.progress_m.is_none(),
                    randomisation: z,
                    scenario: s,
                });
            }
        }
    }
    Ok(specs)
}

fn panic_message(p: Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panic".into())
}

/// Runs one trial (in the calling thread) and writes its metrics.json and trace.csv into
/// `out/trials/<label>/` when `out` is given. A pure function of `spec` (and the scenario
/// folder) except for the wall-clock fields of its metrics.
pub fn run_trial(spec: &TrialSpec, scenario_dir: &Path, out: Option<&Path>) -> TrialResult {
    let dir = out.map(|o| o.join("trials").join(spec.label()));
    let res = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        twin_run::run_scenario(
            &spec.scenario,
            scenario_dir,
            &RunOptions {
                out: dir.clone(),
                ..Default::default()
            },
        )
    }));
    let mut r = TrialResult {
        case: spec.case.clone(),
        task: spec.task,
        anatomy: spec.anatomy,
        controller: spec.controller.name.to_string(),
        insertion: spec.scenario.controller.insertion_mode.as_str().to_string(),
        tissue_model: spec.scenario.twin.tissue.model.as_str().to_string(),
        energy_scale_j: spec.scenario.controller.mpc.energy_scale_j,
        trial: spec.trial,
        randomisation: spec.randomisation,
        metrics: Metrics::default(),
        clinical: Clinical::default(),
        error: None,
        series: None,
    };
    match res {
        Ok(Ok(run)) => {
            let half = spec.scenario.twin.camera.width as f64 / 2.0;
            match Series::from_trace(&run.trace, half, run.metrics.e_mm_per_unit) {
                Ok(se) => r.series = Some(se),
                Err(e) => r.error = Some(format!("reading the trace: {e:#}")),
            }
            match Clinical::from_run(&run.metrics, &run.trace, spec.full_goal) {
                Ok(c) => r.clinical = c,
                Err(e) => r.error = Some(format!("reading the trace: {e:#}")),
            }
            r.metrics = run.metrics;
        }
        Ok(Err(e)) => r.error = Some(format!("{e:#}")),
        Err(p) => r.error = Some(format!("the run panicked: {}", panic_message(p))),
    }
    if r.error.is_some() {
        r.clinical.reached_goal = false;
        r.clinical.caecal_intubation = spec.full_goal.then_some(false);
        r.clinical.time_to_goal_s = f64::NAN;
    }
    r
}

/// The file in a trial's folder holding its [`TrialResult`] (TOML, which keeps NaN and
/// infinities), written last: it marks the trial finished for [`gather`] and resumed sweeps.
pub const TRIAL_RESULT_FILE: &str = "result.toml";

/// Runs trial `index` of [`plan`]`(opts)` alone (for external schedulers, e.g. the Python
/// package's Ray sweep: one task per trial) into `opts.out/trials/<label>/`: the files of
/// [`run_trial`], then [`TRIAL_RESULT_FILE`].
pub fn run_planned_trial(opts: &ExperimentOptions, index: usize) -> Result<TrialResult> {
    let specs = plan(opts)?;
    let spec = specs.get(index).with_context(|| {
        format!(
            "trial {index} does not exist: the plan has {} trials",
            specs.len()
        )
    })?;
    let r = run_trial(spec, &opts.scenario_dir, Some(&opts.out));
    let dir = opts.out.join("trials").join(spec.label());
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let part = dir.join(format!("{TRIAL_RESULT_FILE}.part"));
    std::fs::write(
        &part,
        toml::to_string(&r).context("serialising the trial result")?,
    )
    .with_context(|| format!("writing {}", part.display()))?;
    std::fs::rename(&part, dir.join(TRIAL_RESULT_FILE))
        .with_context(|| format!("renaming {}", part.display()))?;
    Ok(r)
}

/// Gathers the finished trials of [`plan`]`(opts)` from `opts.out/trials/` (their
/// [`TRIAL_RESULT_FILE`] and `trace.csv`) and writes the outputs [`run`] writes, with the
/// timing of `jobs` workers that ran them in `wall_time_s`. Names the trials that have not
/// finished.
pub fn gather_finished(
    opts: &ExperimentOptions,
    jobs: usize,
    wall_time_s: f64,
) -> Result<ExperimentReport> {
    let specs = plan(opts)?;
    let mut results = Vec::with_capacity(specs.len());
    let mut missing = Vec::new();
    for spec in &specs {
        let dir = opts.out.join("trials").join(spec.label());
        let file = dir.join(TRIAL_RESULT_FILE);
        let Ok(text) = std::fs::read_to_string(&file) else {
            missing.push(spec.label());
            continue;
        };
        let mut r: TrialResult =
            toml::from_str(&text).with_context(|| format!("reading {}", file.display()))?;
        if r.error.is_none() {
            let tp = dir.join("trace.csv");
            let trace = std::fs::read_to_string(&tp)
                .with_context(|| format!("reading {}", tp.display()))?;
            let half = spec.scenario.twin.camera.width as f64 / 2.0;
            match Series::from_trace(&trace, half, r.metrics.e_mm_per_unit) {
                Ok(se) => r.series = Some(se),
                Err(e) => r.error = Some(format!("reading the trace: {e:#}")),
            }
        }
        results.push(r);
    }
    if !missing.is_empty() {
        bail!(
            "{} of {} trials have not finished: {}",
            missing.len(),
            specs.len(),
            missing.join(", ")
        );
    }
    let timing = timing_of(&specs, &results, jobs, wall_time_s);
    let report = gather(opts, results);
    write_outputs(&opts.out, &report)?;
    let p = opts.out.join("timing.json");
    std::fs::write(&p, serde_json::to_string_pretty(&timing)?)
        .with_context(|| format!("writing {}", p.display()))?;
    Ok(report)
}

/// Everything an experiment produced (all deterministic for equal seeds).
#[derive(Debug, Clone, Serialize)]
pub struct ExperimentReport {
    /// Settings.
    pub info: RunInfo,
    /// The controllers, in output order.
    pub controllers: Vec<Controller>,
    /// Table I cells (the paper's tasks).
    pub cells: Vec<Cell>,
    /// Per-controller summaries of every metric over the statistics' population.
    pub summaries: Vec<MetricSummary>,
    /// The paired comparisons.
    pub comparisons: Vec<PairedComparison>,
    /// Per-trial results, in plan order.
    pub trials: Vec<TrialResult>,
}

/// The distinct values of `names`, sorted and joined with ", " (the run-wide fields of a
/// report: depth sources, insertion modes).
fn distinct<'a>(names: impl Iterator<Item = &'a str>) -> String {
    let mut v: Vec<&str> = names.collect();
    v.sort_unstable();
    v.dedup();
    v.join(", ")
}

/// Gathers the results (in plan order) into the report: a function of the list only.
pub fn gather(opts: &ExperimentOptions, results: Vec<TrialResult>) -> ExperimentReport {
    let depth = distinct(results.iter().map(|r| {
        if r.metrics.depth_source.is_empty() {
            "unknown"
        } else {
            r.metrics.depth_source.as_str()
        }
    }));
    let info = RunInfo {
        trials: opts.trials,
        seed: opts.seed,
        depth,
        goal_advance_m: opts.goal_advance_m,
        time_limit_s: opts.time_limit_s,
        controllers: opts
            .controllers
            .iter()
            .map(|c| c.name.to_string())
            .collect(),
        insertion: distinct(results.iter().map(|r| r.insertion.as_str())),
        energy_scale_j: results.first().map_or(f64::NAN, |r| r.energy_scale_j),
        tasks: opts.tasks.clone(),
        scenario_files: opts
            .scenario_files
            .iter()
            .filter_map(|p| file_case_label(p))
            .collect(),
        anatomies: opts.anatomies,
        anatomy_tissue: distinct(
            results
                .iter()
                .filter(|r| r.anatomy.is_some())
                .map(|r| r.tissue_model.as_str()),
        ),
    };
    let files: Vec<String> = opts
        .scenario_files
        .iter()
        .filter_map(|p| file_case_label(p))
        .collect();
    let cells = aggregate(&results, &opts.tasks, &files, &opts.controllers);
    let (summaries, comparisons) = compare_controllers(&results, &opts.controllers, opts.seed);
    ExperimentReport {
        info,
        controllers: opts.controllers.clone(),
        cells,
        summaries,
        comparisons,
        trials: results,
    }
}

/// Wall-clock figures of a run (`timing.json`; not deterministic).
#[derive(Debug, Clone, Serialize)]
pub struct Timing {
    /// Worker threads.
    pub jobs: usize,
    /// Trials run.
    pub trials: usize,
    /// Wall time of the whole experiment, s.
    pub wall_time_s: f64,
    /// Mean wall time of one trial on one worker, s (the cost per trial).
    pub mean_trial_wall_s: f64,
    /// Wall time of the whole experiment per trial, s (with `jobs` workers).
    pub experiment_wall_per_trial_s: f64,
    /// Mean simulated seconds per wall-clock second of a trial.
    pub mean_real_time_factor: f64,
    /// Per trial: label and wall time, s.
    pub per_trial: Vec<(String, f64)>,
}

/// Runs the experiment and writes its outputs into `opts.out`.
pub fn run(opts: &ExperimentOptions) -> Result<ExperimentReport> {
    let specs = plan(opts)?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    let t0 = Instant::now();
    let total = specs.len();
    let jobs = opts.jobs.clamp(1, total.max(1));
    let queue = Arc::new(Mutex::new(
        specs.iter().cloned().enumerate().collect::<VecDeque<_>>(),
    ));
    let (tx, rx) = mpsc::channel::<(usize, TrialResult)>();
    let mp = indicatif::MultiProgress::with_draw_target(if opts.progress {
        indicatif::ProgressDrawTarget::stderr()
    } else {
        indicatif::ProgressDrawTarget::hidden()
    });
    let overall = mp.add(indicatif::ProgressBar::new(total as u64));
    overall.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix:.bold} [{bar:30}] {pos}/{len} trials, {elapsed_precise} elapsed, eta {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    overall.set_prefix("experiment");
    let mut handles = Vec::new();
    for w in 0..jobs {
        let queue = queue.clone();
        let tx = tx.clone();
        let dir = opts.scenario_dir.clone();
        let out = opts.out.clone();
        let bar = mp.add(indicatif::ProgressBar::new_spinner());
        bar.set_style(
            indicatif::ProgressStyle::with_template("  job {prefix}: {spinner} {msg} ({elapsed})")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        bar.set_prefix(w.to_string());
        bar.enable_steady_tick(Duration::from_millis(500));
        handles.push(
            std::thread::Builder::new()
                .name(format!("trial-worker-{w}"))
                .spawn(move || loop {
                    let next = queue.lock().map(|mut q| q.pop_front()).unwrap_or(None);
                    let Some((i, spec)) = next else {
                        bar.finish_with_message("done");
                        break;
                    };
                    bar.reset_elapsed();
                    bar.set_message(format!("{} running", spec.label()));
                    let r = run_trial(&spec, &dir, Some(&out));
                    if tx.send((i, r)).is_err() {
                        break;
                    }
                })?,
        );
    }
    drop(tx);
    let mut results: Vec<Option<TrialResult>> = vec![None; total];
    for (i, r) in rx {
        let m = &r.metrics;
        let line = match &r.error {
            Some(e) => format!("{}: ERROR {e}", specs[i].label()),
            None => format!(
                "{}: {} T_in {:.1} s, L_et {:.0} mm, ||e|| {:.3} mm, peak force {:.2} N, progress {:.3}/{:.3} m, wall {:.0} s ({})",
                specs[i].label(),
                if m.success { "ok" } else { "FAILED" },
                m.t_in_s,
                m.l_et_mm,
                m.e_mm.mean,
                r.clinical.peak_force_n,
                m.progress_m,
                m.goal_m,
                m.wall_time_s,
                m.reason
            ),
        };
        if overall.is_hidden() {
            if opts.progress {
                eprintln!("[{}/{total}] {line}", overall.position() + 1);
            }
        } else {
            overall.println(line);
        }
        overall.inc(1);
        results[i] = Some(r);
    }
    for h in handles {
        let _ = h.join();
    }
    overall.finish();
    let results: Vec<TrialResult> = results.into_iter().flatten().collect();
    if results.len() != total {
        bail!(
            "{} of {total} trials returned no result",
            total - results.len()
        );
    }
    let timing = timing_of(&specs, &results, jobs, t0.elapsed().as_secs_f64());
    let report = gather(opts, results);
    write_outputs(&opts.out, &report)?;
    let p = opts.out.join("timing.json");
    std::fs::write(&p, serde_json::to_string_pretty(&timing)?)
        .with_context(|| format!("writing {}", p.display()))?;
    Ok(report)
}

/// The wall-clock figures of an experiment whose `results` (in plan order) `jobs` workers
/// produced in `wall` seconds (`timing.json`, kept apart from the deterministic outputs).
fn timing_of(specs: &[TrialSpec], results: &[TrialResult], jobs: usize, wall: f64) -> Timing {
    let total = results.len();
    let per_trial: Vec<(String, f64)> = specs
        .iter()
        .zip(results)
        .map(|(s, r)| (s.label(), r.metrics.wall_time_s))
        .collect();
    let rtf: Vec<f64> = results
        .iter()
        .map(|r| r.metrics.real_time_factor)
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    Timing {
        jobs,
        trials: total,
        wall_time_s: wall,
        mean_trial_wall_s: per_trial.iter().map(|p| p.1).sum::<f64>() / total.max(1) as f64,
        experiment_wall_per_trial_s: wall / total.max(1) as f64,
        mean_real_time_factor: if rtf.is_empty() {
            f64::NAN
        } else {
            rtf.iter().sum::<f64>() / rtf.len() as f64
        },
        per_trial,
    }
}

/// `results.json`: the report without the runs' wall-clock fields.
pub fn results_json(report: &ExperimentReport) -> Result<String> {
    let mut v = serde_json::to_value(report)?;
    if let Some(trials) = v.get_mut("trials").and_then(|t| t.as_array_mut()) {
        for t in trials {
            if let Some(m) = t.get_mut("metrics").and_then(|m| m.as_object_mut()) {
                m.remove("wall_time_s");
                m.remove("real_time_factor");
            }
        }
    }
    Ok(serde_json::to_string_pretty(&v)?)
}

/// Writes table.md, results.csv, results.json, stats.csv and the plots (boxplots.png,
/// difficulty.png when anatomies ran, fig7.png when a paper task ran).
pub fn write_outputs(out: &Path, report: &ExperimentReport) -> Result<()> {
    let w = |name: &str, text: &str| {
        std::fs::write(out.join(name), text)
            .with_context(|| format!("writing {}", out.join(name).display()))
    };
    w("table.md", &render_table(report))?;
    let mut csv = String::from(CSV_HEADER);
    csv.push('\n');
    for r in &report.trials {
        csv.push_str(&csv_row(r));
        csv.push('\n');
    }
    w("results.csv", &csv)?;
    w("results.json", &results_json(report)?)?;
    let mut st = String::from("metric,a,b,n,mean_diff,ci_low,ci_high,wilcoxon_statistic,p_value,wilcoxon_method,p_holm,min_detectable\n");
    for c in &report.comparisons {
        let _ = writeln!(
            st,
            "{},{},{},{},{},{},{},{},{},{:?},{},{}",
            c.metric,
            c.a,
            c.b,
            c.n,
            c.mean_diff,
            c.ci_low,
            c.ci_high,
            c.wilcoxon.statistic,
            c.wilcoxon.p_value,
            c.wilcoxon.method,
            c.p_holm,
            c.min_detectable
        );
    }
    w("stats.csv", &st)?;
    let (pop, _) = stats_population(&report.trials);
    let panels: Vec<crate::plots::BoxPanel> = METRICS
        .iter()
        .map(|(name, unit, _, f)| crate::plots::BoxPanel {
            title: name.to_string(),
            unit: unit.to_string(),
            groups: report
                .controllers
                .iter()
                .map(|c| {
                    (
                        c.name.to_string(),
                        pop.iter()
                            .filter(|r| r.controller == c.name)
                            .map(|r| (*f)(r))
                            .collect(),
                    )
                })
                .collect(),
        })
        .collect();
    crate::plots::boxplots(&out.join("boxplots.png"), &panels)?;
    if report.trials.iter().any(|r| r.anatomy.is_some()) {
        let groups: Vec<(String, Vec<(f64, bool)>)> = report
            .controllers
            .iter()
            .map(|c| {
                (
                    c.name.to_string(),
                    report
                        .trials
                        .iter()
                        .filter(|r| r.controller == c.name && r.anatomy.is_some())
                        .map(|r| (r.difficulty(), r.success()))
                        .collect(),
                )
            })
            .collect();
        crate::plots::difficulty(&out.join("difficulty.png"), &groups)?;
    }
    // Fig. 7: the first trial of each task with planning and visual-mpc (as the paper plots
    // one trial).
    let mut tasks: Vec<u32> = report.trials.iter().filter_map(|r| r.task).collect();
    tasks.sort_unstable();
    tasks.dedup();
    if !tasks.is_empty() {
        let rows: Vec<crate::plots::Fig7Row> = tasks
            .iter()
            .map(|&task| {
                let pick = |m: &str| {
                    report
                        .trials
                        .iter()
                        .filter(|r| r.task == Some(task) && r.controller == m)
                        .min_by_key(|r| r.trial)
                        .and_then(|r| r.series.clone())
                };
                crate::plots::Fig7Row {
                    task,
                    planning: pick(Controller::PLANNING.name),
                    no_planning: pick(Controller::VISUAL_MPC.name),
                }
            })
            .collect();
        crate::plots::fig7(&out.join("fig7.png"), &rows)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use endotwin_sim::config::PhantomConfig;

    fn trial(
        task: u32,
        c: Controller,
        k: usize,
        success: bool,
        t_in: f64,
        e: f64,
        eb: f64,
    ) -> TrialResult {
        let mut m = Metrics {
            success,
            t_in_s: t_in,
            l_et_mm: 10.0 * t_in,
            reason: if success {
                "goal".into()
            } else {
                "safety: contact".into()
            },
            ..Default::default()
        };
        m.e_mm.push(e, 0.1);
        m.e_norm.push(e / 1.2, 0.1);
        m.bending_energy_j.push(eb, 0.1);
        m.torsion_energy_j.push(eb / 10.0, 0.1);
        m.contact_force_n.push(1.0, 0.1);
        let z = Randomisation {
            seed: 1,
            initial_insertion_m: 0.15,
            initial_roll_rad: 0.0,
            wall_friction: 0.1,
            light_intensity: 1.0,
            light_specular: 0.3,
            tendon_slack_m: 3e-4,
        };
        let clinical = Clinical {
            reached_goal: success,
            l_et_mm: m.l_et_mm,
            image_error_mm: e,
            elastic_energy_mean_j: eb * 1.1,
            peak_force_n: 1.0,
            ..Default::default()
        };
        TrialResult {
            case: format!("task{task}"),
            task: Some(task),
            anatomy: None,
            controller: c.name.into(),
            insertion: "optimised".into(),
            tissue_model: "rigid".into(),
            energy_scale_j: 1e-3,
            trial: k,
            randomisation: z,
            metrics: m,
            clinical,
            error: None,
            series: None,
        }
    }

    #[test]
    fn mean_std_is_the_sample_statistic() {
        let s = MeanStd::of([1.0, 2.0, 3.0, 4.0, f64::NAN]);
        assert_eq!(s.n, 4);
        assert!((s.mean - 2.5).abs() < 1e-12);
        assert!((s.std - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(MeanStd::of([]).fmt(2), "n/a");
        assert_eq!(MeanStd::of([2.0]).fmt(1), "2.0 ± 0.0");
    }

    #[test]
    fn controllers_parse_through_one_function() {
        let c = parse_controllers("planning,no-planning,velocity-law,visual-mpc").unwrap();
        assert_eq!(
            c.iter().map(|c| c.name).collect::<Vec<_>>(),
            vec!["planning", "visual-mpc", "velocity-law"]
        );
        assert_eq!(c[1].paper_row(), Some("no-planning"));
        assert_eq!(c[2].method, ControlMethod::VelocityLaw);
        let c = parse_controllers("blind,centroid").unwrap();
        assert_eq!(
            c.iter().map(|c| c.method).collect::<Vec<_>>(),
            vec![ControlMethod::Blind, ControlMethod::Centroid]
        );
        assert!(c.iter().all(|c| c.paper_row().is_none()));
        let e = parse_controllers("planning,pid").unwrap_err().to_string();
        assert!(
            e.contains("--controllers") && e.contains("unknown method `pid`"),
            "{e}"
        );
        assert!(parse_controllers("").is_err());
        let c = parse_controllers("planning+reduce, visual-mpc+reduce,planning").unwrap();
        assert_eq!(
            c,
            vec![
                Controller::PLANNING_REDUCE,
                Controller::VISUAL_MPC_REDUCE,
                Controller::PLANNING
            ]
        );
        assert_eq!(c[0].name, "planning+reduce");
        assert!(c[0].reduce && !c[2].reduce);
        assert_eq!(c[0].paper_row(), None);
        assert_eq!(c[2].paper_row(), Some("planning"));
        let mut s = Scenario::default();
        c[1].apply(&mut s);
        assert!(s.controller.reduction.enabled);
        assert_eq!(s.controller.method, ControlMethod::VisualMpc);
        c[2].apply(&mut s);
        assert!(!s.controller.reduction.enabled);
        assert!(parse_controllers("pid+reduce").is_err());
    }

    #[test]
    fn aggregation_uses_successes_and_the_table_compares_with_the_paper() {
        let (p, n) = (Controller::PLANNING, Controller::VISUAL_MPC);
        let r = vec![
            trial(1, p, 0, true, 100.0, 0.5, 0.010),
            trial(1, p, 1, true, 120.0, 0.7, 0.012),
            trial(1, p, 2, false, 600.0, 9.0, 0.5),
            trial(1, n, 0, true, 200.0, 1.0, 0.020),
            trial(1, n, 1, true, 220.0, 1.2, 0.022),
            trial(1, n, 2, true, 210.0, 1.1, 0.021),
            trial(3, p, 0, false, 50.0, 0.2, 0.001),
            trial(3, n, 0, false, 40.0, 0.3, 0.002),
        ];
        let cells = aggregate(&r, &[1, 3], &[], &[p, n]);
        assert_eq!(cells.len(), 4);
        let p1 = &cells[0];
        assert_eq!(
            (
                p1.task,
                p1.method.as_str(),
                p1.trials,
                p1.successes,
                p1.over_successes
            ),
            (Some(1), "planning", 3, 2, true)
        );
        assert!(
            (p1.t_in_s.mean - 110.0).abs() < 1e-9,
            "the failed trial is left out: {:?}",
            p1.t_in_s
        );
        assert!((p1.t_in_s.std - 200f64.sqrt()).abs() < 1e-9);
        assert_eq!(p1.failures, vec!["trial 2: safety: contact".to_string()]);
        let p3 = &cells[2];
        assert!(!p3.over_successes && p3.successes == 0 && p3.t_in_s.n == 1);
        let table = render_table_i(&cells);
        // The paper's figures sit beside the twin's; visual-mpc is the paper's no-planning row.
        assert!(table.contains("| 1 | planning | 2/3 | 110.0 ± 14.1 | 125 ± 11 | 1100.0 ± 141.4 | 1181.0 ± 153.1 | 0.600 ± 0.141 | 0.70 ± 0.29 |"), "{table}");
        assert!(
            table.contains("| 1 | visual-mpc | 3/3 | 210.0 ± 10.0 | 179 ± 26 |"),
            "{table}"
        );
        assert!(
            table.contains("| 3 | planning | 0/1 | 50.0 ± 0.0 † | 238 ± 17 |"),
            "{table}"
        );
        assert!(table.contains("- T_in: 110.0000 vs 210.0000 s (-47.6 %, t = -8.66): lower with planning: agrees with the paper."), "{table}");
        assert!(table.contains("**Task 3**") && table.contains("over failed runs"));
        assert!(
            table.contains(
                "- T_in: 50.0000 vs 40.0000 s (+25.0 %, t = NaN): not lower with planning"
            ),
            "{table}"
        );
        assert!(
            table.contains("Overall: planning was lower in 8 of 10"),
            "{table}"
        );
        // One CSV row per trial with every column.
        let cols = CSV_HEADER.split(',').count();
        for t in &r {
            assert_eq!(csv_row(t).split(',').count(), cols);
        }
    }

    #[test]
    fn paired_comparisons_rank_a_clearly_worse_controller_last() {
        // 20 paired trials: velocity-law fails 19 of 20 where the other two succeed.
        let (p, n, v) = (
            Controller::PLANNING,
            Controller::VISUAL_MPC,
            Controller::VELOCITY_LAW,
        );
        let mut r = Vec::new();
        for k in 0..20 {
            let kf = k as f64;
            r.push(trial(1, p, k, true, 100.0 + kf, 0.5, 0.010));
            r.push(trial(1, n, k, true, 101.0 + 1.5 * kf, 0.6, 0.011));
            r.push(trial(1, v, k, k == 0, 300.0 + kf, 2.0, 0.02));
        }
        let (sum, comps) = compare_controllers(&r, &[p, n, v], 1);
        let succ: Vec<&PairedComparison> = comps.iter().filter(|c| c.metric == "success").collect();
        assert_eq!(succ.len(), 3);
        let pv = succ
            .iter()
            .find(|c| c.a == "planning" && c.b == "velocity-law")
            .unwrap();
        assert_eq!(pv.n, 20);
        assert!((pv.mean_diff - 19.0 / 20.0).abs() < 1e-12);
        // 19 equal non-zero differences (ties) and a zero in 20 pairs: the normal approximation,
        // z = (190 - 95) / sqrt((19 20 39 - (19^3 - 19) / 2) / 24).
        assert_eq!(pv.wilcoxon.method, stats::WilcoxonMethod::Asymptotic);
        let z = 95.0 / ((19.0 * 20.0 * 39.0 - (6859.0 - 19.0) / 2.0) / 24.0f64).sqrt();
        assert!(
            (pv.wilcoxon.p_value - 2.0 * stats::normal_sf(z)).abs() < 1e-15,
            "{:?}",
            pv.wilcoxon
        );
        assert!(pv.p_holm >= pv.wilcoxon.p_value && pv.p_holm < 0.01);
        assert!(pv.ci_low > 0.8 && pv.ci_high <= 1.0, "{pv:?}");
        assert!(sum.iter().any(|m| m.metric == "success"
            && m.controller == "velocity-law"
            && (m.value.mean - 0.05).abs() < 1e-12));
        let text = benchmark_section(&r, &[p, n, v], &sum, &comps);
        assert!(
            text.contains(
                "- success (best first): planning 1.000, visual-mpc 1.000, velocity-law 0.050."
            ),
            "{text}"
        );
        assert!(
            text.contains(
                "`velocity-law` ranks last, and every difference to it has p_Holm < 0.01."
            ),
            "{text}"
        );
        assert!(
            text.contains("- t_in_s: planning - visual-mpc = "),
            "{text}"
        );
        assert!(
            text.contains("lower with planning, significant: agrees with the paper"),
            "{text}"
        );
        assert!(
            text.contains("| success | planning | velocity-law | 20 |"),
            "{text}"
        );
        assert!(
            text.contains("- loop_count: not measured for two controllers in this run."),
            "{text}"
        );
    }

    #[test]
    fn clinical_metrics_read_the_trace() {
        let header = twin_run::TRACE_HEADER;
        let n = header.split(',').count();
        let col = |name: &str| header.split(',').position(|h| h == name).unwrap();
        let row = |t_ms: u64, f: f64, roi: &str, cmd3: f64, mode: &str, ins: f64, prog: f64| {
            let mut v = vec![String::new(); n];
            v[col("t_ns")] = (t_ms * 1_000_000).to_string();
            v[col("max_contact_n")] = f.to_string();
            v[col("bending_j")] = "0.01".into();
            v[col("torsion_j")] = "0.002".into();
            v[col("roi_found")] = roi.into();
            v[col("cmd3_m_s")] = cmd3.to_string();
            v[col("supervisor_mode")] = mode.into();
            v[col("insertion_m")] = ins.to_string();
            v[col("progress_m")] = prog.to_string();
            v.join(",")
        };
        let trace = [
            header.to_string(),
            row(100, 1.0, "1", 0.01, "nominal", 0.10, 0.10),
            row(200, 6.0, "1", 0.01, "nominal", 0.11, 0.105),
            row(300, 11.0, "0", -0.005, "retract", 0.12, 0.11),
            row(400, 2.0, "0", 0.0, "hold", 0.13, 0.115),
            row(500, 2.0, "1", 0.01, "nominal", 0.14, 0.12),
        ]
        .join("\n");
        let mut m = Metrics {
            success: true,
            t_in_s: 0.5,
            l_et_mm: 30.0,
            ..Default::default()
        };
        m.contact_force_n.push(11.0, 0.1);
        let c = Clinical::from_run(&m, &trace, false).unwrap();
        assert!(c.reached_goal && c.caecal_intubation.is_none());
        assert!(
            (c.time_above_5n_s - 0.2).abs() < 1e-9 && (c.time_above_10n_s - 0.1).abs() < 1e-9,
            "{c:?}"
        );
        assert!((c.lumen_lost_s - 0.2).abs() < 1e-9);
        assert_eq!((c.retractions, c.supervisor_stops), (1, 1));
        assert!(
            (c.insertion_efficiency - 0.5).abs() < 1e-9,
            "{}",
            c.insertion_efficiency
        );
        assert!((c.elastic_energy_mean_j - 0.012).abs() < 1e-12 && c.peak_force_n == 11.0);
        assert!(c.loop_count.is_none());
        assert_eq!(
            Clinical::from_run(&m, &trace, true)
                .unwrap()
                .caecal_intubation,
            Some(true)
        );
    }

    #[test]
    fn randomisation_is_seeded_per_case_and_trial_not_per_controller() {
        let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"));
        let opts = ExperimentOptions {
            tasks: vec![1, 3],
            anatomies: 2,
            trials: 3,
            controllers: vec![Controller::PLANNING, Controller::VISUAL_MPC],
            scenario_dir: dir.to_path_buf(),
            goal_advance_m: Some(0.05),
            ..Default::default()
        };
        let a = plan(&opts).unwrap();
        let b = plan(&opts).unwrap();
        assert_eq!(a.len(), 4 * 3 * 2);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.randomisation, y.randomisation);
            assert_eq!(x.scenario, y.scenario);
        }
        // Every controller of a trial shares the draws; trials and cases differ.
        assert_eq!(a[0].randomisation, a[1].randomisation);
        assert_ne!(a[0].controller, a[1].controller);
        assert_ne!(a[0].randomisation, a[2].randomisation);
        assert_ne!(a[0].randomisation, a[6].randomisation);
        for t in &a {
            let z = &t.randomisation;
            assert!((0.05..0.2).contains(&z.wall_friction));
            assert!((1e-4..6e-4).contains(&z.tendon_slack_m));
            assert!(z.initial_roll_rad.abs() <= 15f64.to_radians() + 1e-12);
            assert_eq!(t.scenario.twin.physics.wall_friction, z.wall_friction);
            assert_eq!(
                t.scenario.goal.progress_m,
                Some(z.initial_insertion_m + 0.05)
            );
            assert!(!t.full_goal);
        }
        // The anatomies are generated phantoms with Task 3's scope, labelled and measured.
        let an: Vec<&TrialSpec> = a.iter().filter(|t| t.anatomy.is_some()).collect();
        assert_eq!(an.len(), 2 * 3 * 2);
        assert_eq!(an[0].case, "anatomy00");
        assert!(matches!(
            an[0].scenario.twin.phantom,
            PhantomConfig::Generated(_)
        ));
        assert_eq!(
            an[0].scenario.twin.endoscope.passive_length_m,
            a[6].scenario.twin.endoscope.passive_length_m
        );
        assert_ne!(an[0].scenario.twin.phantom, an[6].scenario.twin.phantom);
        assert_eq!(an[0].scenario.twin.tissue.model, WallModel::Rigid);
        // The scope starts at the anus with its tip in the straight anal canal (within the
        // start pose's +-10 mm), not 0.15 m in as in the tasks, where the straight shaft would
        // cross the wall of the anorectal bend.
        for t in &an {
            let g = Anatomy::generate(opts.seed, t.case[8..].parse().unwrap()).unwrap();
            let start = t.scenario.twin.endoscope.initial_insertion_m;
            assert!(
                start <= g.shape.anal_canal_straight_m + 0.005 + 1e-9,
                "{}: starts {start} m in, the canal is straight for {} m",
                t.case,
                g.shape.anal_canal_straight_m
            );
        }
        // On the compliant colon each anatomy carries its own segments, the tasks keep theirs.
        let soft = plan(&ExperimentOptions {
            anatomy_tissue: Some(WallModel::Compliant),
            ..opts.clone()
        })
        .unwrap();
        for (t, r) in soft.iter().zip(&a) {
            match &t.anatomy {
                Some(_) => {
                    let g = Anatomy::generate(opts.seed, t.case[8..].parse().unwrap()).unwrap();
                    assert_eq!(t.scenario.twin.tissue.model, WallModel::Compliant);
                    assert_eq!(t.scenario.twin.tissue.segments, g.tissue_segments());
                }
                None => assert_eq!(t.scenario, r.scenario),
            }
        }
        let other = plan(&ExperimentOptions {
            seed: 2,
            ..opts.clone()
        })
        .unwrap();
        assert_ne!(other[0].randomisation, a[0].randomisation);
        assert!(plan(&ExperimentOptions {
            tasks: vec![],
            anatomies: 0,
            ..opts.clone()
        })
        .is_err());
    }
}
