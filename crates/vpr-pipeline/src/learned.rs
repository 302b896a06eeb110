//! Learned state of techniques (DenseVLAD's vocabulary and PCA-whitening; an ONNX technique's
//! `vlad` vocabulary and `pca_whiten` whitening): learned from training images and kept in the
//! artifact store.
//!
//! Which images train a technique ([`Training`]): in an experiment, the training split of every
//! combined dataset — the training queries and the same leading share of the references, as the
//! classifier's PCA uses ([`crate::experiment::pca_rows`]); for one dataset outside an
//! experiment, that dataset's reference images (documented fallback: the references are the
//! map, never the queries under test). The vocabulary is keyed by the technique's
//! vocabulary-determining parameters and the training images' identity (each dataset's content
//! checksum and the index ranges used); the PCA additionally by the vocabulary's checksum. The
//! technique's fingerprint holds both checksums, so its descriptors are re-keyed whenever the
//! learned state changes. An ONNX technique's state is keyed the same way by its fingerprint
//! (model checksum and parameters) and the training images; its network is loaded only when
//! something is not yet in the store.

use std::path::PathBuf;
use std::sync::Arc;

use ndarray::{Array1, Array2, Axis, concatenate, s};
use rayon::prelude::*;
use serde_json::{Value, json};
use vpr_data::{DatasetRole, SplitSpec, Splits};
use vpr_descriptors::densevlad::{DenseVlad, DenseVladSpec};
use vpr_descriptors::onnx::Pooling;
use vpr_descriptors::vlad::{PcaWhitening, Vocabulary};
use vpr_project::ArtifactKey;

use crate::experiment::OpenDataset;
use crate::stage::{StageDataset, StageError};
use crate::technique::LazyOnnx;
use crate::{Pipeline, PipelineError, Result};

/// Bumped whenever the way learned state is computed from the same inputs changes.
const VERSION: u32 = 1;

/// Where a learned technique's training images come from.
#[derive(Clone, Copy)]
pub enum Training<'a> {
    /// An experiment: the training split of its combined datasets.
    Experiment {
        /// The experiment's name, for messages.
        name: &'a str,
        /// Its split.
        split: SplitSpec,
        /// Its datasets (only the combined ones are used).
        datasets: &'a [OpenDataset],
    },
    /// Outside an experiment: the reference images of this dataset.
    Dataset(&'a StageDataset),
    /// None known: building a learned technique fails.
    None,
}

impl<'a> Training<'a> {
    /// The training split of `experiment`'s combined datasets among `datasets`.
    pub fn experiment(
        experiment: &'a vpr_project::Experiment,
        datasets: &'a [OpenDataset],
    ) -> Self {
        Training::Experiment {
            name: &experiment.params.name,
            split: experiment.split,
            datasets,
        }
    }
}

/// The training images and what identifies them.
struct TrainingImages {
    paths: Vec<PathBuf>,
    identity: Value,
}

/// The leading share of `n_refs` references that goes with a training split of `n_train` of
/// `n_queries` queries: the split is geographic, so those are the places the training queries
/// see.
pub(crate) fn training_refs(n_train: usize, n_queries: usize, n_refs: usize) -> usize {
    let share = n_train as f64 / n_queries.max(1) as f64;
    ((n_refs as f64) * share).round() as usize
}

fn training_images(training: &Training<'_>) -> Result<TrainingImages> {
    match training {
        Training::Dataset(sd) => Ok(TrainingImages {
            paths: sd.ds.refs().to_vec(),
            identity: json!([{ "dataset": sd.checksum, "refs": [0, sd.ds.refs().len()] }]),
        }),
        Training::Experiment {
            name,
            split,
            datasets,
        } => {
            let mut paths = Vec::new();
            let mut identity = Vec::new();
            for d in datasets.iter().filter(|d| d.role == DatasetRole::Combined) {
                let sd = &d.sd;
                let n_queries = sd.ds.n_queries();
                let splits = Splits::for_role(d.role, n_queries, *split);
                let ref_end = training_refs(splits.train.len(), n_queries, sd.ds.refs().len());
                paths.extend_from_slice(&sd.ds.queries()[splits.train.clone()]);
                paths.extend_from_slice(&sd.ds.refs()[..ref_end]);
                identity.push(json!({
                    "dataset": sd.checksum,
                    "queries": [splits.train.start, splits.train.end],
                    "refs": [0, ref_end],
                }));
            }
            if paths.is_empty() {
                return Err(PipelineError::NoCombinedDataset {
                    experiment: (*name).to_owned(),
                });
            }
            Ok(TrainingImages {
                paths,
                identity: Value::Array(identity),
            })
        }
        Training::None => Err(PipelineError::NoTraining),
    }
}

