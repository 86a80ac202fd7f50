//! The `endotwin` command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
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

#[derive(Clone, Copy, ValueEnum)]
enum MethodArg {
    /// The full MPC with energy-motivated shape planning.
    Planning,
    /// Vision guidance only.
    NoPlanning,
}

#[derive(Clone, Copy, ValueEnum)]
enum DepthArg {
    /// The VDEN network (ONNX Runtime).
    Vden,
    /// The renderer's true depth (sim-only; named `oracle` in every output).
    Oracle,
}

#[derive(Subcommand)]
enum Command {
    /// Check or print scenarios.
    #[command(subcommand)]
    Scenario(ScenarioCmd),
    /// Run one navigation scenario in the twin; writes trace.csv and metrics.json to --out.
    Run {
        /// The scenario file.
        scenario: PathBuf,
        /// Override the scenario's method.
        #[arg(long, value_enum)]
        method: Option<MethodArg>,
        /// Override the scenario's seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Override the scenario's depth source.
        #[arg(long, value_enum)]
        depth: Option<DepthArg>,
        /// Output folder for trace.csv and metrics.json.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print the metrics as JSON instead of a summary.
        #[arg(long)]
        json: bool,
    },
    /// Validate the twin against analytic mechanics or the FBG reconstruction against truth.
    Validate {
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
    },
    /// Benchmarks (speed is measured here, never asserted in tests).
    Bench {
        /// What to measure.
        #[arg(value_enum)]
        what: BenchWhat,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Scenario to measure with (default: the built-in Task 3 scenario).
        #[arg(long)]
        scenario: Option<PathBuf>,
    },
    /// Render a seeded flythrough dataset (rgb/, depth/, frames.jsonl) of a scenario's phantom.
    Render {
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
    },
    /// Phantom tools.
    #[command(subcommand)]
    Phantom(PhantomCmd),
    /// Inject each fault class into a shortened Task 3 run and print what happened.
    Faults {
        /// Scenario to start from.
        #[arg(long, default_value = "scenarios/task3.toml")]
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
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum ValidateWhat {
    /// Rod mechanics: cantilevers, torsion, tendon arc, gravity sag, an insertion in Task 3.
    Physics,
    /// FBG reconstruction against the twin's truth in Task 3 (and analytic shapes).
    Fbg,
}

#[derive(Clone, Copy, ValueEnum)]
enum BenchWhat {
    /// Physics real-time factor of the default chain in Task 3.
    Physics,
    /// Camera frames per second including read-back.
    Render,
    /// Closed-loop real-time factor (twin + controller) at the camera rate.
    Loop,
}

#[derive(Subcommand)]
enum PhantomCmd {
    /// Write the mesh a scenario uses (OBJ, metres) and its centreline (CSV beside it).
    Export {
        /// The scenario file.
        scenario: PathBuf,
        /// Output OBJ file; the centreline goes to the same name with `.centreline.csv`.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum ScenarioCmd {
    /// Validate a scenario file: exits 0 if it is valid, else prints one error naming the
    /// file, line and field and exits 2.
    Check {
        /// The scenario file.
        file: PathBuf,
        /// Print the fully resolved scenario as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Print a fully commented scenario with every default.
    Defaults,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_env("ENDOTWIN_LOG").unwrap_or_else(|_| "warn".into()))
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
    let mut s = Scenario { name: "task3".into(), ..Default::default() };
    s.phantom = endotwin_sim::config::PhantomConfig::Builtin { name: endotwin_sim::config::BuiltinPhantom::Task3 };
    s
}

fn dispatch(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Scenario(ScenarioCmd::Check { file, json }) => {
            let s = Scenario::load(&file)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&s).context("serialising the scenario")?);
            } else {
                println!("{}: ok (scenario `{}`, seed {})", file.display(), s.name, s.seed);
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Scenario(ScenarioCmd::Defaults) => {
            print!("{}", Scenario::defaults_toml());
            Ok(ExitCode::SUCCESS)
        }
        Command::Run { scenario, method, seed, depth, out, json } => {
            let (s, base) = load(&scenario)?;
            let opts = RunOptions {
                method: method.map(|m| match m {
                    MethodArg::Planning => Method::Planning,
                    MethodArg::NoPlanning => Method::NoPlanning,
                }),
                seed,
                depth: depth.map(|d| match d {
                    DepthArg::Vden => DepthSource::Vden,
                    DepthArg::Oracle => DepthSource::Oracle,
                }),
                out: out.clone(),
                ..Default::default()
            };
            endotwin::guard::install_interrupt_handler()?;
            let r = twin_run::run_scenario(&s, &base, &opts)?;
            let m = &r.metrics;
            if json {
                println!("{}", serde_json::to_string_pretty(m)?);
            } else {
                println!("{} [{} | depth {} | seed {}]: {}", m.scenario, m.method, m.depth_source, m.seed, if m.success { "SUCCESS" } else { "FAILED" });
                println!("  reason            {}", m.reason);
                println!("  T_in              {:.1} s (progress {:.3} of {:.3} m)", m.t_in_s, m.progress_m, m.goal_m);
                println!("  L_et              {:.1} mm", m.l_et_mm);
                println!("  ||e||             {:.2} +- {:.2} px ({:.3} normalised, {:.2} mm on the sensor)", m.e_px.mean, m.e_px.std, m.e_norm.mean, m.e_mm.mean);
                println!("  energy            bending mean {:.4} J max {:.4} J, torsion mean {:.5} J", m.bending_energy_j.mean, m.bending_energy_j.max, m.torsion_energy_j.mean);
                println!("  contact force     mean {:.3} N, max {:.3} N; max penetration {:.2} mm", m.contact_force_n.mean, m.contact_force_n.max, m.max_penetration_mm);
                println!("  wall time         {:.1} s (real-time factor {:.2})", m.wall_time_s, m.real_time_factor);
                if let Some(o) = &out {
                    println!("  wrote             {}/trace.csv, {}/metrics.json", o.display(), o.display());
                }
            }
            Ok(if m.success { ExitCode::SUCCESS } else { ExitCode::from(1) })
        }
        Command::Validate { what: ValidateWhat::Physics, json, .. } => {
            let checks = endotwin_sim::validate_physics::run();
            let ok = checks.iter().all(|c| c.pass);
            if json {
                println!("{}", serde_json::to_string_pretty(&checks)?);
            } else {
                for c in &checks {
                    println!("{:<48} measured {:>12.6e} expected {:>12.6e} rel {:>8.3} % {}", c.name, c.measured, c.expected, c.rel_error * 100.0, if c.pass { "ok" } else { "FAIL" });
                }
            }
            Ok(if ok { ExitCode::SUCCESS } else { ExitCode::from(1) })
        }
        Command::Validate { what: ValidateWhat::Fbg, json, scenario } => {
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
            Ok(if report.pass() { ExitCode::SUCCESS } else { ExitCode::from(1) })
        }
        Command::Bench { what, json, scenario } => {
            let (s, base) = match scenario {
                Some(p) => load(&p)?,
                None => (default_task3(), PathBuf::from(".")),
            };
            let value = endotwin::bench::run(match what {
                BenchWhat::Physics => endotwin::bench::Which::Physics,
                BenchWhat::Render => endotwin::bench::Which::Render,
                BenchWhat::Loop => endotwin::bench::Which::Loop,
            }, &s, &base)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&value)?);
            } else {
                println!("{value:#}");
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Render { scenario, frames, out, seed } => {
            let (s, base) = load(&scenario)?;
            let phantom = endotwin_sim::phantom::Phantom::from_config(&s.phantom, &base).with_context(|| format!("loading the phantom of {}", scenario.display()))?;
            let summary = endotwin_sim::dataset::export(&phantom, &s.camera, &s.lights, frames, seed.unwrap_or(s.seed), &out)?;
            println!("{}", serde_json::to_string_pretty(&summary)?);
            Ok(ExitCode::SUCCESS)
        }
        Command::Faults { scenario, advance_m, only, json } => {
            let (s, base) = load(&scenario)?;
            endotwin::guard::install_interrupt_handler()?;
            let t = endotwin::fault_table::TableConfig { advance_m, ..Default::default() };
            let mut rows = vec![];
            for f in endotwin::fault_table::fault_names() {
                if !only.is_empty() && !only.iter().any(|o| o == f) {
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
            Ok(if endotwin::fault_table::pass(&rows) { ExitCode::SUCCESS } else { ExitCode::from(1) })
        }
        Command::Phantom(PhantomCmd::Export { scenario, out }) => {
            let (s, base) = load(&scenario)?;
            let phantom = endotwin_sim::phantom::Phantom::from_config(&s.phantom, &base).with_context(|| format!("loading the phantom of {}", scenario.display()))?;
            phantom.write_obj(&out)?;
            let csv = out.with_extension("centreline.csv");
            phantom.write_centreline_csv(&csv)?;
            println!("wrote {} ({} vertices, {} triangles) and {}", out.display(), phantom.mesh.vertices.len(), phantom.mesh.triangles.len(), csv.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}
