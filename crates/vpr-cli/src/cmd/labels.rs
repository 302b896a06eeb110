//! `vpr labels --experiment`: the multi-hot labels of an experiment's datasets, stored in the
//! artifact store, with Table I and per-pair statistics.

use std::path::Path;

use anyhow::Result;
use clap::Args;
use ndarray::Array2;
use serde::Serialize;
use serde_json::json;
use vpr_data::{ArtifactKey, DatasetRole, Experiment, Splits, TechniqueEntry};
use vpr_labels::{Labels, Stats, TableOne, label};

use crate::context::Context;
use crate::experiment::ExperimentArgs;
use crate::pipeline::{self, StageDataset};

/// Bumped whenever the labels' definition changes.
const LABELS_VERSION: u32 = 1;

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
    let experiment = args.exp.read(ctx)?;
    let mut reports = Vec::new();
    for (entry, role) in &experiment.datasets {
        let sd = StageDataset::open_entry(ctx, entry)?;
        let labels = dataset_labels(ctx, &args.exp.vpr_bench_dir(ctx), &experiment, &sd)?;
        let ds = &sd.ds;
        let splits = Splits::for_role(*role, ds.n_queries(), experiment.split);
        let all: Vec<usize> = (0..ds.n_queries()).collect();
        let test: Vec<usize> = splits.test.clone().collect();
        reports.push(DatasetReport {
            dataset: entry.name.clone(),
            role: *role,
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

/// The labels of one dataset, computed from its (stored or computed) similarity matrices and
/// stored.
pub(crate) fn dataset_labels(
    ctx: &Context,
    vpr_bench_dir: &Path,
    experiment: &Experiment,
    sd: &StageDataset,
) -> Result<Labels> {
    let ds = &sd.ds;
    let base = similarity(ctx, vpr_bench_dir, experiment, &experiment.base, sd)?;
    let candidates = experiment
        .candidates
        .iter()
        .map(|t| {
            Ok((
                t.name.as_str(),
                similarity(ctx, vpr_bench_dir, experiment, t, sd)?,
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    let views: Vec<_> = candidates.iter().map(|(n, m)| (*n, m.view())).collect();
    let labels = label(
        (&experiment.base.name, base.view()),
        &views,
        ds.ground_truth(),
    )?;
    let determinants = json!({
        "version": LABELS_VERSION,
        "base": experiment.base.name,
        "candidates": labels.candidates,
        // The dataset's identity covers its ground truth's rows (not the file's bytes, which
        // differ between a pickle numpy wrote and one the toolkit derived).
        "dataset": sd.checksum,
    });
    let key = |kind: &str| ArtifactKey::new(ds.name(), "labels", kind, &determinants);
    ctx.store.save_array(&key("pairs"), &labels.pairs)?;
    ctx.store.save_array(&key("alone"), &labels.alone)?;
    ctx.store.save_array(&key("all-fused"), &labels.all_fused)?;
    Ok(labels)
}

/// A technique's similarity matrix on a dataset, through the artifact store.
fn similarity(
    ctx: &Context,
    vpr_bench_dir: &Path,
    experiment: &Experiment,
    technique: &TechniqueEntry,
    sd: &StageDataset,
) -> Result<Array2<f32>> {
    let built = pipeline::build(
        ctx,
        technique,
        &toml::Table::new(),
        &pipeline::Training::Experiment(experiment),
    )?;
    pipeline::similarity(ctx, sd, &technique.name, &built, vpr_bench_dir)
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
