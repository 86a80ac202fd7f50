//! A steppable twin: the engine of the Python package's Gymnasium environment (`python/`).
//!
//! [`TwinEnv`] builds the twin from a scenario and a seed and advances it one control period
//! (1 / camera.fps, integer nanoseconds) per [`TwinEnv::step`], in the order of the runner
//! ([`crate::runner`]): the action is sent as the command of step k, the twin is advanced to
//! step k + 1, and the devices are read. Each step returns what a robot could know (the
//! [`Observation`]: camera image, the FBG-reconstructed shape, the motor state) apart from the
//! twin's ground truth ([`Truth`]), the reward's parts and why the episode ended.
//!
//! The episode ends (`terminated`) on the goal (progress along the centreline >= the goal) or
//! on a safety stop with the limits and the sustained-force window of `endotwin run`
//! (`[safety]`: wall contact force, penetration, elastic energy; a non-finite state), and is
//! `truncated` past the scenario's time limit. The paper's controllers drive the same
//! environment through [`NavigatorPolicy`] (navigator + safety supervisor, as on the robot).
//!
//! Everything is deterministic for a seed: the scenario seed of an episode is the one given to
//! [`TwinEnv::reset`], or else drawn from the env's own stream `env/reset/<n>`.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use endotwin_controller::fbg::FbgShapeSensor;
use endotwin_controller::shape::ShapeEstimate;
use endotwin_controller::supervisor::Supervisor;
use endotwin_controller::{Method, Navigator};
use endotwin_hal::{
    Camera, CameraFrame, FbgInterrogator, MotorCommand, Motors, SensorFrame, Stamp,
};
use endotwin_sim::rng::SimRng;
use endotwin_sim::twin::Twin;

use crate::faults::FaultyPlant;
use crate::runner::{Plant, MAX_FBG_SAMPLES_PER_STEP};
use crate::scenario::{DepthSource, Scenario};
use crate::twin_run;

/// The reward's weights. The reward of a step is
/// `progress_per_m * (progress gained, m) - force_per_n_s * (largest wall force, N) * dt -
/// energy_per_j_s * (bending + torsion energy, J) * dt`, from the twin's truth. These are
/// shaping choices of the learner, not physical parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardConfig {
    /// Reward per metre of progress along the phantom's centreline.
    pub progress_per_m: f64,
    /// Penalty per newton-second of the largest wall contact force.
    pub force_per_n_s: f64,
    /// Penalty per joule-second of elastic (bending + torsion) energy.
    pub energy_per_j_s: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        // 1 point per cm of progress; 1 N held for 1 s costs 0.1 (a tenth of a cm); 0.1 J
        // (a fifth of the default energy limit) held for 1 s costs the same.
        Self {
            progress_per_m: 100.0,
            force_per_n_s: 0.1,
            energy_per_j_s: 1.0,
        }
    }
}

/// How the environment is built.
#[derive(Debug, Clone, Default)]
pub struct EnvOptions {
    /// No camera: the twin is never rendered (for state-based policies; the paper's
    /// controllers need the camera and refuse to run).
    pub physics_only: bool,
    /// Also return the renderer's true depth (sim-only; a robot has no such sensor).
    pub true_depth: bool,
    /// The controller method (overrides `controller.method`).
    pub method: Option<Method>,
    /// The depth source of the paper's controller (overrides `depth.source`).
    pub depth: Option<DepthSource>,
    /// Shortened goal: the initial insertion plus this advance, m (as `experiment`).
    pub goal_advance_m: Option<f64>,
    /// Time limit override, simulated seconds.
    pub time_limit_s: Option<f64>,
    /// The reward's weights.
    pub reward: RewardConfig,
}

