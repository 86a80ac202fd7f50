//! `endotwin depth-eval`: VDEN against the renderer's true depth on held-out views.
//!
//! For each task phantom (and the generated phantom held out of training,
//! `tools/vden/heldout_phantom.toml`), the camera flies the seeded flythrough of
//! [`endotwin_sim::dataset::centreline_poses`] with seeds that training never used
//! ([`EVAL_SEED`]) and the scenario's own lights and material (what the controller sees).
//! Apart from the tasks, the held-out anatomies: benchmark colons of a seed kept out of
//! training and of every choice ([`HELDOUT_ANATOMY_SEED`]), in Task 3's scene. Per frame:
//!
//! * deep-region IoU between the estimated and the true deepest-5 % sets
//!   ([`crate::metrics::deep_region_iou`]);
//! * AbsRel and delta < 1.25 of the estimate after least-squares scale-and-shift alignment to
//!   the true ray distance;
//! * the centroid error: the distance in pixels between the ROI centroid p found in the
//!   estimate and in the truth ([`roi::extract`]);
//! * the wall time of preprocessing + inference + ROI extraction, reported as frames per
//!   second end to end (rendering excluded).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use endotwin_controller::depth::DepthKind;
use endotwin_controller::vden::{VdenConfig, VdenEstimator};
use endotwin_controller::{roi, DepthEstimator, DepthMap};
use endotwin_sim::anatomy::Anatomy;
use endotwin_sim::config::WallModel;
use endotwin_sim::phantom::Phantom;
use endotwin_sim::render::Renderer;
use endotwin_sim::rng::SimRng;
use serde::Serialize;

use crate::metrics::deep_region_iou;
use crate::scenario::Scenario;

/// Seed of the evaluation poses and sensor noise (training used 101 and 102, the Python
/// held-out sets 901 and 902).
pub const EVAL_SEED: u64 = 7001;

/// Seed of the held-out anatomies ([`Anatomy::generate`]): never rendered for training nor used
/// for any choice of the model or its training (training anatomies, if any, come from other
/// seeds; `tools/vden/regenerate.sh`).
pub const HELDOUT_ANATOMY_SEED: u64 = 9001;
/// Held-out anatomies evaluated by default.
pub const HELDOUT_ANATOMIES: usize = 8;
/// Deep-region IoU goal on the held-out anatomies (issue 18: >= 90 %, AbsRel <= 0.10).
pub const GOAL_HELDOUT_ANATOMY_IOU: f64 = 0.90;

/// Goals of the issue: IoU per task, AbsRel, frames per second on 2 cores.
pub const GOAL_IOU: f64 = 0.92;
/// AbsRel goal.
pub const GOAL_ABS_REL: f64 = 0.10;
/// End-to-end frames-per-second goal.
pub const GOAL_FPS: f64 = 30.0;

/// Resolves a path from a scenario: absolute as is; else the first that exists of the current
/// directory, the scenario's folder and the data root ([`crate::data::root`]: the repository,
/// or an installed package's copy); else the current directory's.
pub fn resolve(path: &Path, base_dir: &Path) -> PathBuf {
    if path.is_absolute() {
        return path.to_path_buf();
    }
    let repo = crate::data::root();
    [PathBuf::from("."), base_dir.to_path_buf(), repo]
        .iter()
        .map(|d| d.join(path))
        .find(|p| p.exists())
        .unwrap_or_else(|| path.to_path_buf())
}

/// The VDEN config of a scenario's `[depth]` section (library from `ORT_DYLIB_PATH`).
pub fn vden_config(s: &Scenario, base_dir: &Path) -> VdenConfig {
    VdenConfig {
        intra_threads: s.depth.threads.max(1) as usize,
        ..VdenConfig::new(resolve(&s.depth.model, base_dir))
    }
}

/// Options of a depth evaluation.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Frames per task.
    pub frames: usize,
    /// The model (default: the scenarios' `depth.model`).
    pub model: Option<PathBuf>,
    /// ONNX Runtime intra-op threads.
    pub threads: usize,
    /// Held-out anatomies (of [`HELDOUT_ANATOMY_SEED`]); `frames` views are spread over them.
    pub anatomies: usize,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            frames: 200,
            model: None,
            threads: 2,
            anatomies: HELDOUT_ANATOMIES,
        }
    }
}

