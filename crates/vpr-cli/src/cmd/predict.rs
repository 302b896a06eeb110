//! `vpr predict --experiment`: the technique the trained classifier chooses for every query, and
//! the Recall@1 of fusing it with the base, beside the baselines it is meant to beat.

use std::path::Path;

use anyhow::Result;
use clap::Args;
use serde::Serialize;
use vpr_data::DatasetRole;
use vpr_eval::strategies::{RowKind, Strategy, TableTwo};

use vpr_pipeline::ExperimentRun;

use crate::context::Context;
use crate::experiment::ExperimentArgs;

/// Arguments of `vpr predict`.
#[derive(Debug, Args)]
pub struct PredictArgs {
    #[command(flatten)]
    exp: ExperimentArgs,
    /// Print the results as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// Recall@1 on one dataset's test split under each strategy.
#[derive(Debug, Serialize)]
struct DatasetResult {
    dataset: String,
    role: DatasetRole,
    test_queries: usize,
    base: f64,
    best_average_pair: f64,
    best_dataset_pair: f64,
    ours: f64,
    oracle: f64,
    all_fused: f64,
    /// How often each candidate was chosen on the test split.
    chosen_share: Vec<(String, f64)>,
}

/// Runs `vpr predict`.
pub fn run(ctx: &Context, args: PredictArgs) -> Result<()> {
    let pipeline = args.exp.pipeline(ctx);
    let run = ExperimentRun::open(&pipeline, args.exp.read(ctx)?)?;
    let data = run.load()?;
    let model = run.model(&args.exp.experiment)?;
    let choices = run.predictions(&model, &data)?;
    let table = run.table(&data, &choices, &[])?;
    let results = recall_at_1(&table);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    } else {
        print_table(&results, &model.path);
    }
    Ok(())
}

/// The Recall@1 of each strategy on each dataset row of Table II.
fn recall_at_1(table: &TableTwo) -> Vec<DatasetResult> {
    table
        .all_rows()
        .iter()
        .zip(&table.traces)
        .filter_map(|(row, trace)| {
            let RowKind::Dataset(role) = row.kind else {
                return None;
            };
            let r1 = |s: Strategy| {
                row.cells
                    .iter()
                    .find(|c| c.strategy == s)
                    .map_or(0.0, |c| c.recall[0])
            };
            Some(DatasetResult {
                dataset: row.name.clone(),
                role,
                test_queries: row.test_queries,
                base: r1(Strategy::Base),
                best_average_pair: r1(Strategy::BestAveragePair),
                best_dataset_pair: r1(Strategy::BestDatasetPair),
                ours: r1(Strategy::Ours),
                oracle: r1(Strategy::Oracle),
                all_fused: r1(Strategy::AllFused),
                chosen_share: table
                    .candidates
                    .iter()
                    .cloned()
                    .zip(trace.chosen_share.iter().copied())
                    .collect(),
            })
        })
        .collect()
}

fn print_table(results: &[DatasetResult], model: &Path) {
    println!("Recall@1 on each test split (model {}):", model.display());
    println!(
        "{:<22} {:>6} {:>7} {:>9} {:>9} {:>7} {:>7} {:>8}",
        "dataset", "tests", "base", "avg pair", "own pair", "ours", "oracle", "all MPF"
    );
    for r in results {
        println!(
            "{:<22} {:>6} {:>7.4} {:>9.4} {:>9.4} {:>7.4} {:>7.4} {:>8.4}",
            r.dataset,
            r.test_queries,
            r.base,
            r.best_average_pair,
            r.best_dataset_pair,
            r.ours,
            r.oracle,
            r.all_fused
        );
    }
}