/// What a robot could know after a step.
#[derive(Debug, Clone)]
pub struct Observation {
    /// Simulated time, ns.
    pub t_ns: u64,
    /// The latest camera image (RGB, row-major, `height x width x 3`); `None` in physics-only
    /// mode. When a frame is dropped the previous image is kept.
    pub image: Option<Vec<u8>>,
    /// Whether `image` arrived this step.
    pub image_fresh: bool,
    /// The renderer's true ray depth, m (`height x width`), when asked for. Sim-only.
    pub true_depth_m: Option<Vec<f32>>,
    /// The FBG-reconstructed node positions in the fibre's base frame, m (zeros until the
    /// first estimate).
    pub shape_points_m: Vec<[f64; 3]>,
    /// Whether the shape estimate is degraded (dropped gratings, gated outliers).
    pub shape_degraded: bool,
    /// The elastic energy of the reconstructed shape, J (the FBG's, not the truth's).
    pub shape_energy_j: f64,
    /// Encoder positions [q1 rad, q2 rad, q3 m].
    pub motor_position: [f64; 3],
    /// Encoder velocities [rad/s, rad/s, m/s].
    pub motor_velocity: [f64; 3],
}

/// The twin's ground truth after a step (sim-only).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Truth {
    /// Arc length along the centreline reached by the tip, m.
    pub progress_m: f64,
    /// The goal's arc length, m.
    pub goal_m: f64,
    /// True insertion of the shaft, m.
    pub insertion_m: f64,
    /// Tip camera position (world), m.
    pub tip_m: [f64; 3],
    /// Largest wall contact force this step, N.
    pub max_contact_n: f64,
    /// Mean of the largest wall force over the safety window, N.
    pub sustained_contact_n: f64,
    /// Largest penetration into the wall, m.
    pub max_penetration_m: f64,
    /// Bending energy, J.
    pub bending_j: f64,
    /// Torsion energy, J.
    pub torsion_j: f64,
    /// True motor positions.
    pub q: [f64; 3],
}

/// The reward of a step, by part (`total` = `progress` - `force` - `energy`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reward {
    /// The sum.
    pub total: f64,
    /// Progress term (positive when the tip advanced).
    pub progress: f64,
    /// Force penalty (non-negative).
    pub force: f64,
    /// Energy penalty (non-negative).
    pub energy: f64,
}

/// The result of a step.
#[derive(Debug, Clone)]
pub struct StepOutput {
    /// What a robot could know.
    pub observation: Observation,
    /// The twin's truth.
    pub truth: Truth,
    /// The reward.
    pub reward: Reward,
    /// The episode ended (goal or safety stop).
    pub terminated: bool,
    /// The time limit passed.
    pub truncated: bool,
    /// Whether the goal was reached.
    pub success: bool,
    /// Why the episode ended (empty while it runs).
    pub reason: String,
    /// The velocity command sent this step (after the motor limits), SI.
    pub command: [f64; 3],
}

struct Episode {
    twin: FaultyPlant<Twin>,
    sensor: FbgShapeSensor,
    k: u64,
    frame: SensorFrame,
    image: Option<Vec<u8>>,
    shape: Option<ShapeEstimate>,
    recent_force: VecDeque<f64>,
    prev_progress_m: f64,
    ended: Option<String>,
}

/// A steppable twin of one scenario (see the module docs).
pub struct TwinEnv {
    base: Scenario,
    base_dir: PathBuf,
    opts: EnvOptions,
    seed: u64,
    resets: u64,
    scenario: Scenario,
    episode: Option<Episode>,
    period_ns: u64,
    time_limit_ns: u64,
    goal_m: f64,
}

/// The three task scenarios shipped in `scenarios/`, by name (`task1`..`task3`).
pub fn builtin_scenario(name: &str) -> Option<&'static str> {
    match name {
        "task1" => Some(include_str!("../scenarios/task1.toml")),
        "task2" => Some(include_str!("../scenarios/task2.toml")),
        "task3" => Some(include_str!("../scenarios/task3.toml")),
        _ => None,
    }
}

