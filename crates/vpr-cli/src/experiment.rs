//! An experiment's data assembled for the classifier: per dataset, its splits, labels, the
//! feature technique's descriptors and the base technique's top-1 retrievals.

use std::path::Path;

use anyhow::{Context as _, Result};
use ndarray::{Array2, Axis, concatenate};
use serde_json::json;
use vpr_classifier::Difference;
use vpr_data::{ArtifactKey, DatasetRole, Experiment, Splits};
use vpr_labels::Labels;

use crate::cmd::labels::dataset_labels;
use crate::context::Context;
use crate::pipeline::{self, Side, StageDataset};

/// The arguments every experiment command takes.
#[derive(Debug, clap::Args)]
pub struct ExperimentArgs {
    /// The experiment: a name under data-manifests/experiments/ or a path to its TOML.
    #[arg(long)]
    pub experiment: String,
    /// VPR-Bench's files, for techniques of kind `vpr-bench-precomputed` (default: VPR-Bench's
    /// archive unpacked in the cache by `vpr data source vpr-bench`).
    #[arg(long = "vpr-bench-dir", env = "VPR_BENCH_DIR")]
    pub vpr_bench: Option<std::path::PathBuf>,
}

impl ExperimentArgs {
    /// The folder of VPR-Bench's files.
    pub fn vpr_bench_dir(&self, ctx: &Context) -> std::path::PathBuf {
        ctx.vpr_bench_dir(self.vpr_bench.as_deref())
    }

    /// Reads and validates the experiment.
    pub fn read(&self, ctx: &Context) -> Result<Experiment> {
        Ok(ctx.manifests()?.experiment(&self.experiment)?)
    }
}

/// One dataset of an experiment, ready for training and prediction.
pub struct DatasetData {
    /// The dataset's name.
    pub name: String,
    /// Combined or unseen.
    pub role: DatasetRole,
    /// The dataset and its checksum.
    pub sd: StageDataset,
    /// Its query splits.
    pub splits: Splits,
    /// Its labels.
    pub labels: Labels,
    /// The feature technique's query descriptors.
    pub queries: Array2<f32>,
    /// The feature technique's reference descriptors.
    pub refs: Array2<f32>,
    /// The base technique's top-1 reference of each query.
    pub base_top1: Vec<usize>,
}

/// Loads (computing what the artifact store lacks) every dataset of `experiment`.
pub fn load(
    ctx: &Context,
    experiment: &Experiment,
    vpr_bench_dir: &Path,
) -> Result<Vec<DatasetData>> {
    let training = pipeline::Training::Experiment(experiment);
    let features = pipeline::build(ctx, &experiment.features, &toml::Table::new(), &training)?;
    let base = pipeline::build(ctx, &experiment.base, &toml::Table::new(), &training)?;
    experiment
        .datasets
        .iter()
        .map(|(entry, role)| {
            let sd = StageDataset::open_entry(ctx, entry)?;
            let labels = dataset_labels(ctx, vpr_bench_dir, experiment, &sd)?;
            let name = &experiment.features.name;
            let queries = pipeline::descriptors(ctx, &sd, name, &features, Side::Query)?;
            let refs = pipeline::descriptors(ctx, &sd, name, &features, Side::Ref)?;
            let base_sim =
                pipeline::similarity(ctx, &sd, &experiment.base.name, &base, vpr_bench_dir)?;
            let base_top1 = vpr_classifier::features::top1(base_sim.view());
            let splits = Splits::for_role(*role, sd.ds.n_queries(), experiment.split);
            Ok(DatasetData {
                name: entry.name.clone(),
                role: *role,
                sd,
                splits,
                labels,
                queries,
                refs,
                base_top1,
            })
        })
        .collect()
}

/// The difference sign an experiment asks for.
#[cfg_attr(not(feature = "train"), allow(dead_code))]
pub fn difference(experiment: &Experiment) -> Difference {
    match experiment.params.classifier.difference.as_str() {
        "ref-minus-query" => Difference::RefMinusQuery,
        _ => Difference::QueryMinusRef,
    }
}

/// The rows PCA is fitted on: the feature descriptors of the training split's queries and of
/// the references in the same share of each combined dataset (the split is geographic, so those
/// are the places the training queries see).
#[cfg_attr(not(feature = "train"), allow(dead_code))]
pub fn pca_rows(data: &[DatasetData]) -> Result<Array2<f32>> {
    let mut parts = Vec::new();
    for d in data.iter().filter(|d| d.role == DatasetRole::Combined) {
        let n_refs = d.refs.nrows();
        let share = d.splits.train.len() as f64 / d.sd.ds.n_queries().max(1) as f64;
        let ref_end = ((n_refs as f64) * share).round() as usize;
        parts.push(
            d.queries
                .slice_axis(Axis(0), d.splits.train.clone().into())
                .to_owned(),
        );
        parts.push(d.refs.slice_axis(Axis(0), (0..ref_end).into()).to_owned());
    }
    let views: Vec<_> = parts.iter().map(|p| p.view()).collect();
    concatenate(Axis(0), &views)
        .context("no training rows for PCA: the experiment has no combined dataset")
}

/// The artifact key of an experiment's model: it depends on the experiment's settings, on what
/// every technique computes (which decides labels and features) and on every dataset's content.
pub fn model_key(
    ctx: &Context,
    experiment: &Experiment,
    data: &[DatasetData],
) -> Result<ArtifactKey> {
    let checksums: Vec<&str> = data.iter().map(|d| d.sd.checksum.as_str()).collect();
    let mut techniques = vec![&experiment.base, &experiment.features];
    techniques.extend(&experiment.candidates);
    let fingerprints = techniques
        .iter()
        .map(|t| {
            Ok(pipeline::fingerprint(&pipeline::build(
                ctx,
                t,
                &toml::Table::new(),
                &pipeline::Training::Experiment(experiment),
            )?))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(ArtifactKey::new(
        "_",
        &experiment.params.name,
        "model",
        &json!({
            "experiment": experiment.params,
            "techniques": fingerprints,
            "datasets": checksums,
            "version": 2,
        }),
    ))
}