/// The figures of one task.
#[derive(Debug, Clone, Serialize)]
pub struct TaskEval {
    /// Task name (`task1`, ..., `heldout_phantom`).
    pub task: String,
    /// The phantom's name.
    pub phantom: String,
    /// Whether the phantom was in the training data.
    pub phantom_seen_in_training: bool,
    /// Frames evaluated.
    pub frames: usize,
    /// Mean deep-region IoU.
    pub deep_iou: f64,
    /// Smallest per-frame deep-region IoU.
    pub deep_iou_min: f64,
    /// Mean AbsRel after scale-and-shift alignment.
    pub abs_rel: f64,
    /// Mean fraction of pixels with max(d/d*, d*/d) < 1.25 after alignment.
    pub delta_1_25: f64,
    /// Mean centroid error (pixels) over frames where both ROIs were found.
    pub centroid_error_px: f64,
    /// 95th percentile of the centroid error (pixels).
    pub centroid_error_px_p95: f64,
    /// Frames where the estimate found a lumen but the truth did not, or the reverse.
    pub roi_found_mismatch: usize,
    /// Frames per second of preprocess + inference + ROI.
    pub fps: f64,
    /// Mean milliseconds per frame of preprocess + inference.
    pub depth_ms: f64,
    /// Mean milliseconds per frame of ROI extraction.
    pub roi_ms: f64,
}

/// The whole evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct DepthEval {
    /// The depth source (`vden`).
    pub depth_source: String,
    /// The model file.
    pub model: PathBuf,
    /// ONNX Runtime intra-op threads.
    pub threads: usize,
    /// Pose/noise seed.
    pub seed: u64,
    /// Per task.
    pub tasks: Vec<TaskEval>,
    /// The held-out anatomies, reported apart from the tasks (absent with `anatomies` 0).
    pub heldout_anatomies: Option<TaskEval>,
    /// Goals (IoU per task, AbsRel, FPS).
    pub goals: serde_json::Value,
    /// Whether every goal was met.
    pub goals_met: bool,
}

/// Least-squares scale and shift of `est` onto `truth` over pixels where both are finite;
/// returns (AbsRel, delta < 1.25).
pub fn aligned_errors(est: &[f32], truth: &[f32]) -> Option<(f64, f64)> {
    let pairs: Vec<(f64, f64)> = est
        .iter()
        .zip(truth)
        .filter(|(e, t)| e.is_finite() && t.is_finite() && **t > 0.0)
        .map(|(e, t)| (*e as f64, *t as f64))
        .collect();
    if pairs.len() < 2 {
        return None;
    }
    let n = pairs.len() as f64;
    let (sx, sy) = pairs
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
    let (sxx, sxy) = pairs
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x * x, b + x * y));
    let det = n * sxx - sx * sx;
    let (s, t) = if det.abs() > 1e-12 {
        let s = (n * sxy - sx * sy) / det;
        (s, (sy - s * sx) / n)
    } else {
        (0.0, sy / n)
    };
    let (mut absrel, mut good) = (0.0, 0usize);
    for (x, y) in &pairs {
        let a = (s * x + t).max(1e-6);
        absrel += (a - y).abs() / y;
        if (a / y).max(y / a) < 1.25 {
            good += 1;
        }
    }
    Some((absrel / n, good as f64 / n))
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Per-frame figures gathered over one or more phantoms.
#[derive(Default)]
struct Frames {
    ious: Vec<f64>,
    absrels: Vec<f64>,
    deltas: Vec<f64>,
    cerr: Vec<f64>,
    depth_s: f64,
    roi_s: f64,
    mismatch: usize,
    n: usize,
}

