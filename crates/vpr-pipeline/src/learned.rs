//! Learned state of techniques (DenseVLAD's vocabulary and PCA-whitening; an ONNX technique's
//! `vlad` vocabulary and `pca_whiten` whitening): the techniques fit themselves
//! ([`vpr_descriptors::learn`]) on the training images this module picks, and what they learn
//! is kept in the artifact store.
//!
//! Which images train a technique ([`Training`]): in an experiment, the training split of every
//! combined dataset — the training queries and the same leading share of the references, as the
//! classifier's PCA uses ([`crate::experiment::pca_rows`]); for one dataset outside an
//! experiment, that dataset's reference images (documented fallback: the references are the
//! map, never the queries under test). Each learned part is keyed by what the technique says
//! determines it (its vocabulary-determining parameters, or its fingerprint; a whitening also
//! by the vocabulary's checksum) and the training images' identity (each dataset's content
//! checksum and the index ranges used). The technique's fingerprint holds the learned state's
//! checksums, so its descriptors are re-keyed whenever that state changes; an ONNX technique's
//! network is loaded only when something is not yet in the store.

use std::path::PathBuf;

use image::DynamicImage;
use ndarray::Array2;
use serde_json::{Value, json};
use vpr_data::{DatasetRole, SplitSpec, Splits};
use vpr_descriptors::densevlad::{DenseVlad, DenseVladSpec};
use vpr_descriptors::learn::{Learned, Progress};
use vpr_descriptors::onnx::LazyOnnx;
use vpr_project::ArtifactKey;

use crate::experiment::OpenDataset;
use crate::stage::StageDataset;
use crate::{Pipeline, PipelineError, Result};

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
    /// What [`Training::Dataset`] of this dataset learned, kept in the store; learning anything
    /// is refused ([`PipelineError::NotLearned`]). A shard of a sharded describe builds its
    /// technique so, since shards that learned each on their own could disagree.
    KeptOnly(&'a StageDataset),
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
        Training::Dataset(sd) | Training::KeptOnly(sd) => Ok(TrainingImages {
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

/// A technique's training as the pipeline gives it: the images from the dataset folders, the
/// learned parts kept in the store, progress and lines through the pipeline's observer.
struct Learning<'a> {
    pipeline: &'a Pipeline,
    /// The technique's manifest name: keys its learned parts, names it in messages.
    technique: &'a str,
    images: TrainingImages,
    /// Whether a part the store lacks may be learned ([`Training::KeptOnly`] refuses).
    may_learn: bool,
}

impl<'a> Learning<'a> {
    fn new(pipeline: &'a Pipeline, technique: &'a str, training: &Training<'_>) -> Result<Self> {
        Ok(Learning {
            pipeline,
            technique,
            images: training_images(training)?,
            may_learn: !matches!(training, Training::KeptOnly(_)),
        })
    }
}

impl vpr_descriptors::learn::Training for Learning<'_> {
    type Error = PipelineError;

    fn n_images(&self) -> usize {
        self.images.paths.len()
    }

    fn load(&self, i: usize) -> Result<DynamicImage> {
        Ok(vpr_data::dataset::load_image(&self.images.paths[i])?)
    }

    fn learned(
        &self,
        part: Learned,
        identity: Value,
        learn: &mut dyn FnMut() -> Result<Array2<f32>>,
    ) -> Result<Array2<f32>> {
        // The training images always enter the key: beside the technique's fields, or around
        // an identity that is not an object.
        let identity = match identity {
            Value::Object(mut fields) => {
                fields.insert("images".into(), self.images.identity.clone());
                Value::Object(fields)
            }
            other => json!({ "identity": other, "images": self.images.identity }),
        };
        let key = ArtifactKey::new("_", self.technique, part.key(), &identity);
        let store = self.pipeline.store();
        if !self.may_learn {
            return store
                .load_array(&key)?
                .ok_or_else(|| PipelineError::NotLearned {
                    technique: self.technique.to_owned(),
                    what: part.what(),
                });
        }
        store
            .get_or_compute(&key, learn)
            .map_err(|error| PipelineError::Learning {
                technique: self.technique.to_owned(),
                what: part.what(),
                error: Box::new(error),
            })
    }

    fn start(&self, len: usize, label: &str) -> Box<dyn Progress> {
        self.pipeline
            .observer()
            .start(len as u64, &format!("{} {label}", self.technique))
    }

    fn say(&self, line: &str) {
        self.pipeline.say(format!("{}: {line}", self.technique));
    }
}

/// DenseVLAD fitted on `training` (its parts from the store when there).
pub(crate) fn densevlad(
    pipeline: &Pipeline,
    name: &str,
    spec: DenseVladSpec,
    training: &Training<'_>,
) -> Result<DenseVlad> {
    spec.fit(&Learning::new(pipeline, name, training)?)
}

/// An ONNX technique fitted on `training`: its `vlad` vocabulary, then its whitening of the
/// pooled rows (each from the store when there).
pub(crate) fn onnx(
    pipeline: &Pipeline,
    name: &str,
    lazy: LazyOnnx,
    training: &Training<'_>,
) -> Result<LazyOnnx> {
    lazy.fit(&Learning::new(pipeline, name, training)?)
}