/// Reads a scenario: a shipped task name (`task1`..`task3`) or a TOML file, then applies
/// `overrides` (a TOML table merged over the file, key by key) and validates the result.
/// Returns the scenario and the folder its relative paths resolve against.
pub fn load_scenario(spec: &str, overrides: Option<&toml::Table>) -> Result<(Scenario, PathBuf)> {
    let (text, file, base_dir) = match builtin_scenario(spec) {
        Some(t) if !Path::new(spec).exists() => {
            let dir = crate::data::scenarios();
            (t.to_string(), dir.join(format!("{spec}.toml")), dir)
        }
        _ => {
            let file = PathBuf::from(spec);
            let text = std::fs::read_to_string(&file).with_context(|| {
                format!(
                    "cannot read the scenario {} (give a TOML file or one of task1, task2, task3)",
                    file.display()
                )
            })?;
            let dir = Scenario::base_dir(&file);
            (text, file, dir)
        }
    };
    let text = match overrides {
        Some(o) if !o.is_empty() => {
            let mut table: toml::Table =
                toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
            merge(&mut table, o);
            toml::to_string(&table).context("writing the overridden scenario")?
        }
        _ => text,
    };
    let s = Scenario::from_toml(&text, &file).map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok((s, base_dir))
}

fn merge(into: &mut toml::Table, from: &toml::Table) {
    for (k, v) in from {
        match (into.get_mut(k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            _ => {
                into.insert(k.clone(), v.clone());
            }
        }
    }
}

impl TwinEnv {
    /// An environment over `scenario` (its relative paths from `base_dir`). The seed is the
    /// root of every episode's seed when [`TwinEnv::reset`] is given none.
    pub fn new(
        mut scenario: Scenario,
        base_dir: &Path,
        seed: u64,
        opts: EnvOptions,
    ) -> Result<Self> {
        if let Some(m) = opts.method {
            scenario.controller.method = m;
        }
        if let Some(d) = opts.depth {
            scenario.depth.source = d;
        }
        if let Some(a) = opts.goal_advance_m {
            if !(a.is_finite() && a > 0.0) {
                bail!("goal_advance_m must be positive and finite, got {a}");
            }
            scenario.goal.progress_m = Some(scenario.twin.endoscope.initial_insertion_m + a);
        }
        if let Some(t) = opts.time_limit_s {
            if !(t.is_finite() && t > 0.0) {
                bail!("time_limit_s must be positive and finite, got {t}");
            }
            scenario.goal.time_limit_s = t;
        }
        let r = &opts.reward;
        for (name, v) in [
            ("progress_per_m", r.progress_per_m),
            ("force_per_n_s", r.force_per_n_s),
            ("energy_per_j_s", r.energy_per_j_s),
        ] {
            if !v.is_finite() {
                bail!("reward.{name} must be finite, got {v}");
            }
        }
        let period_ns = scenario.control_period_ns();
        let time_limit_ns = Stamp::ns_from_seconds(scenario.goal.time_limit_s);
        let mut env = Self {
            scenario: scenario.clone(),
            base: scenario,
            base_dir: base_dir.to_path_buf(),
            opts,
            seed,
            resets: 0,
            episode: None,
            period_ns,
            time_limit_ns,
            goal_m: 0.0,
        };
        env.reset(Some(seed))?;
        Ok(env)
    }

    /// The scenario of the current episode (its seed is the episode's).
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The options.
    pub fn options(&self) -> &EnvOptions {
        &self.opts
    }

    /// The control period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Camera image size (width, height).
    pub fn image_size(&self) -> (u32, u32) {
        (self.base.twin.camera.width, self.base.twin.camera.height)
    }

    /// Nodes of the FBG shape reconstruction.
    pub fn shape_nodes(&self) -> usize {
        self.episode
            .as_ref()
            .map(|e| e.sensor.nodes_s().len())
            .unwrap_or(0)
    }

    /// The motor limits (the action's scale: a normalised action of 1 is `velocity_max`).
    pub fn limits(&self) -> &endotwin_hal::MotorLimits {
        &self.base.twin.motors
    }

    /// How many resets so far (an episode counter; [`NavigatorPolicy`] rebuilds on a change).
    pub fn episode_index(&self) -> u64 {
        self.resets
    }

    /// Starts an episode with scenario seed `seed`, or, without one, the next seed of the
    /// env's stream. Returns the first observation (the devices read at t = 0).
    pub fn reset(&mut self, seed: Option<u64>) -> Result<StepOutput> {
        let seed = match seed {
            Some(s) => {
                self.seed = s;
                s
            }
            None => {
                SimRng::new(self.seed)
                    .fork(&format!("env/reset/{}", self.resets))
                    .next_u64()
                    >> 1
            }
        };
        self.resets += 1;
        self.episode = None;
        let mut s = self.base.clone();
        s.seed = seed;
        let twin = Twin::new(&s.twin, s.seed, &self.base_dir).context("building the twin")?;
        self.goal_m = s
            .goal
            .progress_m
            .unwrap_or_else(|| twin.phantom().goal_s_m());
        let model = s.elastic_model();
        let sensor = FbgShapeSensor::new(
            twin.fbg_calibration().clone(),
            model,
            s.shape_sensing.clone(),
        )
        .context("building the FBG shape sensor from the fibre's calibration")?;
        let twin = FaultyPlant::new(twin, &s.faults, s.seed, self.time_limit_ns);
        let motors = endotwin_hal::MotorState::at_rest(Stamp::new(0, 0), [0.0; 3]);
        let frame = SensorFrame {
            stamp: Stamp::new(0, 0),
            camera: None,
            fbg: vec![],
            motors,
        };
        self.scenario = s;
        self.episode = Some(Episode {
            twin,
            sensor,
            k: 0,
            frame,
            image: None,
            shape: None,
            recent_force: VecDeque::new(),
            prev_progress_m: 0.0,
            ended: None,
        });
        let ep = self.episode.as_mut().expect("just set");
        ep.prev_progress_m = ep.twin.truth().progress_m;
        self.read(0.0)
    }

    /// Applies a normalised action (q̇1, q̇2 in [-1, 1], q̇3 in [0, 1], fractions of each
    /// axis' `velocity_max`; values outside are clipped, NaN is an error) for one control
    /// period and returns what followed.
    pub fn step(&mut self, action: &[f64]) -> Result<StepOutput> {
        if action.len() != 3 {
            bail!(
                "action: expected 3 values (q1_dot, q2_dot, q3_dot), got {}",
                action.len()
            );
        }
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            bail!(
                "action: component {i} is not finite ({}); actions must be finite",
                action[i]
            );
        }
        let v = self.base.twin.motors.velocity_max;
        let velocity = [
            action[0].clamp(-1.0, 1.0) * v[0],
            action[1].clamp(-1.0, 1.0) * v[1],
            action[2].clamp(0.0, 1.0) * v[2],
        ];
        self.step_velocity(velocity)
    }

    /// [`TwinEnv::step`] with a velocity command in SI units (rad/s, rad/s, m/s), clamped to
    /// the motor limits as the runner does.
    pub fn step_velocity(&mut self, velocity: [f64; 3]) -> Result<StepOutput> {
        let period_ns = self.period_ns;
        let limits = self.base.twin.motors.clone();
        let ep = self.episode.as_mut().context("step before reset")?;
        if let Some(why) = &ep.ended {
            bail!("step after the episode ended ({why}); call reset first");
        }
        let stamp = ep.frame.stamp;
        let safe = if ep.frame.motors.is_finite() {
            limits.clamp(&ep.frame.motors.position, velocity, period_ns as f64 * 1e-9)
        } else {
            [0.0; 3]
        };
        Motors::command(
            &mut ep.twin,
            &MotorCommand {
                stamp,
                velocity: safe,
            },
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        ep.k += 1;
        let mut out = self.read(period_ns as f64 * 1e-9)?;
        out.command = safe;
        Ok(out)
    }

    fn read(&mut self, dt_s: f64) -> Result<StepOutput> {
        let physics_only = self.opts.physics_only;
        let true_depth = self.opts.true_depth && !physics_only;
        let (period_ns, time_limit_ns, goal_m, reward_cfg) = (
            self.period_ns,
            self.time_limit_ns,
            self.goal_m,
            self.opts.reward,
        );
        let safety = self.scenario.safety.clone();
        let ep = self.episode.as_mut().context("step before reset")?;
        let stamp = Stamp::new(ep.k * period_ns, ep.k);
        ep.twin
            .advance_to(stamp)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let motors = Motors::state(&mut ep.twin).map_err(|e| anyhow::anyhow!("{e}"))?;
        let camera: Option<CameraFrame> = if physics_only {
            None
        } else {
            Camera::grab(&mut ep.twin, stamp).map_err(|e| anyhow::anyhow!("{e}"))?
        };
        let mut fbg = Vec::new();
        while let Some(sample) =
            FbgInterrogator::read(&mut ep.twin, stamp).map_err(|e| anyhow::anyhow!("{e}"))?
        {
            fbg.push(sample);
            if fbg.len() >= MAX_FBG_SAMPLES_PER_STEP {
                break;
            }
        }
        if let Some(est) = ep.sensor.update_all(&fbg) {
            ep.shape = Some(est);
        }
        let image_fresh = camera.is_some();
        if let Some(c) = &camera {
            ep.image = Some(c.rgb.clone());
        }
        ep.frame = SensorFrame {
            stamp,
            camera,
            fbg,
            motors,
        };

        let t = ep.twin.truth();
        let fmax = t.max_contact_force_n();
        let window =
            ((safety.contact_force_window_s / (period_ns as f64 * 1e-9)).round() as usize).max(1);
        if ep.recent_force.len() == window {
            ep.recent_force.pop_front();
        }
        ep.recent_force.push_back(fmax);
        let sustained = ep.recent_force.iter().sum::<f64>() / ep.recent_force.len() as f64;
        let tip = t.camera.translation.vector;
        let energy = t.bending_energy_j + t.torsion_energy_j;
        let truth = Truth {
            progress_m: t.progress_m,
            goal_m,
            insertion_m: t.insertion_m,
            tip_m: [tip[0], tip[1], tip[2]],
            max_contact_n: fmax,
            sustained_contact_n: sustained,
            max_penetration_m: t.max_penetration_m,
            bending_j: t.bending_energy_j,
            torsion_j: t.torsion_energy_j,
            q: t.q,
        };
        let progress = reward_cfg.progress_per_m * (t.progress_m - ep.prev_progress_m);
        let force = reward_cfg.force_per_n_s * fmax * dt_s;
        let energy_pen = reward_cfg.energy_per_j_s * energy * dt_s;
        ep.prev_progress_m = t.progress_m;
        let reward = Reward {
            total: progress - force - energy_pen,
            progress,
            force,
            energy: energy_pen,
        };

        // The stops of `endotwin run`, in its order.
        let (mut terminated, mut success, mut reason) = (false, false, String::new());
        if t.progress_m >= goal_m {
            (terminated, success, reason) = (
                true,
                true,
                format!(
                    "goal reached: progress {:.3} m >= {:.3} m",
                    t.progress_m, goal_m
                ),
            );
        } else if !t.progress_m.is_finite() || !tip.iter().all(|v| v.is_finite()) {
            (terminated, reason) = (true, "physics produced a non-finite state".into());
        } else if sustained > safety.max_contact_force_n {
            terminated = true;
            reason = format!(
                "safety: contact force {sustained:.2} N over {:.2} s > {:.2} N (this step {fmax:.2} N)",
                safety.contact_force_window_s, safety.max_contact_force_n
            );
        } else if t.max_penetration_m > safety.max_penetration_m {
            terminated = true;
            reason = format!(
                "safety: penetration {:.2} mm > {:.2} mm",
                t.max_penetration_m * 1e3,
                safety.max_penetration_m * 1e3
            );
        } else if energy > safety.max_elastic_energy_j {
            terminated = true;
            reason = format!(
                "safety: elastic energy {energy:.3} J > {:.3} J",
                safety.max_elastic_energy_j
            );
        }
        let truncated = !terminated && stamp.t_ns + period_ns > time_limit_ns;
        if truncated {
            reason = "time limit reached".into();
        }
        if terminated || truncated {
            ep.ended = Some(reason.clone());
            let _ = Motors::halt(&mut ep.twin);
        }

        let nodes = ep.sensor.nodes_s().len();
        let observation = Observation {
            t_ns: stamp.t_ns,
            image: if physics_only { None } else { ep.image.clone() },
            image_fresh,
            true_depth_m: if true_depth {
                ep.twin.camera_truth().map(|c| c.depth_m.clone())
            } else {
                None
            },
            shape_points_m: ep
                .shape
                .as_ref()
                .map(|s| s.points_m.clone())
                .unwrap_or_else(|| vec![[0.0; 3]; nodes]),
            shape_degraded: ep.shape.as_ref().is_some_and(|s| s.degraded),
            shape_energy_j: ep.shape.as_ref().map(|s| s.energy.total()).unwrap_or(0.0),
            motor_position: ep.frame.motors.position,
            motor_velocity: ep.frame.motors.velocity,
        };
        Ok(StepOutput {
            observation,
            truth,
            reward,
            terminated,
            truncated,
            success,
            reason,
            command: [0.0; 3],
        })
    }
}

/// What the paper's controller did in its last step.
#[derive(Debug, Clone, Default)]
pub struct PolicyReport {
    /// The control law used (`{:?}` of [`endotwin_controller::navigator::Law`]).
    pub law: String,
    /// Whether the lumen was found in the image.
    pub roi_found: Option<bool>,
    /// The supervisor's mode (`nominal`, `degraded`, `hold`, `retract`, `halted`).
    pub supervisor_mode: String,
    /// Why the supervisor halted, if it did.
    pub halt_reason: Option<String>,
    /// The velocity command, SI (before the action space's clipping).
    pub velocity: [f64; 3],
}

/// The paper's controller (navigator + safety supervisor, as `endotwin run` and the robot
/// run it) as a policy over a [`TwinEnv`]: it reads the env's latest sensor frame (never its
/// truth, except the oracle depth source, which is sim-only and named so).
pub struct NavigatorPolicy {
    method: Option<Method>,
    state: Option<(u64, Navigator, Supervisor)>,
    last: PolicyReport,
}

impl NavigatorPolicy {
    /// A policy with the scenario's method, or `method`.
    pub fn new(method: Option<Method>) -> Self {
        Self {
            method,
            state: None,
            last: PolicyReport::default(),
        }
    }

    /// The last step's report.
    pub fn report(&self) -> &PolicyReport {
        &self.last
    }

    fn build(&self, env: &TwinEnv) -> Result<(Navigator, Supervisor)> {
        if env.opts.physics_only {
            bail!("the paper's controllers need the camera: build the environment without physics_only");
        }
        let ep = env
            .episode
            .as_ref()
            .context("the environment has not been reset")?;
        let mut s = env.scenario.clone();
        if let Some(m) = self.method {
            s.controller.method = m;
        }
        let depth: Box<dyn endotwin_controller::DepthEstimator> = match s.depth.source {
            DepthSource::Oracle => Box::new(twin_run::OracleDepth),
            DepthSource::Shading => Box::new(
                endotwin_controller::shading_depth::ShadingDepth::new(Default::default())
                    .context("building the shading depth estimator")?,
            ),
            DepthSource::Vden => {
                let cfg = crate::depth_eval::vden_config(&s, &env.base_dir);
                Box::new(
                    endotwin_controller::vden::VdenEstimator::load(&cfg)
                        .map_err(|e| anyhow::anyhow!("depth.source = \"vden\": {e}"))?,
                )
            }
        };
        let model = s.elastic_model();
        let sensor = FbgShapeSensor::new(
            ep.twin.fbg_calibration().clone(),
            model.clone(),
            s.shape_sensing.clone(),
        )
        .context("building the FBG shape sensor from the fibre's calibration")?;
        let nav = Navigator::new(s.controller.clone(), s.twin.motors.clone(), depth)
            .context("building the navigator")?
            .with_shape_sensor(Box::new(sensor), model)
            .with_stopwatch(crate::runner::wall_stopwatch());
        Ok((nav, s.supervisor()))
    }

    /// The controller's command for the env's latest frame, SI. Rebuilt (fresh navigator and
    /// supervisor) at the start of each episode.
    pub fn act_velocity(&mut self, env: &TwinEnv) -> Result<[f64; 3]> {
        let index = env.episode_index();
        if self.state.as_ref().map(|s| s.0) != Some(index) {
            let (nav, sup) = self.build(env)?;
            self.state = Some((index, nav, sup));
        }
        let ep = env
            .episode
            .as_ref()
            .context("the environment has not been reset")?;
        let (_, nav, sup) = self.state.as_mut().expect("just built");
        let frame = sup.check_inputs(ep.frame.clone());
        // The oracle depth source gets the renderer's truth of the frame from the env's plant.
        let step = nav.step_given(&frame, ep.twin.given_depth());
        let (cmd, report) = sup.supervise(&frame, &step);
        self.last = PolicyReport {
            law: format!("{:?}", step.telemetry.law),
            roi_found: step.telemetry.roi_found,
            supervisor_mode: report.mode.name().to_string(),
            halt_reason: report.halt_reason.clone(),
            velocity: cmd.velocity,
        };
        Ok(cmd.velocity)
    }

    /// [`NavigatorPolicy::act_velocity`] as a normalised action of the env's action space
    /// (clipped: a retraction, q̇3 < 0, becomes 0).
    pub fn act(&mut self, env: &TwinEnv) -> Result<[f64; 3]> {
        let v = self.act_velocity(env)?;
        let m = env.limits().velocity_max;
        let a = [
            (v[0] / m[0]).clamp(-1.0, 1.0),
            (v[1] / m[1]).clamp(-1.0, 1.0),
            (v[2] / m[2]).clamp(0.0, 1.0),
        ];
        Ok(a.map(|x| if x.is_finite() { x } else { 0.0 }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(physics_only: bool) -> TwinEnv {
        let (s, dir) = load_scenario("task1", None).unwrap();
        let opts = EnvOptions {
            physics_only,
            goal_advance_m: Some(0.02),
            time_limit_s: Some(1.0),
            ..Default::default()
        };
        TwinEnv::new(s, &dir, 7, opts).unwrap()
    }

    #[test]
    fn same_seed_same_episode() {
        let run = || {
            let mut e = env(true);
            let mut out = vec![];
            for k in 0..10 {
                let o = e
                    .step(&[0.3, -0.2, if k % 2 == 0 { 1.0 } else { 0.5 }])
                    .unwrap();
                out.push((
                    o.reward.total.to_bits(),
                    o.observation.motor_position.map(f64::to_bits),
                    o.truth.progress_m.to_bits(),
                ));
            }
            out
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn insertion_advances_and_the_time_limit_truncates() {
        let mut e = env(true);
        let p0 = e.reset(Some(3)).unwrap().truth.insertion_m;
        let mut last = None;
        for _ in 0..40 {
            let o = e.step(&[0.0, 0.0, 1.0]).unwrap();
            let end = o.terminated || o.truncated;
            last = Some(o);
            if end {
                break;
            }
        }
        let o = last.unwrap();
        assert!(
            o.truth.insertion_m > p0 + 0.005,
            "insertion {} -> {}",
            p0,
            o.truth.insertion_m
        );
        assert!(o.terminated || o.truncated, "{}", o.reason);
        assert!(e
            .step(&[0.0, 0.0, 0.0])
            .unwrap_err()
            .to_string()
            .contains("reset"));
    }

    #[test]
    fn the_policy_steers_on_the_oracle_depth_of_the_latest_frame() {
        // Task 1's depth source is the oracle: the env hands the policy the renderer's truth
        // of its latest frame, in which the lumen ahead is found.
        let mut e = env(false);
        e.reset(Some(3)).unwrap();
        e.step(&[0.0, 0.0, 0.0]).unwrap();
        let mut nav = NavigatorPolicy::new(None);
        nav.act(&e).unwrap();
        assert_eq!(nav.report().roi_found, Some(true), "{:?}", nav.report());
    }

    #[test]
    fn bad_actions_and_scenarios_are_errors() {
        let mut e = env(true);
        assert!(e
            .step(&[0.0, f64::NAN, 0.0])
            .unwrap_err()
            .to_string()
            .contains("not finite"));
        assert!(e
            .step(&[0.0, 0.0])
            .unwrap_err()
            .to_string()
            .contains("expected 3"));
        let o: toml::Table = toml::from_str("[camera]\nbogus = 1\n").unwrap();
        let err = load_scenario("task1", Some(&o)).unwrap_err().to_string();
        assert!(err.contains("bogus"), "{err}");
        assert!(load_scenario("/no/such.toml", None)
            .unwrap_err()
            .to_string()
            .contains("/no/such.toml"));
        let mut nav = NavigatorPolicy::new(None);
        assert!(nav.act(&e).unwrap_err().to_string().contains("camera"));
    }
}