impl Frames {
    /// Renders `frames` seeded views of one scenario's phantom (pose stream `pose_stream` of
    /// [`EVAL_SEED`]) and adds `est`'s figures on them.
    fn add_phantom(
        &mut self,
        label: &str,
        s: &Scenario,
        base_dir: &Path,
        est: &mut dyn DepthEstimator,
        frames: usize,
        pose_stream: &str,
    ) -> Result<String> {
        let phantom = Phantom::from_config(&s.twin.phantom, base_dir)
            .with_context(|| format!("loading the phantom of {label}"))?;
        let root = SimRng::new(EVAL_SEED);
        let mut pose_rng = root.fork(pose_stream);
        let mut noise_rng = root.fork("camera.noise");
        let poses = endotwin_sim::dataset::centreline_poses(&phantom, frames, Some(&mut pose_rng))?;
        let mut renderer = Renderer::new(&phantom, &s.twin.camera, &s.twin.lights)?;
        let params = &s.controller.roi;
        let period_ns = endotwin_hal::Stamp::ns_from_seconds(1.0 / s.twin.camera.fps.max(1e-6));
        for (i, pose) in poses.iter().enumerate() {
            let f = renderer.render(
                &pose.world_from_camera,
                endotwin_hal::Stamp::new(i as u64 * period_ns, i as u64),
                &mut noise_rng,
            )?;
            let t0 = Instant::now();
            let d = est
                .estimate(&f.frame)
                .with_context(|| format!("{label} frame {i}"))?;
            let t1 = Instant::now();
            let roi_est = roi::extract(&d, params, None);
            let t2 = Instant::now();
            self.depth_s += (t1 - t0).as_secs_f64();
            self.roi_s += (t2 - t1).as_secs_f64();
            if let Some(iou) = deep_region_iou(&d, &f.depth_m, params.deep_fraction) {
                self.ious.push(iou);
            }
            if let Some((a, dl)) = aligned_errors(&d.values, &f.depth_m) {
                self.absrels.push(a);
                self.deltas.push(dl);
            }
            let truth = DepthMap {
                width: f.frame.width,
                height: f.frame.height,
                values: f.depth_m.clone(),
                kind: DepthKind::MetricRay,
            };
            let roi_true = roi::extract(&truth, params, None);
            match (&roi_est, &roi_true) {
                (Some(a), Some(b)) => self.cerr.push(
                    ((a.centroid[0] - b.centroid[0]).powi(2)
                        + (a.centroid[1] - b.centroid[1]).powi(2))
                    .sqrt(),
                ),
                (None, None) => {}
                _ => self.mismatch += 1,
            }
        }
        self.n += poses.len();
        Ok(phantom.name.clone())
    }

    fn finish(self, task: &str, phantom: String, seen: bool) -> TaskEval {
        let n = self.n;
        TaskEval {
            task: task.into(),
            phantom,
            phantom_seen_in_training: seen,
            frames: n,
            deep_iou: mean(&self.ious),
            deep_iou_min: self.ious.iter().copied().fold(f64::INFINITY, f64::min),
            abs_rel: mean(&self.absrels),
            delta_1_25: mean(&self.deltas),
            centroid_error_px: mean(&self.cerr),
            centroid_error_px_p95: percentile(&mut self.cerr.clone(), 0.95),
            roi_found_mismatch: self.mismatch,
            fps: n as f64 / (self.depth_s + self.roi_s).max(1e-12),
            depth_ms: 1e3 * self.depth_s / n.max(1) as f64,
            roi_ms: 1e3 * self.roi_s / n.max(1) as f64,
        }
    }
}

/// Evaluates `est` on one scenario's phantom.
pub fn eval_task(
    task: &str,
    seen: bool,
    s: &Scenario,
    base_dir: &Path,
    est: &mut dyn DepthEstimator,
    opts: &EvalOptions,
) -> Result<TaskEval> {
    let mut f = Frames::default();
    let name = f.add_phantom(task, s, base_dir, est, opts.frames, "depth_eval.poses")?;
    Ok(f.finish(task, name, seen))
}

/// Evaluates `est` on the held-out anatomies: anatomies `0..count` of
/// [`HELDOUT_ANATOMY_SEED`] on Task 3's camera, lights and material (the benchmark's scenes,
/// `anatomy_scenario::anatomy_scenario`, rigid wall), `frames` views in all spread over them.
pub fn eval_heldout_anatomies(
    scenario_dir: &Path,
    count: usize,
    est: &mut dyn DepthEstimator,
    frames: usize,
) -> Result<TaskEval> {
    let mut f = Frames::default();
    let per = frames.div_ceil(count.max(1)).max(1);
    for k in 0..count {
        let a = Anatomy::generate(HELDOUT_ANATOMY_SEED, k)?;
        let s =
            crate::anatomy_scenario::anatomy_scenario(&a, scenario_dir, Some(WallModel::Rigid))?;
        f.add_phantom(
            &format!("held-out anatomy {k}"),
            &s,
            scenario_dir,
            est,
            per,
            &format!("depth_eval.anatomy{k}.poses"),
        )?;
    }
    Ok(f.finish(
        "heldout_anatomies",
        format!("anatomies 0..{count} of seed {HELDOUT_ANATOMY_SEED}"),
        false,
    ))
}

