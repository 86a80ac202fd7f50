//! `endotwin._endotwin`: the Python extension module. A thin binding over the root library:
//! [`endotwin::env`] (the steppable twin and the paper's controller as a policy) and the
//! per-trial entry points of [`endotwin::experiment`]. Every rule (reward, termination,
//! clipping, randomisation) lives in Rust; the Python package only shapes the results for
//! Gymnasium and Ray.

use std::path::PathBuf;

use endotwin::env::{EnvOptions, NavigatorPolicy, RewardConfig, StepOutput, TwinEnv};
use endotwin::experiment::{self, ExperimentOptions};
use endotwin::scenario::DepthSource;
use endotwin_controller::Method;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

/// Every error crosses into Python as a `ValueError` carrying the whole anyhow chain (the
/// file, field or device it names).
fn value_err(e: anyhow::Error) -> PyErr {
    PyValueError::new_err(format!("{e:#}"))
}

fn method(name: Option<&str>) -> PyResult<Option<Method>> {
    name.map(|m| {
        m.parse::<Method>()
            .map_err(|e| PyValueError::new_err(format!("method: {e}")))
    })
    .transpose()
}

fn depth(name: Option<&str>) -> PyResult<Option<DepthSource>> {
    name.map(|d| match d {
        "vden" => Ok(DepthSource::Vden),
        "oracle" => Ok(DepthSource::Oracle),
        "shading" => Ok(DepthSource::Shading),
        other => Err(PyValueError::new_err(format!(
            "depth: unknown source `{other}` (vden, oracle or shading)"
        ))),
    })
    .transpose()
}

/// A JSON object (from Python's `json.dumps`) as a TOML table, for scenario overrides.
fn overrides_table(json: Option<&str>) -> PyResult<Option<toml::Table>> {
    let Some(json) = json else { return Ok(None) };
    let v: serde_json::Value =
        serde_json::from_str(json).map_err(|e| PyValueError::new_err(format!("overrides: {e}")))?;
    if !v.is_object() {
        return Err(PyValueError::new_err(
            "overrides: must be a dict of scenario sections",
        ));
    }
    match toml::Value::try_from(v) {
        Ok(toml::Value::Table(t)) => Ok(Some(t)),
        Ok(_) => Err(PyValueError::new_err(
            "overrides: must be a dict of scenario sections",
        )),
        Err(e) => Err(PyValueError::new_err(format!(
            "overrides: not representable in a scenario: {e}"
        ))),
    }
}

fn f32_bytes<'py>(py: Python<'py>, v: impl Iterator<Item = f32>) -> Bound<'py, PyBytes> {
    let buf: Vec<u8> = v.flat_map(f32::to_le_bytes).collect();
    PyBytes::new(py, &buf)
}

fn output<'py>(py: Python<'py>, o: &StepOutput) -> PyResult<Bound<'py, PyDict>> {
    let obs = PyDict::new(py);
    let ob = &o.observation;
    obs.set_item("t_ns", ob.t_ns)?;
    obs.set_item("image", ob.image.as_ref().map(|i| PyBytes::new(py, i)))?;
    obs.set_item("image_fresh", ob.image_fresh)?;
    obs.set_item(
        "true_depth",
        ob.true_depth_m
            .as_ref()
            .map(|d| f32_bytes(py, d.iter().copied())),
    )?;
    obs.set_item(
        "shape",
        f32_bytes(
            py,
            ob.shape_points_m.iter().flat_map(|p| p.map(|x| x as f32)),
        ),
    )?;
    obs.set_item("shape_degraded", ob.shape_degraded)?;
    obs.set_item("shape_energy_j", ob.shape_energy_j)?;
    let m: Vec<f64> = ob
        .motor_position
        .iter()
        .chain(ob.motor_velocity.iter())
        .copied()
        .collect();
    obs.set_item("motors", m)?;
    let t = &o.truth;
    let truth = PyDict::new(py);
    truth.set_item("progress_m", t.progress_m)?;
    truth.set_item("goal_m", t.goal_m)?;
    truth.set_item("insertion_m", t.insertion_m)?;
    truth.set_item("tip_m", t.tip_m.to_vec())?;
    truth.set_item("max_contact_n", t.max_contact_n)?;
    truth.set_item("sustained_contact_n", t.sustained_contact_n)?;
    truth.set_item("max_penetration_m", t.max_penetration_m)?;
    truth.set_item("bending_j", t.bending_j)?;
    truth.set_item("torsion_j", t.torsion_j)?;
    truth.set_item("q", t.q.to_vec())?;
    let reward = PyDict::new(py);
    reward.set_item("total", o.reward.total)?;
    reward.set_item("progress", o.reward.progress)?;
    reward.set_item("force", o.reward.force)?;
    reward.set_item("energy", o.reward.energy)?;
    let out = PyDict::new(py);
    out.set_item("observation", obs)?;
    out.set_item("truth", truth)?;
    out.set_item("reward", reward)?;
    out.set_item("terminated", o.terminated)?;
    out.set_item("truncated", o.truncated)?;
    out.set_item("success", o.success)?;
    out.set_item("reason", &o.reason)?;
    out.set_item("command", o.command.to_vec())?;
    Ok(out)
}

