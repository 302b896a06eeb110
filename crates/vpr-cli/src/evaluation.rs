//! What `vpr predict` and `vpr evaluate` share: the trained model of an experiment, the stored
//! predictions, every technique's matrices per dataset and Table II computed from them.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, bail};
use ndarray::{Array1, Array2};
use vpr_classifier::Classifier;
use vpr_classifier::features::difference_features;
use vpr_data::{ArtifactKey, Experiment};
use vpr_eval::strategies::{DatasetInput, TableTwo, table_two};

use crate::context::Context;
use crate::experiment::{self, DatasetData};
use crate::pipeline::{self, StageDataset};

/// An experiment's trained classifier and where it is stored.
pub struct Model {
    /// The classifier.
    pub classifier: Classifier,
    /// Its file in the store.
    pub path: PathBuf,
    /// Its artifact key; predictions are keyed by its fingerprint.
    pub key: ArtifactKey,
    /// The stored file's bytes, as checked by the store (what a database copies).
    pub bytes: Vec<u8>,
}

/// Loads the trained model of `exp` on these datasets, checking it was trained for the
/// experiment's techniques.
pub fn model(ctx: &Context, exp: &Experiment, data: &[DatasetData], name: &str) -> Result<Model> {
    let key = experiment::model_key(ctx, exp, data)?;
    let path = ctx.store.path(&key, "safetensors");
    let Some(bytes) = ctx.store.load_bytes(&key, "safetensors")? else {
        bail!(
            "no trained model of experiment `{}` for these datasets at {} (run `vpr train --experiment {name}`)",
            exp.params.name,
            path.display(),
        );
    };
    let classifier = Classifier::from_bytes(&path, &bytes)?;
    classifier.check_techniques(&path, &exp.base.name, &candidate_names(exp))?;
    Ok(Model {
        classifier,
        path,
        key,
        bytes,
    })
}

/// The experiment's candidate names, in column order.
pub fn candidate_names(exp: &Experiment) -> Vec<String> {
    exp.candidates.iter().map(|t| t.name.clone()).collect()
}

/// The candidate the classifier chooses for every query of `d`, given the base's top-1.
pub fn choose(model: &Classifier, d: &DatasetData) -> Result<Vec<usize>> {
    let pairs: Vec<(usize, usize)> = d.base_top1.iter().copied().enumerate().collect();
    let features = difference_features(
        &model.pca,
        model.config.difference,
        d.queries.view(),
        d.refs.view(),
        &pairs,
    )?;
    let logits = model.logits_batch(features.view());
    Ok(logits.outer_iter().map(|l| model.choose(l)).collect())
}

/// The artifact key of the predictions on dataset `d`.
fn predictions_key(exp: &Experiment, model: &Model, d: &DatasetData) -> ArtifactKey {
    ArtifactKey::new(
        d.sd.ds.name(),
        &exp.params.name,
        "predictions",
        &model.key.fingerprint,
    )
}

/// Stores the predictions of every dataset.
pub fn save_predictions(
    ctx: &Context,
    exp: &Experiment,
    model: &Model,
    data: &[DatasetData],
    chosen: &[Vec<usize>],
) -> Result<()> {
    for (d, c) in data.iter().zip(chosen) {
        let values = Array1::from_iter(c.iter().map(|&i| i as i64));
        ctx.store
            .save_array(&predictions_key(exp, model, d), &values)?;
    }
    Ok(())
}

/// Reads the stored predictions of every dataset, saying how to make them when absent.
pub fn load_predictions(
    ctx: &Context,
    exp: &Experiment,
    model: &Model,
    data: &[DatasetData],
    name: &str,
) -> Result<Vec<Vec<usize>>> {
    data.iter()
        .map(|d| {
            let key = predictions_key(exp, model, d);
            let values: Array1<i64> = ctx.store.load_array(&key)?.with_context(|| {
                format!(
                    "no predictions of experiment `{}` on dataset `{}` (run `vpr predict --experiment {name}`)",
                    exp.params.name, d.name
                )
            })?;
            values
                .iter()
                .map(|&v| {
                    usize::try_from(v).with_context(|| {
                        format!("{}: a negative choice {v}", ctx.store.path(&key, "npy").display())
                    })
                })
                .collect()
        })
        .collect()
}

/// The base's and every candidate's similarity matrix on one dataset, from the store.
pub fn matrices(
    ctx: &Context,
    exp: &Experiment,
    sd: &StageDataset,
    vpr_bench_dir: &Path,
) -> Result<(Array2<f32>, Vec<Array2<f32>>)> {
    let matrix = |t: &vpr_data::TechniqueEntry| -> Result<Array2<f32>> {
        let built = pipeline::build(
            ctx,
            t,
            &toml::Table::new(),
            &pipeline::Training::Experiment(exp),
        )?;
        pipeline::similarity(ctx, sd, &t.name, &built, vpr_bench_dir)
    };
    let base = matrix(&exp.base)?;
    let candidates = exp.candidates.iter().map(matrix).collect::<Result<_>>()?;
    Ok((base, candidates))
}

/// Table II of the experiment from every dataset's matrices and the choices of the classifier.
pub fn table(
    ctx: &Context,
    exp: &Experiment,
    data: &[DatasetData],
    chosen: &[Vec<usize>],
    vpr_bench_dir: &Path,
) -> Result<TableTwo> {
    let matrices = data
        .iter()
        .map(|d| matrices(ctx, exp, &d.sd, vpr_bench_dir))
        .collect::<Result<Vec<_>>>()?;
    let inputs: Vec<DatasetInput<'_>> = data
        .iter()
        .zip(&matrices)
        .zip(chosen)
        .map(|((d, (base, candidates)), chosen)| DatasetInput {
            name: d.name.clone(),
            role: d.role,
            base: base.view(),
            candidates: candidates.iter().map(|m| m.view()).collect(),
            ground_truth: d.sd.ds.ground_truth(),
            splits: d.splits.clone(),
            chosen: chosen.clone(),
        })
        .collect();
    Ok(table_two(&inputs, &candidate_names(exp))?)
}
