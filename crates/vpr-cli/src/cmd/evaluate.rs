//! `vpr evaluate --experiment --out DIR [--seeds K]`: the experiment's report numbers, computed
//! from the stored matrices, labels, predictions and the other seeds' models, into
//! `DIR/report.json`; the measured compute cost of every strategy into `DIR/costs.json`.

use std::path::PathBuf;

use anyhow::{Context as _, Result};
use clap::Args;
use vpr_pipeline::ExperimentRun;

use crate::cmd::write_json;
use crate::context::Context;
use crate::experiment::{ExperimentArgs, SeedsArgs};

/// Arguments of `vpr evaluate`.
#[derive(Debug, Args)]
pub struct EvaluateArgs {
    #[command(flatten)]
    exp: ExperimentArgs,
    #[command(flatten)]
    seeds: SeedsArgs,
    /// The results folder (created if needed).
    #[arg(long)]
    out: PathBuf,
}

/// Runs `vpr evaluate`.
pub fn run(ctx: &Context, args: EvaluateArgs) -> Result<()> {
    let pipeline = args.exp.pipeline(ctx);
    let run = ExperimentRun::open(&pipeline, args.exp.read(ctx)?)?;
    let data = run.load()?;
    let model = run.model(&args.exp.experiment)?;
    let choices = run.load_predictions(&model, &data, &args.exp.experiment)?;
    let others = run.seed_choices(&data, usize::from(args.seeds.seeds), &args.exp.experiment)?;
    let table = run.table(&data, &choices, &others)?;
    let fusion = run.experiment().params.fusion;
    match &table.shortlist {
        // Each pair's and all fused's queries, on every dataset.
        Some(s) => ctx.say(format!(
            "{} over every strategy's fusion: {}",
            s.fusion, s.stats
        )),
        None if !fusion.is_mpf() => ctx.say(format!(
            "{fusion} covers every reference of every dataset: MPF's figures"
        )),
        None => {}
    }
    let costs = run.costs(&data, &table, &model)?;
    let examples = run.examples(&data, &choices, vpr_pipeline::EXAMPLES_PER_DATASET)?;
    let report = run.report(&data, table, examples);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    write_json(ctx, &args.out.join("report.json"), &report)?;
    write_json(ctx, &args.out.join("costs.json"), &costs)?;
    Ok(())
}
