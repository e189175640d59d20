//! The `circumspect` command-line tool: scenes as JSON, rendered contact sheets, adapter
//! info, MCAP dataset dumps, and the merging of dumps made apart into one data set.

// The doc comments of the clap structs are the `--help` texts: plain words, no backticks.
#![allow(clippy::doc_markdown)]

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod config_args;
mod dump_cmd;
mod merge_cmd;
mod output_lock;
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
    /// Render every view of one scene to contact sheets: color.png, depth.png, mask.png.
    Render(render_cmd::RenderArgs),
    /// Print the graphics adapter, backend, driver, and the circumspect and wgpu versions.
    Info(render_cmd::InfoArgs),
    /// Dump scenes with every view to MCAP shards plus a manifest (resumable, deterministic).
    Dump(dump_cmd::DumpArgs),
    /// Merge dumps of consecutive scene ranges, made apart, into one data set (as one dump).
    ///
    /// The result is byte for byte what one dump of the whole range writes.
    /// The parts must share config, seed, shard size, depth encoding and circumspect version,
    /// and their ranges must tile one range without gap or overlap, each part starting on a
    /// shard boundary of it. Every shard is checked against its part's sha256 first; then the
    /// shards are hard-linked into --out under the merged numbering (copied where --out is on
    /// another filesystem; --move renames them), and --out/manifest.json is written last.
    Merge(merge_cmd::MergeArgs),
}

/// Print a line to stdout; a closed pipe (`| head`) is not an error.
pub(crate) fn print_stdout(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Scene(args) => scene_cmd::run(args),
        Command::Render(args) => render_cmd::run(args),
        Command::Info(args) => render_cmd::run_info(args),
        Command::Dump(args) => dump_cmd::run(args),
        Command::Merge(args) => merge_cmd::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
