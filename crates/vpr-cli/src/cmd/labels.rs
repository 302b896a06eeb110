//! `vpr labels --experiment`: the multi-hot labels of an experiment's datasets, stored in the
//! artifact store, with Table I and per-pair statistics.

use anyhow::Result;
use clap::Args;
use serde::Serialize;
use vpr_data::DatasetRole;
use vpr_labels::{Stats, TableOne};
use vpr_pipeline::ExperimentRun;

use crate::context::Context;
use crate::experiment::ExperimentArgs;

/// Arguments of `vpr labels`.
#[derive(Debug, Args)]
pub struct LabelsArgs {
    #[command(flatten)]
    exp: ExperimentArgs,
    /// Print the statistics as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// One dataset's outcome.
#[derive(Debug, Serialize)]
struct DatasetReport {
    dataset: String,
    role: DatasetRole,
    table_one: TableOne,
    /// Statistics over the test split's queries (all of them, as the test set keeps them).
    test: Stats,
    /// Statistics over every query.
    all: Stats,
}

/// Runs `vpr labels`.
pub fn run(ctx: &Context, args: LabelsArgs) -> Result<()> {
    let pipeline = args.exp.pipeline(ctx);
    let run = ExperimentRun::open(&pipeline, args.exp.read(ctx)?)?;
    let mut reports = Vec::new();
    for d in run.datasets() {
        let labels = run.labels(&d.sd)?;
        let splits = run.splits(d);
        let all: Vec<usize> = (0..d.sd.ds.n_queries()).collect();
        let test: Vec<usize> = splits.test.clone().collect();
        reports.push(DatasetReport {
            dataset: d.entry.name.clone(),
            role: d.role,
            table_one: labels.table_one(&splits),
            test: labels.stats(&test),
            all: labels.stats(&all),
        });
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        for r in &reports {
            print_report(r);
        }
    }
    Ok(())
}

fn print_report(r: &DatasetReport) {
    let t = &r.table_one;
    println!(
        "{} ({:?}): queries train/val/test {}/{}/{}, curated {}/{}/{}",
        r.dataset,
        r.role,
        t.all.train,
        t.all.val,
        t.all.test,
        t.curated.train,
        t.curated.val,
        t.curated.test
    );
    println!(
        "  all {} queries: base R@1 {:.4}, MPF of all {:.4}, oracle of pairs {:.4}",
        r.all.queries, r.all.base_recall_at_1, r.all.all_fused_recall_at_1, r.all.oracle
    );
    println!(
        "  {:<24} {:>9} {:>8} {:>7}",
        "candidate", "pair R@1", "alone", "unique"
    );
    for p in &r.all.pairs {
        println!(
            "  {:<24} {:>9.4} {:>8.4} {:>7}",
            p.candidate, p.positive_rate, p.alone_recall_at_1, p.unique_solves
        );
    }
}
