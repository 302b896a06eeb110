//! `vpr experiment check`: the preflight of an experiment, listing everything it needs but
//! lacks (dataset folders, model files, VPR-Bench matrices), each with where it goes and how
//! to get it, before any stage runs. `vpr experiment similarity`: every technique's
//! descriptors and similarity matrix on every dataset, computed once into the store.

use std::time::Instant;

use anyhow::{Result, bail};
use clap::{Args, Subcommand};

use vpr_pipeline::{ExperimentRun, Side};

use crate::context::Context;
use crate::experiment::ExperimentArgs;

/// Experiment commands.
#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// List everything an experiment needs but lacks (exit 1), or print `ready` (exit 0).
    Check(CheckArgs),
    /// Describe every dataset with every technique of the experiment and compute their
    /// similarity matrices (what the store already holds is not computed again).
    Similarity(CheckArgs),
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
        ExperimentCommand::Similarity(args) => similarity(ctx, args),
    }
}

/// Every technique's matrix on every dataset, and the features technique's descriptors.
fn similarity(ctx: &Context, args: CheckArgs) -> Result<()> {
    let pipeline = args.exp.pipeline(ctx);
    let run = ExperimentRun::open(&pipeline, args.exp.read(ctx)?)?;
    let exp = run.experiment();
    let techniques: Vec<_> = [&exp.base].into_iter().chain(&exp.candidates).collect();
    for d in run.datasets() {
        for t in &techniques {
            let start = Instant::now();
            let m = run.similarity(&d.sd, t)?;
            println!(
                "{} {}: {}x{} similarity matrix ({:.1}s)",
                d.entry.name,
                t.name,
                m.nrows(),
                m.ncols(),
                start.elapsed().as_secs_f64()
            );
        }
        let features = run.built(&exp.features)?;
        for side in [Side::Query, Side::Ref] {
            pipeline.ensure_descriptors(&d.sd, &exp.features.name, features, side)?;
        }
    }
    Ok(())
}

/// Prints each missing item on stdout (`missing: …`), then fails; or prints `ready`.
fn check(ctx: &Context, args: CheckArgs) -> Result<()> {
    let experiment = args.exp.read(ctx)?;
    let bench = &args.exp.vpr_bench_dir(ctx);
    let missing = experiment.missing(&ctx.data_root, |t| vpr_pipeline::needed_files(t, bench));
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
