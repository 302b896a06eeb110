//! `vpr predict --experiment`: the technique the trained classifier chooses for every query, and
//! the Recall@1 of fusing it with the base, beside the baselines it is meant to beat.

use std::path::Path;

use anyhow::{Result, bail};
use clap::Args;
use ndarray::Array1;
use serde::Serialize;
use vpr_classifier::Classifier;
use vpr_classifier::features::difference_features;
use vpr_data::{ArtifactKey, DatasetRole};

use crate::context::Context;
use crate::experiment::{self, DatasetData, ExperimentArgs};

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
    let exp = args.exp.read(ctx)?;
    let data = experiment::load(ctx, &exp, &args.exp.vpr_bench_dir)?;
    let key = experiment::model_key(&exp, &data);
    let model_path = ctx.store.path(&key, "safetensors");
    let Some(bytes) = ctx.store.load_bytes(&key, "safetensors")? else {
        bail!(
            "no trained model of experiment `{}` for these datasets at {} (run `vpr train --experiment {}`)",
            exp.params.name,
            model_path.display(),
            args.exp.experiment
        );
    };
    let model = Classifier::from_bytes(&model_path, &bytes)?;
    let candidates: Vec<String> = exp.candidates.iter().map(|t| t.name.clone()).collect();
    model.check_techniques(&model_path, &exp.base.name, &candidates)?;

    let chosen: Vec<Vec<usize>> = data
        .iter()
        .map(|d| {
            let pairs: Vec<(usize, usize)> = d.base_top1.iter().copied().enumerate().collect();
            let f = difference_features(
                &model.pca,
                model.config.difference,
                d.queries.view(),
                d.refs.view(),
                &pairs,
            )?;
            let logits = model.logits_batch(f.view());
            Ok(logits.outer_iter().map(|l| model.choose(l)).collect())
        })
        .collect::<Result<_>>()?;
    for (d, c) in data.iter().zip(&chosen) {
        let key = ArtifactKey::new(
            d.sd.ds.name(),
            &exp.params.name,
            "predictions",
            &key.fingerprint,
        );
        ctx.store
            .save_array(&key, &Array1::from_iter(c.iter().map(|&i| i as i64)))?;
    }
    let results = evaluate(&data, &chosen, &candidates);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    } else {
        print_table(&results, &model_path);
    }
    Ok(())
}

/// Share of `queries` that pair column `c` of `d` localises.
fn pair_rate(d: &DatasetData, queries: &[usize], c: usize) -> f64 {
    queries
        .iter()
        .filter(|&&q| d.labels.pairs[[q, c]] == 1)
        .count() as f64
        / queries.len().max(1) as f64
}

fn best(rates: impl Iterator<Item = f64>) -> usize {
    rates
        .enumerate()
        .fold(
            (0, f64::NEG_INFINITY),
            |b, (i, r)| if r > b.1 { (i, r) } else { b },
        )
        .0
}

fn evaluate(
    data: &[DatasetData],
    chosen: &[Vec<usize>],
    candidates: &[String],
) -> Vec<DatasetResult> {
    let n = candidates.len();
    // The best average pair: the highest Recall@1 over the combined training queries.
    let train: Vec<(&DatasetData, Vec<usize>)> = data
        .iter()
        .filter(|d| d.role == DatasetRole::Combined)
        .map(|d| (d, d.splits.train.clone().collect()))
        .collect();
    let total: usize = train.iter().map(|(_, q)| q.len()).sum();
    let average = best((0..n).map(|c| {
        train
            .iter()
            .map(|(d, q)| pair_rate(d, q, c) * q.len() as f64)
            .sum::<f64>()
            / total.max(1) as f64
    }));
    data.iter()
        .zip(chosen)
        .map(|(d, chosen)| {
            let test: Vec<usize> = d.splits.test.clone().collect();
            let own: Vec<usize> = d.splits.train.clone().collect();
            let specific = if own.is_empty() {
                average
            } else {
                best((0..n).map(|c| pair_rate(d, &own, c)))
            };
            let rate = |hit: &dyn Fn(usize) -> bool| {
                test.iter().filter(|&&q| hit(q)).count() as f64 / test.len().max(1) as f64
            };
            let solvable = d.labels.solvable();
            DatasetResult {
                dataset: d.name.clone(),
                role: d.role,
                test_queries: test.len(),
                base: rate(&|q| d.labels.alone[[q, 0]] == 1),
                best_average_pair: pair_rate(d, &test, average),
                best_dataset_pair: pair_rate(d, &test, specific),
                ours: rate(&|q| d.labels.pairs[[q, chosen[q]]] == 1),
                oracle: rate(&|q| solvable[q]),
                all_fused: rate(&|q| d.labels.all_fused[q] == 1),
                chosen_share: (0..n)
                    .map(|c| {
                        (
                            candidates[c].clone(),
                            test.iter().filter(|&&q| chosen[q] == c).count() as f64
                                / test.len().max(1) as f64,
                        )
                    })
                    .collect(),
            }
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