/// The scenario files of the evaluation: (task, file, phantom seen in training).
fn task_files() -> Vec<(&'static str, PathBuf, bool)> {
    let base = resolve(Path::new("scenarios"), Path::new("."));
    let tools = resolve(Path::new("tools/vden"), Path::new("."));
    vec![
        ("task1", base.join("task1.toml"), true),
        ("task2", base.join("task2.toml"), true),
        ("task3", base.join("task3.toml"), true),
        ("heldout_phantom", tools.join("heldout_phantom.toml"), false),
    ]
}

/// Runs the whole evaluation.
pub fn run(opts: &EvalOptions) -> Result<DepthEval> {
    let files = task_files();
    let first = Scenario::load(&files[0].1)?;
    let base0 = files[0].1.parent().unwrap_or(Path::new(".")).to_path_buf();
    let mut cfg = vden_config(&first, &base0);
    if let Some(m) = &opts.model {
        cfg.model = m.clone();
    }
    cfg.intra_threads = opts.threads.max(1);
    let mut est = VdenEstimator::load(&cfg)?;
    let mut tasks = Vec::new();
    for (task, file, seen) in &files {
        let s = Scenario::load(file)?;
        let base = file.parent().unwrap_or(Path::new(".")).to_path_buf();
        tasks.push(eval_task(task, *seen, &s, &base, &mut est, opts)?);
    }
    let heldout_anatomies = if opts.anatomies > 0 {
        let dir = files[0].1.parent().unwrap_or(Path::new(".")).to_path_buf();
        Some(eval_heldout_anatomies(
            &dir,
            opts.anatomies,
            &mut est,
            opts.frames,
        )?)
    } else {
        None
    };
    let goals_met = tasks
        .iter()
        .all(|t| t.deep_iou >= GOAL_IOU && t.abs_rel <= GOAL_ABS_REL && t.fps >= GOAL_FPS)
        && heldout_anatomies.as_ref().is_none_or(|t| {
            t.deep_iou >= GOAL_HELDOUT_ANATOMY_IOU && t.abs_rel <= GOAL_ABS_REL && t.fps >= GOAL_FPS
        });
    Ok(DepthEval {
        depth_source: est.name().to_string(),
        model: cfg.model.clone(),
        threads: cfg.intra_threads,
        seed: EVAL_SEED,
        tasks,
        heldout_anatomies,
        goals: serde_json::json!({ "deep_iou_min_per_task": GOAL_IOU, "deep_iou_min_heldout_anatomies": GOAL_HELDOUT_ANATOMY_IOU, "abs_rel_max": GOAL_ABS_REL, "fps_min": GOAL_FPS }),
        goals_met,
    })
}

impl DepthEval {
    /// A human-readable table.
    pub fn summary(&self) -> String {
        let mut out = format!(
            "depth source {} ({}), {} ORT thread(s), seed {}\n",
            self.depth_source,
            self.model.display(),
            self.threads,
            self.seed
        );
        out.push_str(
            "task             seen  frames  IoU     IoUmin  AbsRel  d<1.25  cerr_px  p95_px  FPS\n",
        );
        for t in self.tasks.iter().chain(&self.heldout_anatomies) {
            out.push_str(&format!(
                "{:<16} {:<5} {:>6}  {:>5.1}%  {:>5.1}%  {:.3}   {:.3}   {:>6.2}   {:>6.2}  {:>5.1}\n",
                t.task,
                if t.phantom_seen_in_training { "yes" } else { "no" },
                t.frames,
                100.0 * t.deep_iou,
                100.0 * t.deep_iou_min,
                t.abs_rel,
                t.delta_1_25,
                t.centroid_error_px,
                t.centroid_error_px_p95,
                t.fps
            ));
        }
        out.push_str(&format!(
            "goals (IoU >= {:.0} % every task, >= {:.0} % on the held-out anatomies, AbsRel <= {:.2}, >= {:.0} FPS): {}\n",
            100.0 * GOAL_IOU,
            100.0 * GOAL_HELDOUT_ANATOMY_IOU,
            GOAL_ABS_REL,
            GOAL_FPS,
            if self.goals_met { "met" } else { "NOT met" }
        ));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_removes_scale_and_shift() {
        let truth: Vec<f32> = (1..50).map(|i| i as f32 * 0.01).collect();
        let est: Vec<f32> = truth.iter().map(|t| 3.0 * t + 7.0).collect();
        let (a, d) = aligned_errors(&est, &truth).unwrap();
        assert!(a < 1e-4, "{a}");
        assert_eq!(d, 1.0);
        let flat = vec![1.0f32; truth.len()];
        let (a, _) = aligned_errors(&flat, &truth).unwrap();
        assert!(a > 0.1);
    }
}