/// The steppable twin of one scenario (`endotwin.env.EndotwinEnv` wraps it for Gymnasium).
#[pyclass(unsendable, module = "endotwin._endotwin")]
struct Twin {
    env: TwinEnv,
}

#[pymethods]
impl Twin {
    /// `scenario`: a TOML file or `task1`..`task3`; `overrides`: a JSON object merged over it;
    /// `reward`: (progress_per_m, force_per_n_s, energy_per_j_s).
    #[new]
    #[pyo3(signature = (scenario, seed=1, method=None, depth=None, physics_only=false, true_depth=false, goal_advance_m=None, time_limit_s=None, reward=None, overrides=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        scenario: &str,
        seed: u64,
        method: Option<&str>,
        depth: Option<&str>,
        physics_only: bool,
        true_depth: bool,
        goal_advance_m: Option<f64>,
        time_limit_s: Option<f64>,
        reward: Option<(f64, f64, f64)>,
        overrides: Option<&str>,
    ) -> PyResult<Self> {
        let (s, dir) = endotwin::env::load_scenario(scenario, overrides_table(overrides)?.as_ref())
            .map_err(value_err)?;
        let reward = reward
            .map(|(p, f, e)| RewardConfig {
                progress_per_m: p,
                force_per_n_s: f,
                energy_per_j_s: e,
            })
            .unwrap_or_default();
        let opts = EnvOptions {
            physics_only,
            true_depth,
            method: self::method(method)?,
            depth: self::depth(depth)?,
            goal_advance_m,
            time_limit_s,
            reward,
        };
        Ok(Self {
            env: TwinEnv::new(s, &dir, seed, opts).map_err(value_err)?,
        })
    }

    /// Starts an episode (with scenario seed `seed`, or the env's next one).
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<Bound<'py, PyDict>> {
        let o = self.env.reset(seed).map_err(value_err)?;
        output(py, &o)
    }

    /// One control period with a normalised action (3 values).
    fn step<'py>(&mut self, py: Python<'py>, action: Vec<f64>) -> PyResult<Bound<'py, PyDict>> {
        let o = self.env.step(&action).map_err(value_err)?;
        output(py, &o)
    }

    /// (width, height) of the camera image.
    #[getter]
    fn image_size(&self) -> (u32, u32) {
        self.env.image_size()
    }

    /// Nodes of the FBG shape reconstruction.
    #[getter]
    fn shape_nodes(&self) -> usize {
        self.env.shape_nodes()
    }

    /// The motors' speed limits (a normalised action of 1), SI.
    #[getter]
    fn velocity_max(&self) -> Vec<f64> {
        self.env.limits().velocity_max.to_vec()
    }

    /// The motors' position limits (min, max), SI.
    #[getter]
    fn position_limits(&self) -> (Vec<f64>, Vec<f64>) {
        let l = self.env.limits();
        (l.position_min.to_vec(), l.position_max.to_vec())
    }

    /// The control period, s.
    #[getter]
    fn period_s(&self) -> f64 {
        self.env.period_ns() as f64 * 1e-9
    }

    /// The camera rate, frames per second.
    #[getter]
    fn fps(&self) -> f64 {
        self.env.scenario().twin.camera.fps
    }

    /// The current episode's scenario, as TOML.
    #[getter]
    fn scenario_toml(&self) -> String {
        self.env.scenario().to_toml()
    }
}

/// The paper's controller (navigator + safety supervisor) as a policy over a [`Twin`].
#[pyclass(unsendable, module = "endotwin._endotwin")]
struct Navigator {
    policy: NavigatorPolicy,
}

