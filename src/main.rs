//! The `circumspect` command-line tool: scenes as JSON, rendered contact sheets, adapter
//! info, and MCAP dataset dumps.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod config_args;
mod render_cmd;
mod scene_cmd;

/// circumspect: simulation and rendering for active scene understanding.
#[derive(Debug, Parser)]
#[command(name = "circumspect", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print one scene's ground truth, cameras and labels as JSON.
    Scene(scene_cmd::SceneArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Scene(args) => scene_cmd::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
