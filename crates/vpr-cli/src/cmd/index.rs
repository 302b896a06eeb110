//! `vpr index build`: the reference database of the online path — every technique's reference
//! descriptors of one dataset and the experiment's trained model, in one folder.

use std::path::PathBuf;

use anyhow::{Context as _, Result, bail};
use clap::{Args, Subcommand};
use vpr_data::DatasetRole;
use vpr_localize::{Database, Provenance, References};

use crate::context::Context;
use crate::evaluation;
use crate::experiment::{self, DatasetData, ExperimentArgs};
use crate::pipeline::{self, Side, StageDataset};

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

/// The candidate with the most Recall@1 over the combined datasets' training queries, ties to
/// the lower index: the best average pair of the paper.
fn best_average_pair(data: &[DatasetData], n_candidates: usize) -> usize {
    let hits = |c: usize| -> usize {
        data.iter()
            .filter(|d| d.role == DatasetRole::Combined)
            .map(|d| {
                d.splits
                    .train
                    .clone()
                    .filter(|&q| d.labels.pairs[[q, c]] == 1)
                    .count()
            })
            .sum()
    };
    (0..n_candidates)
        .max_by_key(|&c| (hits(c), std::cmp::Reverse(c)))
        .unwrap_or(0)
}

fn build(ctx: &Context, args: BuildArgs) -> Result<()> {
    let exp = args.exp.read(ctx)?;
    let data = experiment::load(ctx, &exp, &args.exp.vpr_bench_dir(ctx))?;
    let model = evaluation::model(ctx, &exp, &data, &args.exp.experiment)?;
    let entry = match &args.dataset {
        Some(name) => ctx.manifests()?.dataset(name)?.clone(),
        None => exp
            .datasets
            .iter()
            .find(|(_, role)| *role == DatasetRole::Unseen)
            .or(exp.datasets.last())
            .map(|(entry, _)| entry.clone())
            .context("the experiment has no dataset")?,
    };
    let sd = StageDataset::open_entry(ctx, &entry)?;

    let mut techniques = vec![&exp.base];
    if exp.features.name != exp.base.name {
        techniques.push(&exp.features);
    }
    techniques.extend(&exp.candidates);
    let mut described = Vec::new();
    for t in techniques {
        let built = pipeline::build(
            ctx,
            t,
            &toml::Table::new(),
            &pipeline::Training::Experiment(&exp),
        )?;
        if matches!(built, pipeline::Built::Precomputed { .. }) {
            bail!(
                "technique `{}` is a VPR-Bench import (scores of VPR-Bench's queries only): the online path needs techniques that describe images",
                t.name
            );
        }
        let refs = pipeline::descriptors(ctx, &sd, &t.name, &built, Side::Ref)?;
        described.push((t.name.as_str(), pipeline::fingerprint(&built), refs));
    }
    let refs: Vec<References<'_>> = described
        .iter()
        .map(|(name, fingerprint, refs)| References {
            name,
            fingerprint: fingerprint.clone(),
            descriptors: refs.view(),
        })
        .collect();
    let candidates = evaluation::candidate_names(&exp);
    let static_pair = candidates[best_average_pair(&data, candidates.len())].clone();
    let index = Database::write(
        &args.out,
        Provenance {
            experiment: exp.params.name.clone(),
            dataset: entry.name.clone(),
            dataset_checksum: sd.checksum.clone(),
            base: exp.base.name.clone(),
            features: exp.features.name.clone(),
            candidates,
            static_pair,
        },
        &refs,
        &model.bytes,
    )?;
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