#[pymethods]
impl Navigator {
    /// `method`: `planning` or `no-planning` (default: the scenario's).
    #[new]
    #[pyo3(signature = (method=None))]
    fn new(method: Option<&str>) -> PyResult<Self> {
        Ok(Self {
            policy: NavigatorPolicy::new(self::method(method)?),
        })
    }

    /// The normalised action for the twin's latest sensor frame.
    fn act(&mut self, twin: PyRef<'_, Twin>) -> PyResult<Vec<f64>> {
        Ok(self.policy.act(&twin.env).map_err(value_err)?.to_vec())
    }

    /// What the controller did in its last step.
    fn report<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = self.policy.report();
        let d = PyDict::new(py);
        d.set_item("law", &r.law)?;
        d.set_item("roi_found", r.roi_found)?;
        d.set_item("supervisor_mode", &r.supervisor_mode)?;
        d.set_item("halt_reason", r.halt_reason.clone())?;
        d.set_item("velocity", r.velocity.to_vec())?;
        Ok(d)
    }
}

/// Experiment options from keyword values (the `endotwin experiment` flags).
#[allow(clippy::too_many_arguments)]
fn experiment_options(
    out: PathBuf,
    tasks: Vec<u32>,
    trials: usize,
    methods: Vec<String>,
    seed: u64,
    depth: Option<&str>,
    goal_advance_m: Option<f64>,
    time_limit_s: Option<f64>,
    scenario_dir: Option<PathBuf>,
    jobs: usize,
    anatomies: usize,
    anatomy_tissue: Option<&str>,
    scenario_files: Vec<PathBuf>,
) -> PyResult<ExperimentOptions> {
    let controllers = methods
        .iter()
        .map(|m| {
            experiment::parse_controller(m)
                .map_err(|e| PyValueError::new_err(format!("methods: {e:#}")))
        })
        .collect::<PyResult<Vec<_>>>()?;
    let anatomy_tissue = match anatomy_tissue {
        None => None,
        Some("rigid") => Some(endotwin_sim::config::WallModel::Rigid),
        Some("compliant") => Some(endotwin_sim::config::WallModel::Compliant),
        Some(other) => {
            return Err(PyValueError::new_err(format!(
                "anatomy_tissue: `{other}` is not a wall model (rigid or compliant)"
            )))
        }
    };
    Ok(ExperimentOptions {
        tasks,
        anatomies,
        anatomy_tissue,
        scenario_files,
        trials,
        jobs: jobs.max(1),
        controllers,
        depth: self::depth(depth)?,
        seed,
        scenario_dir: scenario_dir.unwrap_or_else(endotwin::data::scenarios),
        out,
        goal_advance_m,
        time_limit_s,
        progress: false,
        ..ExperimentOptions::default()
    })
}

/// The labels of the planned trials (`task1-planning-0`, ...), in the experiment's order.
#[pyfunction]
#[pyo3(signature = (out, tasks, trials, methods, seed, depth=None, goal_advance_m=None, time_limit_s=None, scenario_dir=None, jobs=1, anatomies=0, anatomy_tissue=None, scenario_files=Vec::new()))]
#[allow(clippy::too_many_arguments)]
fn plan_trials(
    out: PathBuf,
    tasks: Vec<u32>,
    trials: usize,
    methods: Vec<String>,
    seed: u64,
    depth: Option<&str>,
    goal_advance_m: Option<f64>,
    time_limit_s: Option<f64>,
    scenario_dir: Option<PathBuf>,
    jobs: usize,
    anatomies: usize,
    anatomy_tissue: Option<&str>,
    scenario_files: Vec<PathBuf>,
) -> PyResult<Vec<String>> {
    let opts = experiment_options(
        out,
        tasks,
        trials,
        methods,
        seed,
        depth,
        goal_advance_m,
        time_limit_s,
        scenario_dir,
        jobs,
        anatomies,
        anatomy_tissue,
        scenario_files,
    )?;
    Ok(experiment::plan(&opts)
        .map_err(value_err)?
        .iter()
        .map(|s| s.label())
        .collect())
}

