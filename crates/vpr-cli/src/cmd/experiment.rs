//! `vpr experiment check`: the preflight of an experiment, listing everything it needs but
//! lacks (dataset folders, model files, VPR-Bench matrices), each with where it goes and how
//! to get it, before any stage runs.

use anyhow::{Result, bail};
use clap::{Args, Subcommand};

use crate::context::Context;
use crate::experiment::ExperimentArgs;
use crate::pipeline;

/// Experiment commands.
#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// List everything an experiment needs but lacks (exit 1), or print `ready` (exit 0).
    Check(CheckArgs),
}

/// Arguments of `vpr experiment check`.
#[derive(Debug, Args)]
pub struct CheckArgs {
    #[command(flatten)]
    exp: ExperimentArgs,
}

/// Runs an experiment command.
pub fn run(ctx: &Context, command: ExperimentCommand) -> Result<()> {
    match command {
        ExperimentCommand::Check(args) => check(ctx, args),
    }
}

/// Prints each missing item on stdout (`missing: …`), then fails; or prints `ready`.
fn check(ctx: &Context, args: CheckArgs) -> Result<()> {
    let experiment = args.exp.read(ctx)?;
    let bench = &args.exp.vpr_bench_dir;
    let missing = experiment.missing(&ctx.data_root, |t| pipeline::needed_files(t, bench));
    if missing.is_empty() {
        println!("ready");
        return Ok(());
    }
    for m in &missing {
        println!("missing: {m}");
    }
    bail!(
        "experiment `{}` is not ready: {} missing (listed above; data root {})",
        experiment.params.name,
        if missing.len() == 1 {
            "1 thing".to_owned()
        } else {
            format!("{} things", missing.len())
        },
        ctx.data_root.display()
    )
}
