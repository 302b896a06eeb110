//! `vpr index build`: the reference database of the online path — every technique's reference
//! descriptors of one dataset and the experiment's trained model, in one folder.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};
use vpr_pipeline::ExperimentRun;

use crate::context::Context;
use crate::experiment::ExperimentArgs;

/// `vpr index …`.
#[derive(Debug, Subcommand)]
pub enum IndexCommand {
    /// Build a reference database for `vpr localize`.
    Build(BuildArgs),
}

/// Arguments of `vpr index build`.
#[derive(Debug, Args)]
pub struct BuildArgs {
    #[command(flatten)]
    exp: ExperimentArgs,
    /// The reference dataset (a name in datasets.toml); by default the experiment's first
    /// unseen dataset, else its last one.
    #[arg(long)]
    dataset: Option<String>,
    /// The database folder to write.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `vpr index …`.
pub fn run(ctx: &Context, command: IndexCommand) -> Result<()> {
    match command {
        IndexCommand::Build(args) => build(ctx, args),
    }
}

fn build(ctx: &Context, args: BuildArgs) -> Result<()> {
    let pipeline = args.exp.pipeline(ctx);
    let run = ExperimentRun::open(&pipeline, args.exp.read(ctx)?)?;
    let data = run.load()?;
    let model = run.model(&args.exp.experiment)?;
    let entry = match &args.dataset {
        Some(name) => ctx.manifests()?.dataset(name)?.clone(),
        None => run.default_database_dataset()?.clone(),
    };
    let index = run.write_database(&data, &model, &entry, &args.out)?;
    println!(
        "database {}: {} references of {} for {} techniques (base {}, static pair {})",
        args.out.display(),
        index.n_refs,
        index.dataset,
        index.techniques.len(),
        index.base,
        index.static_pair
    );
    Ok(())
}