/// A whitening as the store keeps it: one array, the mean, then the projection's rows.
fn stack_pca(p: &PcaWhitening) -> Array2<f32> {
    let mut out = Array2::<f32>::zeros((p.output_dim() + 1, p.input_dim()));
    out.row_mut(0).assign(&p.mean());
    out.slice_mut(s![1.., ..]).assign(&p.projection());
    out
}

/// The whitening [`stack_pca`] stored.
fn unstack_pca(stacked: &Array2<f32>) -> Result<PcaWhitening> {
    let mean: Array1<f32> = stacked.row(0).to_owned();
    let projection = stacked.slice(s![1.., ..]).to_owned();
    Ok(PcaWhitening::new(mean, projection)?)
}

/// `error`, as an error learning `what` of technique `technique`.
fn learning(technique: &str, what: &'static str) -> impl FnOnce(PipelineError) -> PipelineError {
    move |error| PipelineError::Learning {
        technique: technique.to_owned(),
        what,
        error: Box::new(error),
    }
}

/// Learns what an ONNX technique learns — its `vlad` vocabulary, then its whitening of the
/// pooled rows — on `training`, or loads it from the store, and sets it on `lazy`.
pub(crate) fn onnx(
    pipeline: &Pipeline,
    lazy: &mut LazyOnnx,
    training: &Training<'_>,
) -> Result<()> {
    let images = training_images(training)?;
    let n = images.paths.len();
    let name = lazy.name().to_owned();
    let load = |i: usize| -> std::result::Result<_, StageError> {
        Ok(vpr_data::dataset::load_image(&images.paths[i])?)
    };
    let key = |what: &str, lazy: &LazyOnnx| {
        ArtifactKey::new(
            "_",
            &name,
            what,
            &json!({ "technique": lazy.fingerprint(), "images": images.identity, "version": VERSION }),
        )
    };
    if lazy.params().pooling == Pooling::Vlad {
        let centres = pipeline
            .store()
            .get_or_compute(&key("vocabulary", lazy), || -> Result<Array2<f32>> {
                let t = lazy.get()?;
                let quota = t.vlad_quota(n);
                let bar = pipeline.observer().start(n as u64, &format!("{name} vocabulary samples"));
                let features = t.local_features_all(n, quota, load, &|| bar.inc())?;
                bar.finish();
                pipeline.say(format!(
                    "{name}: learning the vlad vocabulary from {} local features of {n} training images",
                    features.nrows()
                ));
                Ok(t.train_vocabulary(features.view())?.centres().to_owned())
            })
            .map_err(learning(&name, "vocabulary"))?;
        lazy.set_vocabulary(Vocabulary::new(centres)?)?;
    }
    if lazy.params().pca_whiten.is_some() {
        let stacked = pipeline
            .store()
            .get_or_compute(&key("pca", lazy), || -> Result<Array2<f32>> {
                let t = lazy.get()?;
                let bar = pipeline
                    .observer()
                    .start(n as u64, &format!("{name} pca rows"));
                let rows = t.describe_pooled_all(n, load, &|| bar.inc())?;
                bar.finish();
                pipeline.say(format!(
                    "{name}: learning the pca-whitening of {n} training rows"
                ));
                // `pca_whiten` is set, so the fit gives a whitening.
                let p = t
                    .fit_pca(rows.view())?
                    .ok_or_else(|| PipelineError::NoWhitening {
                        technique: name.clone(),
                    })?;
                Ok(stack_pca(&p))
            })
            .map_err(learning(&name, "pca-whitening"))?;
        lazy.set_pca(Arc::new(unstack_pca(&stacked)?))?;
    }
    Ok(())
}