/// Runs planned trial `index` into `out/trials/<label>/`; returns the label and whether it
/// reached the goal.
#[pyfunction]
#[pyo3(signature = (out, tasks, trials, methods, seed, index, depth=None, goal_advance_m=None, time_limit_s=None, scenario_dir=None, jobs=1, anatomies=0, anatomy_tissue=None, scenario_files=Vec::new()))]
#[allow(clippy::too_many_arguments)]
fn run_trial(
    out: PathBuf,
    tasks: Vec<u32>,
    trials: usize,
    methods: Vec<String>,
    seed: u64,
    index: usize,
    depth: Option<&str>,
    goal_advance_m: Option<f64>,
    time_limit_s: Option<f64>,
    scenario_dir: Option<PathBuf>,
    jobs: usize,
    anatomies: usize,
    anatomy_tissue: Option<&str>,
    scenario_files: Vec<PathBuf>,
) -> PyResult<(String, bool)> {
    let opts = experiment_options(
        out,
        tasks,
        trials,
        methods,
        seed,
        depth,
        goal_advance_m,
        time_limit_s,
        scenario_dir,
        jobs,
        anatomies,
        anatomy_tissue,
        scenario_files,
    )?;
    let r = experiment::run_planned_trial(&opts, index).map_err(value_err)?;
    Ok((
        format!("{}-{}-{}", r.case, r.controller, r.trial),
        r.success(),
    ))
}

/// Gathers the finished trials into table.md, results.csv, results.json and fig7.png;
/// returns results.csv's text.
#[pyfunction]
#[pyo3(signature = (out, tasks, trials, methods, seed, wall_time_s, depth=None, goal_advance_m=None, time_limit_s=None, scenario_dir=None, jobs=1, anatomies=0, anatomy_tissue=None, scenario_files=Vec::new()))]
#[allow(clippy::too_many_arguments)]
fn gather(
    out: PathBuf,
    tasks: Vec<u32>,
    trials: usize,
    methods: Vec<String>,
    seed: u64,
    wall_time_s: f64,
    depth: Option<&str>,
    goal_advance_m: Option<f64>,
    time_limit_s: Option<f64>,
    scenario_dir: Option<PathBuf>,
    jobs: usize,
    anatomies: usize,
    anatomy_tissue: Option<&str>,
    scenario_files: Vec<PathBuf>,
) -> PyResult<String> {
    let opts = experiment_options(
        out,
        tasks,
        trials,
        methods,
        seed,
        depth,
        goal_advance_m,
        time_limit_s,
        scenario_dir,
        jobs,
        anatomies,
        anatomy_tissue,
        scenario_files,
    )?;
    let report = experiment::gather_finished(&opts, opts.jobs, wall_time_s).map_err(value_err)?;
    let mut csv = String::from(experiment::CSV_HEADER);
    csv.push('\n');
    for r in &report.trials {
        csv.push_str(&experiment::csv_row(r));
        csv.push('\n');
    }
    Ok(csv)
}

/// A whole local experiment in this process (`endotwin experiment` with `jobs` threads).
#[pyfunction]
#[pyo3(signature = (out, tasks, trials, methods, seed, depth=None, goal_advance_m=None, time_limit_s=None, scenario_dir=None, jobs=1, anatomies=0, anatomy_tissue=None, scenario_files=Vec::new()))]
#[allow(clippy::too_many_arguments)]
fn run_local(
    out: PathBuf,
    tasks: Vec<u32>,
    trials: usize,
    methods: Vec<String>,
    seed: u64,
    depth: Option<&str>,
    goal_advance_m: Option<f64>,
    time_limit_s: Option<f64>,
    scenario_dir: Option<PathBuf>,
    jobs: usize,
    anatomies: usize,
    anatomy_tissue: Option<&str>,
    scenario_files: Vec<PathBuf>,
) -> PyResult<()> {
    let opts = experiment_options(
        out,
        tasks,
        trials,
        methods,
        seed,
        depth,
        goal_advance_m,
        time_limit_s,
        scenario_dir,
        jobs,
        anatomies,
        anatomy_tissue,
        scenario_files,
    )?;
    experiment::run(&opts).map_err(value_err)?;
    Ok(())
}

/// The result file that marks a trial finished.
#[pyfunction]
fn trial_result_file() -> &'static str {
    experiment::TRIAL_RESULT_FILE
}

/// The extension module.
#[pymodule]
fn _endotwin(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Twin>()?;
    m.add_class::<Navigator>()?;
    m.add_function(wrap_pyfunction!(plan_trials, m)?)?;
    m.add_function(wrap_pyfunction!(run_trial, m)?)?;
    m.add_function(wrap_pyfunction!(gather, m)?)?;
    m.add_function(wrap_pyfunction!(run_local, m)?)?;
    m.add_function(wrap_pyfunction!(trial_result_file, m)?)?;
    Ok(())
}
