//! The `endotwin` command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use endotwin::scenario::{DepthSource, Scenario};
use endotwin::twin_run::{self, RunOptions};
use endotwin_controller::Method;

/// endotwin: a digital twin for autonomous navigation of a robotic flexible endoscope.
///
/// Scenarios are TOML files (see `endotwin scenario defaults`). Units are SI. Logs go to
/// stderr (set ENDOTWIN_LOG=info for more); results go to stdout.
#[derive(Parser)]
#[command(name = "endotwin", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Parses a controller name (`blind`, `centroid`, `velocity-law`, `visual-mpc` or its alias
/// `no-planning`, `planning`).
fn parse_method(s: &str) -> Result<Method, String> {
    s.parse()
}

/// Parses an insertion mode (`optimised` or `shared-policy`).
fn parse_insertion_mode(s: &str) -> Result<endotwin_controller::InsertionMode, String> {
    s.parse()
}

#[derive(Clone, Copy, ValueEnum)]
enum TissueArg {
    /// A fixed trimesh wall.
    Rigid,
    /// The compliant wall on a mobile, tethered colon (sim/src/tissue).
    Compliant,
}

impl TissueArg {
    fn model(self) -> endotwin_sim::config::WallModel {
        match self {
            TissueArg::Rigid => endotwin_sim::config::WallModel::Rigid,
            TissueArg::Compliant => endotwin_sim::config::WallModel::Compliant,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum DepthArg {
    /// The VDEN network (ONNX Runtime).
    Vden,
    /// The renderer's true depth (sim-only; named `oracle` in every output).
    Oracle,
    /// Depth from the tip light's inverse-square shading (classical; valid on the robot).
    Shading,
}

#[derive(Subcommand)]
enum Command {
    /// Check or print scenarios.
    #[command(subcommand)]
    Scenario(ScenarioCmd),
    /// Run one navigation scenario in the twin; writes trace.csv and metrics.json to --out.
    Run(RunArgs),
    /// Open a recording (.rrd) in the rerun viewer of the matching version, or say how to
    /// install one.
    View(ViewArgs),
    /// The navigation benchmark: controllers x (the paper's tasks and randomised anatomies) over
    /// seeded trials; writes table.md, results.csv, results.json, stats.csv, boxplots.png,
    /// difficulty.png, fig7.png and timing.json to --out.
    Experiment(ExperimentArgs),
    /// Blind push (tip straight, insertion only) into a scenario's phantom: loops and insertion
    /// efficiency, from the true and the FBG-reconstructed shape, over several seeds.
    Blind(BlindArgs),
    /// Validate the twin against analytic mechanics or the FBG reconstruction against truth.
    Validate(ValidateArgs),
    /// Benchmarks (speed is measured here, never asserted in tests).
    Bench(BenchArgs),
    /// Render a seeded flythrough dataset (rgb/, depth/, frames.jsonl) of a scenario's phantom.
    Render(RenderArgs),
    /// Phantom tools.
    #[command(subcommand)]
    Phantom(PhantomCmd),
    /// Expose the twin through the devices' real protocols (Hyperion TCP, Dynamixel on a
    /// pseudo-terminal, MJPEG over HTTP) on the wall clock; prints the addresses for robot.toml.
    Emulate(EmulateArgs),
    /// Run the navigator on the physical robot (or on `endotwin emulate`) from a robot.toml;
    /// writes trace.csv and metrics.json (no truth) to --out.
    Robot(RobotArgs),
    /// Evaluate VDEN against the renderer's truth on held-out views of every task (deep-region
    /// IoU, AbsRel, delta < 1.25, centroid error, FPS of preprocess + inference + ROI).
    DepthEval(DepthEvalArgs),
    /// Inject each fault class into a shortened Task 3 run and print what happened.
    Faults(FaultsArgs),
}

#[derive(Clone, Copy, ValueEnum)]
enum ValidateWhat {
    /// Rod mechanics: cantilevers, torsion, tendon arc, gravity sag, an insertion in Task 3.
    Physics,
    /// FBG reconstruction against the twin's truth in Task 3 (and analytic shapes).
    Fbg,
    /// The compliant colon: wall indentation law, tethered chain and beam, energy over a load cycle.
    Tissue,
}

#[derive(Clone, Copy, ValueEnum)]
enum BenchWhat {
    /// Physics real-time factor of the default chain in Task 3.
    Physics,
    /// Camera frames per second including read-back.
    Render,
    /// Closed-loop real-time factor (twin + controller) at the camera rate.
    Loop,
    /// The Python environment's physics-only control steps per second (no interpreter).
    Env,
}

#[derive(Subcommand)]
enum PhantomCmd {
    /// Write the mesh a scenario uses (OBJ, metres) and its centreline (CSV beside it).
    Export(PhantomExportArgs),
    /// Check a lumen mesh (OBJ or STL) as the importer sees it: components, holes,
    /// non-manifold edges, orientation, repairs (or the refusal, naming the repair), the
    /// radius profile, the narrowest point against the scope's diameter and the tightest bend.
    /// Exits 0 when the mesh is usable, 1 when the importer refuses it.
    Check(PhantomCheckArgs),
    /// Write the scenario of one of the benchmark's randomised anatomies (`endotwin experiment
    /// --anatomies`), to run, render or check on its own: Task 3's scope and settings with the
    /// anatomy's phantom, its scope start in the anal canal and, on the compliant colon, its
    /// segments.
    Anatomy(PhantomAnatomyArgs),
}

#[derive(Subcommand)]
enum ScenarioCmd {
    /// Validate a scenario file: exits 0 if it is valid, else prints one error naming the
    /// file, line and field and exits 2.
    Check(ScenarioCheckArgs),
    /// Print a fully commented scenario with every default.
    Defaults,
}

// The arguments of each subcommand; its help is the doc comment of its `Command` variant.

#[derive(Args)]
struct RunArgs {
    /// The scenario file.
    scenario: PathBuf,
    /// Override the scenario's controller: blind, centroid, velocity-law, visual-mpc
    /// (alias no-planning) or planning.
    #[arg(long, value_parser = parse_method)]
    method: Option<Method>,
    /// Override who decides the insertion speed: optimised (the MPC; the paper's) or
    /// shared-policy (every method at the shared policy's speed).
    #[arg(long, value_parser = parse_insertion_mode)]
    insertion_mode: Option<endotwin_controller::InsertionMode>,
    /// Override E_s (J), the energy change per step that costs as much as 1 mm of image
    /// error in the combined MPC (the energy-weight sweep: e.g. 0.001, 0.003, 0.01, 0.03).
    #[arg(long)]
    energy_scale_j: Option<f64>,
    /// Override the control rate (Hz; the camera's frame rate): e.g. 19, the paper's.
    #[arg(long)]
    control_rate_hz: Option<f64>,
    /// Override the scenario's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Override the scenario's depth source.
    #[arg(long, value_enum)]
    depth: Option<DepthArg>,
    /// Output folder for trace.csv and metrics.json.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write a rerun recording (.rrd) of the run: truth and estimates side by side (open
    /// it with `endotwin view FILE`).
    #[arg(long, value_name = "FILE")]
    rrd: Option<PathBuf>,
    /// Print the metrics as JSON instead of a summary.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct ViewArgs {
    /// The recording.
    file: PathBuf,
    /// Serve the web viewer over HTTP instead (no display or GPU needed here).
    #[arg(long)]
    web: bool,
    /// The native viewer's graphics backend: `gl` (also Mesa's llvmpipe software
    /// renderer; the default without a GPU) or `vulkan`.
    #[arg(long)]
    renderer: Option<String>,
}

#[derive(Args)]
struct ExperimentArgs {
    /// The paper's tasks, comma-separated (`none` for anatomies only).
    #[arg(long, default_value = "1,2,3")]
    tasks: String,
    /// Randomised anatomies (colons drawn from CT-colonography variability, seeded by --seed).
    #[arg(long, default_value_t = 0)]
    anatomies: usize,
    /// A scenario file to run as a case of its own, named by its file stem (repeatable; its
    /// relative paths from its own folder): Table I's protocol on any phantom.
    #[arg(long = "scenario-file", value_name = "FILE")]
    scenario_files: Vec<PathBuf>,
    /// Trials per case and controller.
    #[arg(long, default_value_t = 8)]
    trials: usize,
    /// Parallel trials (default: the number of CPUs).
    #[arg(long)]
    jobs: Option<usize>,
    /// Controllers to compare, comma-separated: blind, centroid, velocity-law, visual-mpc
    /// (alias no-planning), planning. A `+reduce` suffix (`planning+reduce`,
    /// `visual-mpc+reduce`) adds the loop-reduction supervisor (beyond the paper: withdraw
    /// when the FBG shape shows the shaft looping; parameters: the scenario's
    /// `controller.reduction`).
    #[arg(long, default_value = "planning,visual-mpc,velocity-law")]
    controllers: String,
    /// E_s (J) of the combined MPC for every trial (the energy-weight sweep: 0.001, 0.003,
    /// 0.01, 0.03).
    #[arg(long)]
    energy_scale_j: Option<f64>,
    /// Who decides the insertion speed in every trial: optimised (the MPC) or shared-policy.
    #[arg(long, value_parser = parse_insertion_mode)]
    insertion_mode: Option<endotwin_controller::InsertionMode>,
    /// Wall of the randomised anatomies (default: task3.toml's `tissue.model`). `compliant`
    /// runs them on the mobile colon with each anatomy's own segments and mesentery tethers.
    #[arg(long, value_enum)]
    anatomy_tissue: Option<TissueArg>,
    /// Depth source for every trial (default: each scenario's).
    #[arg(long, value_enum)]
    depth: Option<DepthArg>,
    /// Experiment seed (root of every trial's randomisation and of the anatomies).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Folder with task1.toml .. task3.toml (default: the repository's, so the command
    /// works from any folder).
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"))]
    scenarios: PathBuf,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Quick check only: goal = initial insertion + this advance (m), marked in the outputs.
    #[arg(long)]
    goal_advance_m: Option<f64>,
    /// Time limit override, simulated seconds.
    #[arg(long)]
    time_limit_s: Option<f64>,
}

#[derive(Args)]
struct BlindArgs {
    /// The scenario file.
    #[arg(long)]
    scenario: PathBuf,
    /// Number of seeds (scenario seed, seed + 1, ...).
    #[arg(long, default_value_t = 8)]
    seeds: u64,
    /// Shaft travel, m.
    #[arg(long, default_value_t = 0.5)]
    travel_m: f64,
    /// Pull the shaft back by this much after the push, m (the sigmoid reduction manoeuvre).
    #[arg(long, default_value_t = 0.0)]
    withdraw_m: f64,
    /// Insertion speed, m/s.
    #[arg(long, default_value_t = 0.02)]
    speed_m_s: f64,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Folder for per-seed traces (`blind_seed<N>.csv`) and final shapes (`shape_seed<N>.csv`).
    #[arg(long)]
    trace: Option<PathBuf>,
}

#[derive(Args)]
struct ValidateArgs {
    /// What to validate.
    #[arg(value_enum)]
    what: ValidateWhat,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Scenario for `fbg` (its endoscope, fibre and shape-sensing sections; default: the
    /// built-in Task 3 scenario with every default).
    #[arg(long)]
    scenario: Option<PathBuf>,
}

#[derive(Args)]
struct BenchArgs {
    /// What to measure.
    #[arg(value_enum)]
    what: BenchWhat,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Scenario to measure with (default: the built-in Task 3 scenario).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Depth source of `loop` (default: vden).
    #[arg(long, value_enum)]
    depth: Option<DepthArg>,
}

#[derive(Args)]
struct RenderArgs {
    /// The scenario file.
    scenario: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 100)]
    frames: usize,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Seed of the poses and noise (default: the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// Randomise lights, material and noise every few frames (VDEN training data).
    #[arg(long)]
    randomize: bool,
}

#[derive(Args)]
struct EmulateArgs {
    /// The scenario file.
    scenario: PathBuf,
    /// Override the scenario's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Also write the addresses here (JSON, or TOML when the name ends in .toml).
    #[arg(long)]
    addresses: Option<PathBuf>,
    /// Output folder: robot.toml, fbg-calibration.json, addresses.json, and on exit
    /// truth.json and truth.csv (the twin's ground truth).
    #[arg(long, default_value = "out/emulate")]
    out: PathBuf,
    /// Stop after this many wall-clock seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Stop when this file appears.
    #[arg(long)]
    stop_file: Option<PathBuf>,
    /// World seconds per wall-clock second (1 = real time; lower on a slow machine, and
    /// set the robot's clock.time_scale to match).
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    /// Hyperion command port (stream = port + 1): the instrument's 51971 / 51972 by
    /// default, ephemeral ports (with a message) when those are taken; 0 = ephemeral.
    #[arg(long, default_value_t = 51971)]
    hyperion_port: u16,
    /// MJPEG HTTP port; 0 = ephemeral.
    #[arg(long, default_value_t = 0)]
    mjpeg_port: u16,
    /// Run the world from launch (default: hold it at t = 0 until the first motion command).
    #[arg(long)]
    free_run: bool,
}

#[derive(Args)]
struct RobotArgs {
    /// The robot configuration (see config/robot.example.toml).
    #[arg(long)]
    config: PathBuf,
    /// Output folder for trace.csv and metrics.json.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override goal.insertion_m: the encoder insertion q3 (m) that ends the session.
    #[arg(long)]
    insertion_goal: Option<f64>,
    /// Override goal.time_limit_s (control seconds).
    #[arg(long)]
    time_limit: Option<f64>,
    /// Write a rerun recording of the session (the twin's layout, without truth).
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// Print the metrics as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct DepthEvalArgs {
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Frames per task.
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// The ONNX model (default: the scenarios' depth.model, assets/vden-small-int8.onnx; the float model is assets/vden-small.onnx).
    #[arg(long)]
    model: Option<PathBuf>,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Held-out anatomies (seed 9001, never trained on), reported apart; --frames views are
    /// spread over them. 0 leaves them out.
    #[arg(long, default_value_t = endotwin::depth_eval::HELDOUT_ANATOMIES)]
    anatomies: usize,
}

#[derive(Args)]
struct FaultsArgs {
    /// Scenario to start from (default: the repository's Task 3).
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/task3.toml"))]
    scenario: PathBuf,
    /// Progress each run must make beyond the initial insertion, m.
    #[arg(long, default_value_t = 0.10)]
    advance_m: f64,
    /// Only these faults (comma-separated; default: all, and the baseline `none`).
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct PhantomExportArgs {
    /// The scenario file.
    scenario: PathBuf,
    /// Output OBJ file; the centreline goes to the same name with `.centreline.csv`.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct PhantomAnatomyArgs {
    /// The anatomy's index (as `anatomyNN` in the benchmark's outputs).
    #[arg(long)]
    index: usize,
    /// The seed the anatomies are drawn from (`endotwin experiment --seed`).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The anatomy's wall (default: `task3.toml`'s).
    #[arg(long, value_enum)]
    tissue: Option<TissueArg>,
    /// Folder with task3.toml (default: the repository's).
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"))]
    scenarios: PathBuf,
    /// The scenario file to write.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct PhantomCheckArgs {
    /// The mesh file (.obj or .stl).
    mesh: PathBuf,
    /// The centreline CSV (x,y,z or s_m,x_m,y_m,z_m,radius_m per line); extracted from
    /// the mesh when absent.
    #[arg(long)]
    centreline: Option<PathBuf>,
    /// Scale from the file's units to metres (0.001 for millimetres).
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// The scope's outer diameter, in metres (default: the twin's endoscope).
    #[arg(long)]
    scope_diameter_m: Option<f64>,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct ScenarioCheckArgs {
    /// The scenario file.
    file: PathBuf,
    /// Print the fully resolved scenario as JSON.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("ENDOTWIN_LOG")
                .unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match dispatch(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn load(path: &Path) -> Result<(Scenario, PathBuf)> {
    let s = Scenario::load(path)?;
    Ok((s, Scenario::base_dir(path)))
}

fn default_task3() -> Scenario {
    let mut s = Scenario {
        name: "task3".into(),
        ..Default::default()
    };
    s.twin.phantom = endotwin_sim::config::PhantomConfig::Builtin {
        name: endotwin_sim::config::BuiltinPhantom::Task3,
    };
    s
}

/// Runs the subcommand: one function each, below.
fn dispatch(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Scenario(ScenarioCmd::Check(args)) => scenario_check(args),
        Command::Scenario(ScenarioCmd::Defaults) => scenario_defaults(),
        Command::Run(args) => run(args),
        Command::View(args) => view(args),
        Command::Experiment(args) => experiment(args),
        Command::Blind(args) => blind(args),
        Command::Validate(args) => validate(args),
        Command::Bench(args) => bench(args),
        Command::Render(args) => render(args),
        Command::Phantom(PhantomCmd::Export(args)) => phantom_export(args),
        Command::Phantom(PhantomCmd::Check(args)) => phantom_check(args),
        Command::Phantom(PhantomCmd::Anatomy(args)) => phantom_anatomy(args),
        Command::Emulate(args) => emulate(args),
        Command::Robot(args) => robot(args),
        Command::DepthEval(args) => depth_eval(args),
        Command::Faults(args) => faults(args),
    }
}

fn scenario_check(args: ScenarioCheckArgs) -> Result<ExitCode> {
    let ScenarioCheckArgs { file, json } = args;
    let s = Scenario::load(&file)?;
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&s).context("serialising the scenario")?
        );
    } else {
        println!(
            "{}: ok (scenario `{}`, seed {})",
            file.display(),
            s.name,
            s.seed
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn scenario_defaults() -> Result<ExitCode> {
    print!("{}", Scenario::defaults_toml());
    Ok(ExitCode::SUCCESS)
}

fn run(args: RunArgs) -> Result<ExitCode> {
    let RunArgs {
        scenario,
        method,
        insertion_mode,
        energy_scale_j,
        control_rate_hz,
        seed,
        depth,
        out,
        rrd,
        json,
    } = args;
    let (s, base) = load(&scenario)?;
    let opts = RunOptions {
        method,
        insertion_mode,
        energy_scale_j,
        control_rate_hz,
        seed,
        depth: depth.map(|d| match d {
            DepthArg::Vden => DepthSource::Vden,
            DepthArg::Oracle => DepthSource::Oracle,
            DepthArg::Shading => DepthSource::Shading,
        }),
        out: out.clone(),
        rrd: rrd.clone(),
        ..Default::default()
    };
    endotwin::guard::install_interrupt_handler()?;
    let r = twin_run::run_scenario(&s, &base, &opts)?;
    let m = &r.metrics;
    if json {
        println!("{}", serde_json::to_string_pretty(m)?);
    } else {
        println!(
            "{} [{} | insertion {} | depth {} | seed {}]: {}",
            m.scenario,
            m.method,
            m.insertion_mode,
            m.depth_source,
            m.seed,
            if m.success { "SUCCESS" } else { "FAILED" }
        );
        println!("  reason            {}", m.reason);
        println!(
            "  T_in              {:.1} s (progress {:.3} of {:.3} m)",
            m.t_in_s, m.progress_m, m.goal_m
        );
        println!("  L_et              {:.1} mm", m.l_et_mm);
        println!(
            "  ||e||             {:.2} +- {:.2} px ({:.3} normalised, {:.2} mm on the sensor)",
            m.e_px.mean, m.e_px.std, m.e_norm.mean, m.e_mm.mean
        );
        println!(
            "  energy            bending mean {:.4} J max {:.4} J, torsion mean {:.5} J",
            m.bending_energy_j.mean, m.bending_energy_j.max, m.torsion_energy_j.mean
        );
        println!(
            "  contact force     mean {:.3} N, max {:.3} N; max penetration {:.2} mm",
            m.contact_force_n.mean, m.contact_force_n.max, m.max_penetration_mm
        );
        println!(
            "  wall time         {:.1} s (real-time factor {:.2})",
            m.wall_time_s, m.real_time_factor
        );
        if let Some(o) = &out {
            println!(
                "  wrote             {}/trace.csv, {}/metrics.json",
                o.display(),
                o.display()
            );
        }
        if let (Some(p), Some(st)) = (&rrd, &r.recording) {
            println!(
                "  recording         {} ({:.1} MB, {:.1} MB per simulated minute)",
                p.display(),
                st.bytes as f64 * 1e-6,
                st.mb_per_sim_minute()
            );
        }
    }
    Ok(if m.success {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn view(args: ViewArgs) -> Result<ExitCode> {
    let ViewArgs {
        file,
        web,
        renderer,
    } = args;
    Ok(ExitCode::from(endotwin::record::view(
        &file,
        &endotwin::record::ViewOptions { web, renderer },
    )?))
}

fn experiment(args: ExperimentArgs) -> Result<ExitCode> {
    let ExperimentArgs {
        tasks,
        anatomies,
        scenario_files,
        trials,
        jobs,
        controllers,
        depth,
        seed,
        scenarios,
        out,
        goal_advance_m,
        time_limit_s,
        energy_scale_j,
        insertion_mode,
        anatomy_tissue,
    } = args;
    let defaults = endotwin::experiment::ExperimentOptions::default();
    let tasks: Vec<u32> = if tasks.trim() == "none" || tasks.trim().is_empty() {
        Vec::new()
    } else {
        tasks
            .split(',')
            .map(|t| {
                t.trim().parse::<u32>().map_err(|_| {
                    anyhow::anyhow!("--tasks: `{t}` is not a task number (1, 2, 3 or `none`)")
                })
            })
            .collect::<Result<_>>()?
    };
    let opts = endotwin::experiment::ExperimentOptions {
        tasks,
        anatomies,
        scenario_files,
        trials,
        jobs: jobs.unwrap_or(defaults.jobs),
        controllers: endotwin::experiment::parse_controllers(&controllers)?,
        depth: depth.map(|d| match d {
            DepthArg::Vden => DepthSource::Vden,
            DepthArg::Oracle => DepthSource::Oracle,
            DepthArg::Shading => DepthSource::Shading,
        }),
        seed,
        scenario_dir: scenarios,
        out: out.clone(),
        goal_advance_m,
        time_limit_s,
        energy_scale_j,
        insertion_mode,
        anatomy_tissue: anatomy_tissue.map(TissueArg::model),
        progress: true,
    };
    let report = endotwin::experiment::run(&opts)?;
    print!("{}", endotwin::experiment::render_table(&report));
    println!(
        "\nwrote table.md, results.csv, results.json, stats.csv, timing.json and the plots to {}",
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn blind(args: BlindArgs) -> Result<ExitCode> {
    let BlindArgs {
        scenario,
        seeds,
        travel_m,
        withdraw_m,
        speed_m_s,
        json,
        trace,
    } = args;
    let (s, base) = load(&scenario)?;
    let runs = endotwin::blind::run(
        &s,
        &base,
        seeds,
        travel_m,
        withdraw_m,
        speed_m_s,
        trace.is_some(),
    )?;
    if let Some(dir) = &trace {
        endotwin::blind::write_traces(dir, &runs)?;
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&runs)?);
    } else {
        for r in &runs {
            println!(
                "seed {:>3}: insertion {:.3} m progress {:.3} m, min efficiency {}, low (<0.3) over {:.0} mm, loop formed {}, loops true {} (first {}) fbg {} (first {}), largest {:.0} mm; force patch {:.2} N total {:.2} N; colon moved {:.0} mm, tether {:.2} N; turning true {:.0} deg fbg {:.0} deg, |writhe| {:.2}",
                r.seed, r.insertion_m, r.progress_m, r.min_efficiency.map(|v| format!("{v:.2}")).unwrap_or("-".into()), r.low_efficiency_insertion_mm, r.loop_formed,
                r.max_loops_true, r.first_loop_true_s.map(|v| format!("{v:.2} s")).unwrap_or("-".into()), r.max_loops_fbg, r.first_loop_fbg_s.map(|v| format!("{v:.2} s")).unwrap_or("-".into()),
                r.max_loop_size_true_mm, r.max_patch_force_n, r.max_total_force_n, r.max_centreline_displacement_mm, r.max_tether_force_n,
                r.max_turning_true_rad.to_degrees(), r.max_turning_fbg_rad.to_degrees(), r.max_abs_writhe_true
            );
            let ts = |v: Option<f64>| v.map(|v| format!("{v:.2} s")).unwrap_or("-".into());
            println!(
                "          stall (efficiency < 0.3) true {}, loop formed (100 mm) {}; follow-the-leader detector: FBG {}, true shape {}",
                ts(r.stall_true_s), ts(r.loop_formed_s), ts(r.stall_fbg_s), ts(r.stall_ftl_true_s)
            );
            if let (Some(a), Some(b)) = (r.at_push_end, r.at_withdrawal_end) {
                println!(
                    "          withdrawal: insertion {:.3} -> {:.3} m, progress {:.3} -> {:.3} m, colon displaced {:.0} -> {:.0} mm, tether {:.2} -> {:.2} N, turning {:.0} -> {:.0} deg",
                    a.insertion_m, b.insertion_m, a.progress_m, b.progress_m, a.colon_displacement_m * 1e3, b.colon_displacement_m * 1e3,
                    a.tether_force_n, b.tether_force_n, a.turning_true_rad.to_degrees(), b.turning_true_rad.to_degrees()
                );
            }
        }
        println!(
            "loops formed in {}/{} seeds",
            runs.iter().filter(|r| r.loop_formed).count(),
            runs.len()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn validate(args: ValidateArgs) -> Result<ExitCode> {
    let ValidateArgs {
        what,
        json,
        scenario,
    } = args;
    match what {
        ValidateWhat::Physics => validate_physics(json),
        ValidateWhat::Tissue => validate_tissue(json),
        ValidateWhat::Fbg => validate_fbg(scenario, json),
    }
}

fn validate_physics(json: bool) -> Result<ExitCode> {
    report_checks(&endotwin_sim::validate_physics::run(), 48, json)
}

fn validate_tissue(json: bool) -> Result<ExitCode> {
    report_checks(&endotwin_sim::validate_tissue::run(), 66, json)
}

/// Prints validation checks (JSON, or one line each with names padded to `name_width`); exit
/// status 1 when any failed.
fn report_checks(
    checks: &[endotwin_sim::validate_physics::Check],
    name_width: usize,
    json: bool,
) -> Result<ExitCode> {
    let ok = checks.iter().all(|c| c.pass);
    if json {
        println!("{}", serde_json::to_string_pretty(&checks)?);
    } else {
        for c in checks {
            println!(
                "{:<name_width$} measured {:>12.6e} expected {:>12.6e} rel {:>8.3} % {}",
                c.name,
                c.measured,
                c.expected,
                c.rel_error * 100.0,
                if c.pass { "ok" } else { "FAIL" }
            );
        }
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn validate_fbg(scenario: Option<PathBuf>, json: bool) -> Result<ExitCode> {
    let s = match scenario {
        Some(p) => load(&p)?.0,
        None => default_task3(),
    };
    let report = endotwin::validate_fbg::run(&s)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.summary());
    }
    Ok(if report.pass() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn bench(args: BenchArgs) -> Result<ExitCode> {
    let BenchArgs {
        what,
        json,
        scenario,
        depth,
    } = args;
    let (mut s, base) = match scenario {
        Some(p) => load(&p)?,
        None => (default_task3(), PathBuf::from(".")),
    };
    s.depth.source = match depth {
        Some(DepthArg::Oracle) => DepthSource::Oracle,
        Some(DepthArg::Shading) => DepthSource::Shading,
        Some(DepthArg::Vden) | None => DepthSource::Vden,
    };
    let value = endotwin::bench::run(
        match what {
            BenchWhat::Physics => endotwin::bench::Which::Physics,
            BenchWhat::Render => endotwin::bench::Which::Render,
            BenchWhat::Loop => endotwin::bench::Which::Loop,
            BenchWhat::Env => endotwin::bench::Which::Env,
        },
        &s,
        &base,
    )?;
    if json {
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        println!("{value:#}");
    }
    Ok(ExitCode::SUCCESS)
}

fn render(args: RenderArgs) -> Result<ExitCode> {
    let RenderArgs {
        scenario,
        frames,
        out,
        seed,
        randomize,
    } = args;
    let (s, base) = load(&scenario)?;
    let phantom = endotwin_sim::phantom::Phantom::from_config(&s.twin.phantom, &base)
        .with_context(|| format!("loading the phantom of {}", scenario.display()))?;
    let export = if randomize {
        endotwin_sim::dataset::export_randomized
    } else {
        endotwin_sim::dataset::export
    };
    let summary = export(
        &phantom,
        &s.twin.camera,
        &s.twin.lights,
        frames,
        seed.unwrap_or(s.seed),
        &out,
    )?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(ExitCode::SUCCESS)
}

fn phantom_export(args: PhantomExportArgs) -> Result<ExitCode> {
    let PhantomExportArgs { scenario, out } = args;
    let (s, base) = load(&scenario)?;
    let phantom = endotwin_sim::phantom::Phantom::from_config(&s.twin.phantom, &base)
        .with_context(|| format!("loading the phantom of {}", scenario.display()))?;
    phantom.write_obj(&out)?;
    let csv = out.with_extension("centreline.csv");
    phantom.write_centreline_csv(&csv)?;
    println!(
        "wrote {} ({} vertices, {} triangles) and {}",
        out.display(),
        phantom.mesh.vertices.len(),
        phantom.mesh.triangles.len(),
        csv.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn phantom_anatomy(args: PhantomAnatomyArgs) -> Result<ExitCode> {
    let PhantomAnatomyArgs {
        index,
        seed,
        tissue,
        scenarios,
        out,
    } = args;
    let a = endotwin_sim::anatomy::Anatomy::generate(seed, index)?;
    let s =
        endotwin::anatomy_scenario::anatomy_scenario(&a, &scenarios, tissue.map(TissueArg::model))?;
    let sh = &a.shape;
    let text = format!(
        "# Randomised anatomy {index} of seed {seed} (endotwin phantom anatomy; sim/src/anatomy.rs),\n\
         # on {}'s scope and settings. Measured: {:.3} m long, anal canal {:.0} mm (straight {:.0} mm),\n\
         # anorectal angle {:.0} deg, sigmoid {:.3} m, transverse {:.3} m, tightest bend {:.2} lumen radii,\n\
         # total turning {:.2} turns; {} draw(s).\n{}",
        scenarios.join("task3.toml").display(),
        sh.total_length_m,
        sh.anal_canal_length_m * 1e3,
        sh.anal_canal_straight_m * 1e3,
        sh.anorectal_angle_deg,
        sh.sigmoid_length_m,
        sh.transverse_length_m,
        sh.min_bend_over_radius,
        sh.turning_turns,
        a.attempts,
        s.to_toml()
    );
    std::fs::write(&out, text).with_context(|| format!("writing {}", out.display()))?;
    println!(
        "wrote {} (anatomy {index} of seed {seed}, {} wall)",
        out.display(),
        s.twin.tissue.model.as_str()
    );
    Ok(ExitCode::SUCCESS)
}

fn phantom_check(args: PhantomCheckArgs) -> Result<ExitCode> {
    let PhantomCheckArgs {
        mesh,
        centreline,
        scale,
        scope_diameter_m,
        json,
    } = args;
    let d = scope_diameter_m.unwrap_or(endotwin_sim::config::EndoscopeConfig::default().diameter_m);
    let r = endotwin::phantom_check::check(&mesh, centreline.as_deref(), scale, d)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", endotwin::phantom_check::format_report(&r));
    }
    Ok(if r.error.is_none() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn emulate(args: EmulateArgs) -> Result<ExitCode> {
    let EmulateArgs {
        scenario,
        seed,
        addresses,
        out,
        duration,
        stop_file,
        time_scale,
        hyperion_port,
        mjpeg_port,
        free_run,
    } = args;
    let (s, base) = load(&scenario)?;
    let opts = endotwin::emulate::EmulateOptions {
        seed,
        addresses,
        out,
        duration_s: duration,
        stop_file,
        time_scale,
        hyperion_port,
        mjpeg_port,
        free_run,
        ..Default::default()
    };
    let m = endotwin::emulate::run(&s, &base, &opts)?;
    println!(
        "emulator stopped ({}): world {:.1} s, progress {:.3} m (from {:.3}), max lag {:.0} ms",
        m.stop_reason, m.world_time_s, m.progress_m, m.start_progress_m, m.max_lag_ms
    );
    Ok(ExitCode::SUCCESS)
}

fn robot(args: RobotArgs) -> Result<ExitCode> {
    let RobotArgs {
        config,
        out,
        insertion_goal,
        time_limit,
        rrd,
        json,
    } = args;
    let mut cfg = endotwin::robot_config::RobotConfig::load(&config)?;
    if !cfg.ignored_tables.is_empty() {
        eprintln!(
            "note: {}: the robot does not read [{}] (the twin's tables)",
            config.display(),
            cfg.ignored_tables.join("], [")
        );
    }
    if let Some(g) = insertion_goal {
        anyhow::ensure!(
            g.is_finite() && g > 0.0,
            "--insertion-goal must be positive, got {g}"
        );
        cfg.scenario.goal.insertion_m = Some(g);
    }
    if let Some(t) = time_limit {
        anyhow::ensure!(
            t.is_finite() && t > 0.0,
            "--time-limit must be positive, got {t}"
        );
        cfg.scenario.goal.time_limit_s = t;
    }
    let base = Scenario::base_dir(&config);
    let recorder = match &rrd {
        Some(p) => Some(
            Box::new(endotwin::robot::RrdSessionRecorder::create(p, &cfg)?)
                as Box<dyn endotwin::robot::SessionRecorder>,
        ),
        None => None,
    };
    let r = endotwin::robot::run(
        &cfg,
        &base,
        endotwin::robot::RobotOptions {
            out: out.clone(),
            recorder,
            ..Default::default()
        },
    )?;
    let m = &r.metrics;
    if json {
        println!("{}", serde_json::to_string_pretty(m)?);
    } else {
        println!(
            "{} [{} | depth {}]: {}",
            m.name,
            m.method,
            m.depth_source,
            if m.success { "SUCCESS" } else { "FAILED" }
        );
        println!("  reason            {}", m.reason);
        println!(
            "  time              {:.1} s control time, {} steps, insertion q3 {:.4} m",
            m.t_in_s, m.steps, m.encoder_insertion_m
        );
        println!(
            "  ||e||             {:.2} +- {:.2} px",
            m.e_px.mean, m.e_px.std
        );
        println!(
            "  FBG energy        mean {:.4} J, max {:.4} J",
            m.fbg_energy_j.mean, m.fbg_energy_j.max
        );
        println!(
            "  clock             {} overruns (max {:.1} ms late, {} slips), time scale {}",
            m.clock.overruns, m.clock.max_late_ms, m.clock.slips, m.time_scale
        );
        println!("  devices           {} frames, {} FBG samples; errors ridden through: camera {}, fbg {}, motor retries {}", m.camera_frames, m.fbg_samples, m.camera_errors, m.fbg_errors, m.motor_retries);
    }
    Ok(if m.success {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn depth_eval(args: DepthEvalArgs) -> Result<ExitCode> {
    let DepthEvalArgs {
        json,
        frames,
        model,
        threads,
        anatomies,
    } = args;
    let r = endotwin::depth_eval::run(&endotwin::depth_eval::EvalOptions {
        frames,
        model,
        threads,
        anatomies,
    })?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", r.summary());
    }
    Ok(ExitCode::SUCCESS)
}

fn faults(args: FaultsArgs) -> Result<ExitCode> {
    let FaultsArgs {
        scenario,
        advance_m,
        only,
        json,
    } = args;
    let (s, base) = load(&scenario)?;
    endotwin::guard::install_interrupt_handler()?;
    let t = endotwin::fault_table::TableConfig {
        advance_m,
        ..Default::default()
    };
    let mut rows = vec![];
    for f in endotwin::fault_table::fault_names() {
        if !only.is_empty() && !only.iter().any(|o| o == f.as_str()) {
            continue;
        }
        if endotwin::guard::interrupted() {
            break;
        }
        let row = endotwin::fault_table::run_row(&s, &base, f, &t)?;
        eprintln!("faults: {:<20} {} ({})", row.fault, row.outcome, row.reason);
        rows.push(row);
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        print!("{}", endotwin::fault_table::format_table(&rows));
    }
    Ok(if endotwin::fault_table::pass(&rows) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