/// The vocabulary training sample of DenseVLAD: a share of every training image's descriptors,
/// capped at the technique's `training_descriptors`.
fn densevlad_sample(
    pipeline: &Pipeline,
    name: &str,
    spec: &DenseVladSpec,
    images: &TrainingImages,
) -> Result<Array2<f32>> {
    let n = images.paths.len();
    let quota = spec.params().training_descriptors.div_ceil(n.max(1));
    let bar = pipeline
        .observer()
        .start(n as u64, &format!("{name} vocabulary samples"));
    let samples = (0..n)
        .into_par_iter()
        .map(|i| -> Result<Array2<f32>> {
            let image = vpr_data::dataset::load_image(&images.paths[i])?;
            let s = spec.training_sample(&image, quota)?;
            bar.inc();
            Ok(s)
        })
        .collect::<Result<Vec<_>>>()?;
    bar.finish();
    let views: Vec<_> = samples.iter().map(|s| s.view()).collect();
    let all = concatenate(Axis(0), &views).map_err(|e| PipelineError::Shape {
        what: "vocabulary samples",
        reason: e.to_string(),
    })?;
    let cap = spec.params().training_descriptors;
    Ok(if all.nrows() > cap {
        all.slice(s![..cap, ..]).to_owned()
    } else {
        all
    })
}

/// DenseVLAD with its vocabulary and PCA learned on `training` (from the store when there).
pub(crate) fn densevlad(
    pipeline: &Pipeline,
    name: &str,
    spec: DenseVladSpec,
    training: &Training<'_>,
) -> Result<DenseVlad> {
    let images = training_images(training)?;
    let n = images.paths.len();
    let voc_key = ArtifactKey::new(
        "_",
        name,
        "vocabulary",
        &json!({ "spec": spec.vocabulary_fingerprint(), "images": images.identity, "version": VERSION }),
    );
    let centres = pipeline
        .store()
        .get_or_compute(&voc_key, || -> Result<Array2<f32>> {
            let all = densevlad_sample(pipeline, name, &spec, &images)?;
            pipeline.say(format!(
                "{name}: learning {} words from {} descriptors of {n} training images",
                spec.params().words,
                all.nrows()
            ));
            Ok(spec.train_vocabulary(all.view())?.centres().to_owned())
        })
        .map_err(learning(name, "vocabulary"))?;
    let vocabulary = Vocabulary::new(centres)?;
    let pca_key = ArtifactKey::new(
        "_",
        name,
        "pca",
        &json!({
            "vocabulary": vocabulary.checksum(),
            "pca_dims": spec.params().pca_dims,
            "images": images.identity,
            "version": VERSION,
        }),
    );
    let pca = if spec.params().pca_dims == 0 {
        None
    } else {
        // Stored as one array: the mean, then the projection's rows.
        let stacked = pipeline
            .store()
            .get_or_compute(&pca_key, || -> Result<Array2<f32>> {
                let bar = pipeline
                    .observer()
                    .start(n as u64, &format!("{name} pca vlad"));
                let d = vocabulary.vlad_dim();
                let mut rows = Array2::<f32>::zeros((n, d));
                rows.outer_iter_mut()
                    .into_par_iter()
                    .enumerate()
                    .try_for_each(|(i, mut row)| -> Result<()> {
                        let image = vpr_data::dataset::load_image(&images.paths[i])?;
                        row.assign(&spec.vlad(&image, &vocabulary)?);
                        bar.inc();
                        Ok(())
                    })?;
                bar.finish();
                pipeline.say(format!(
                    "{name}: learning the pca-whitening of {n} vlad vectors"
                ));
                // `pca_dims` is positive, so the fit gives a whitening.
                let p = spec
                    .train_pca(rows.view())?
                    .ok_or_else(|| PipelineError::NoWhitening {
                        technique: name.to_owned(),
                    })?;
                Ok(stack_pca(&p))
            })
            .map_err(learning(name, "pca-whitening"))?;
        Some(unstack_pca(&stacked)?)
    };
    Ok(DenseVlad::new(spec, vocabulary, pca)?)
}
