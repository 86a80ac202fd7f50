//! The `endotwin` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use endotwin::scenario::Scenario;

/// endotwin: a digital twin for autonomous navigation of a robotic flexible endoscope.
///
/// Scenarios are TOML files (see `endotwin scenario defaults`). Units are SI.
#[derive(Parser)]
#[command(name = "endotwin", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check or print scenarios.
    #[command(subcommand)]
    Scenario(ScenarioCmd),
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
    }
}
