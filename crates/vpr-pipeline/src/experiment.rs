//! An experiment opened for its stages: its datasets opened and its techniques built once, and
//! per dataset what the classifier needs (splits, labels, the feature technique's descriptors,
//! the base technique's top-1 retrievals).

use std::path::PathBuf;
use std::sync::OnceLock;

use ndarray::{Array2, ArrayView2, Axis, concatenate};
use serde_json::json;
use vpr_classifier::ClassifierParams;
use vpr_data::{DatasetRole, GroundTruth, Splits};
use vpr_labels::Labels;
use vpr_project::{ArtifactKey, DatasetEntry, Experiment, TechniqueEntry};

use crate::learned::{Training, training_refs};
use crate::stage::{Side, StageDataset};
use crate::technique::{Built, Techniques};
use crate::{Pipeline, PipelineError, Result};

/// Bumped whenever what determines a model changes.
const MODEL_VERSION: u32 = 3;

/// One dataset of an experiment, opened.
pub struct OpenDataset {
    /// Its manifest entry.
    pub entry: DatasetEntry,
    /// Combined or unseen.
    pub role: DatasetRole,
    /// The dataset and its checksum.
    pub sd: StageDataset,
}

impl OpenDataset {
    /// Opens each of `datasets` (manifest entries with their roles), in order.
    pub fn open_all<'e>(
        pipeline: &Pipeline,
        datasets: impl IntoIterator<Item = &'e (DatasetEntry, DatasetRole)>,
    ) -> Result<Vec<Self>> {
        datasets
            .into_iter()
            .map(|(entry, role)| {
                Ok(OpenDataset {
                    entry: entry.clone(),
                    role: *role,
                    sd: pipeline.open_dataset(entry)?,
                })
            })
            .collect()
    }
}

/// One dataset of an experiment, ready for training and prediction.
pub struct DatasetData<'r> {
    /// The dataset's name.
    pub name: String,
    /// Combined or unseen.
    pub role: DatasetRole,
    /// The dataset and its checksum.
    pub sd: &'r StageDataset,
    /// Its query splits.
    pub splits: Splits,
    /// Its labels.
    pub labels: Labels,
    /// The feature technique's descriptors (queries, references), read on first use.
    descriptors: OnceLock<(Array2<f32>, Array2<f32>)>,
    /// The pipeline that reads them.
    pipeline: &'r Pipeline,
    /// The feature technique, by name.
    features: (&'r str, &'r Built),
    /// The base technique's top-1 reference of each query.
    pub base_top1: Vec<usize>,
    /// The correct reference the base scores highest for each query (ties to the lower
    /// index); `None` without a correct reference.
    pub base_best_correct: Vec<Option<usize>>,
}

impl DatasetData<'_> {
    /// The feature technique's query and reference descriptors, read from the store (or
    /// computed) on the first call: the stages that need only matrices and stored predictions
    /// never read them.
    pub fn descriptors(&self) -> Result<(&Array2<f32>, &Array2<f32>)> {
        if self.descriptors.get().is_none() {
            let (name, built) = self.features;
            let queries = self
                .pipeline
                .descriptors(self.sd, name, built, Side::Query)?;
            let refs = self.pipeline.descriptors(self.sd, name, built, Side::Ref)?;
            // Another thread may have set them first: the same arrays, from the same store.
            let _ = self.descriptors.set((queries, refs));
        }
        let (queries, refs) = self
            .descriptors
            .get()
            .expect("the descriptors were set just above");
        Ok((queries, refs))
    }
}

/// For each row of `similarity`, the correct reference (by `gt`) it scores highest, ties to the
/// lower index; `None` when the query has none among the matrix's references.
pub fn best_correct(similarity: ArrayView2<'_, f32>, gt: &GroundTruth) -> Vec<Option<usize>> {
    similarity
        .outer_iter()
        .enumerate()
        .map(|(q, row)| {
            gt.correct(q)
                .iter()
                .copied()
                .filter(|&r| r < row.len())
                .fold(None, |best: Option<usize>, r| match best {
                    Some(b) if row[b] > row[r] || (row[b] == row[r] && b < r) => Some(b),
                    _ => Some(r),
                })
        })
        .collect()
}

/// An experiment with its datasets opened and its techniques (base, features, candidates) built,
/// each once. Immutable once opened, so that every technique it names stays built.
pub struct ExperimentRun<'p> {
    pub(crate) pipeline: &'p Pipeline,
    pub(crate) experiment: Experiment,
    pub(crate) datasets: Vec<OpenDataset>,
    pub(crate) techniques: Techniques,
}

impl<'p> ExperimentRun<'p> {
    /// Opens the experiment's datasets and builds its techniques (learned ones learn from the
    /// training split, or load what the store holds).
    pub fn open(pipeline: &'p Pipeline, experiment: Experiment) -> Result<Self> {
        let datasets = OpenDataset::open_all(pipeline, &experiment.datasets)?;
        let training = Training::experiment(&experiment, &datasets);
        let entries = [&experiment.features, &experiment.base]
            .into_iter()
            .chain(&experiment.candidates);
        let techniques = Techniques::build(pipeline, entries, &training)?;
        Ok(ExperimentRun {
            pipeline,
            experiment,
            datasets,
            techniques,
        })
    }

    /// The pipeline it runs on.
    pub fn pipeline(&self) -> &'p Pipeline {
        self.pipeline
    }

    /// The experiment.
    pub fn experiment(&self) -> &Experiment {
        &self.experiment
    }

    /// Its classifier settings (checked when the experiment was read).
    pub fn classifier(&self) -> &ClassifierParams {
        &self.experiment.params.classifier
    }

    /// Its datasets, in the experiment's order.
    pub fn datasets(&self) -> &[OpenDataset] {
        &self.datasets
    }

    /// Its techniques.
    pub fn techniques(&self) -> &Techniques {
        &self.techniques
    }

    /// The built technique of `entry`, one of the experiment's (an error for any other).
    pub fn built(&self, entry: &TechniqueEntry) -> Result<&Built> {
        self.techniques.get(&entry.name)
    }

    /// The experiment's candidate names, in column order.
    pub fn candidate_names(&self) -> Vec<String> {
        self.experiment
            .candidates
            .iter()
            .map(|t| t.name.clone())
            .collect()
    }

    /// The query splits of one of the experiment's datasets.
    pub fn splits(&self, d: &OpenDataset) -> Splits {
        Splits::for_role(d.role, d.sd.ds.n_queries(), self.experiment.split)
    }

    /// A technique's similarity matrix on one dataset, through the store. When it has to be
    /// computed and the technique shares its network with others of the experiment, the ones
    /// whose matrices are not stored yet are described with it in one pass.
    pub fn similarity(&self, sd: &StageDataset, entry: &TechniqueEntry) -> Result<Array2<f32>> {
        let built = self.built(entry)?;
        let partners = self.techniques.network_partners(&entry.name);
        if partners.len() > 1 && !self.pipeline.holds_similarity(sd, &entry.name, built)? {
            let mut unmatched = Vec::new();
            for (name, b) in partners {
                if !self.pipeline.holds_similarity(sd, name, b)? {
                    unmatched.push((name, b));
                }
            }
            for side in [Side::Query, Side::Ref] {
                self.pipeline.describe_together(sd, &unmatched, side)?;
            }
        }
        self.pipeline.similarity(sd, &entry.name, built)
    }

    /// Every dataset's data (computing what the artifact store lacks).
    pub fn load(&self) -> Result<Vec<DatasetData<'_>>> {
        let exp = &self.experiment;
        let features = self.built(&exp.features)?;
        self.datasets
            .iter()
            .map(|d| {
                let labels = self.labels(&d.sd)?;
                let base_sim = self.similarity(&d.sd, &exp.base)?;
                Ok(DatasetData {
                    name: d.entry.name.clone(),
                    role: d.role,
                    sd: &d.sd,
                    splits: self.splits(d),
                    labels,
                    descriptors: OnceLock::new(),
                    pipeline: self.pipeline,
                    features: (&exp.features.name, features),
                    base_top1: vpr_classifier::features::top1(base_sim.view()),
                    base_best_correct: best_correct(base_sim.view(), d.sd.ds.ground_truth()),
                })
            })
            .collect()
    }

    /// The stored model of exactly these inputs, if the store holds one.
    pub fn model_is_stored(&self) -> Result<Option<PathBuf>> {
        self.seed_model_is_stored(self.classifier().seed)
    }

    /// The stored model of these inputs trained with `seed`, if the store holds one.
    pub fn seed_model_is_stored(&self, seed: u64) -> Result<Option<PathBuf>> {
        let key = self.seed_model_key(seed)?;
        let store = self.pipeline.store();
        Ok(store
            .load_bytes(&key, "safetensors")?
            .map(|_| store.path(&key, "safetensors")))
    }

    /// The seeds of `n_seeds` models: the experiment's own (the deployed model's) and the ones
    /// after it.
    pub fn seeds(&self, n_seeds: usize) -> Vec<u64> {
        let first = self.classifier().seed;
        (0..n_seeds as u64).map(|i| first.wrapping_add(i)).collect()
    }

    /// The artifact key of the experiment's model: it depends on the experiment's settings, on
    /// what every technique computes (which decides labels and features) and on every
    /// dataset's content.
    pub fn model_key(&self) -> Result<ArtifactKey> {
        self.seed_model_key(self.classifier().seed)
    }

    /// The artifact key of the model trained as the experiment says but with `seed`.
    pub fn seed_model_key(&self, seed: u64) -> Result<ArtifactKey> {
        let exp = &self.experiment;
        let mut params = exp.params.clone();
        params.classifier.seed = seed;
        // How Table II fuses is applied after the model: experiments that differ only in it
        // share their models and predictions.
        params.fusion = vpr_fusion::shortlist::Fusion::Mpf;
        let checksums: Vec<&str> = self
            .datasets
            .iter()
            .map(|d| d.sd.checksum.as_str())
            .collect();
        let fingerprints: Vec<_> = [&exp.base, &exp.features]
            .into_iter()
            .chain(&exp.candidates)
            .map(|t| Ok(self.built(t)?.fingerprint()))
            .collect::<Result<Vec<_>>>()?;
        Ok(ArtifactKey::new(
            "_",
            &exp.params.name,
            "model",
            &json!({
                "experiment": params,
                "techniques": fingerprints,
                "datasets": checksums,
                "version": MODEL_VERSION,
            }),
        ))
    }
}

/// The rows PCA is fitted on: the feature descriptors of the training split's queries and of
/// the references in the same share of each combined dataset (the split is geographic, so those
/// are the places the training queries see).
pub fn pca_rows(data: &[DatasetData<'_>]) -> Result<Array2<f32>> {
    let mut parts = Vec::new();
    for d in data.iter().filter(|d| d.role == DatasetRole::Combined) {
        let (queries, refs) = d.descriptors()?;
        let ref_end = training_refs(d.splits.train.len(), d.sd.ds.n_queries(), refs.nrows());
        parts.push(
            queries
                .slice_axis(Axis(0), d.splits.train.clone().into())
                .to_owned(),
        );
        parts.push(refs.slice_axis(Axis(0), (0..ref_end).into()).to_owned());
    }
    let views: Vec<_> = parts.iter().map(|p| p.view()).collect();
    concatenate(Axis(0), &views).map_err(|_| PipelineError::Shape {
        what: "training rows for PCA",
        reason: "none: the experiment has no combined dataset".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn the_best_correct_reference_is_the_one_the_base_scores_highest() {
        // Query 0: correct 0..=2, the base prefers 2. Query 1: a tie between 1 and 2 goes to 1.
        // Query 2: no correct reference; query 3: its only one lies outside the matrix.
        let gt = GroundTruth::from_rows("gt", vec![vec![0, 1, 2], vec![2, 1], vec![], vec![7]]);
        let s = array![
            [0.1f32, 0.2, 0.9, 1.0],
            [0.0, 0.5, 0.5, 0.9],
            [1.0, 0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0, 0.0]
        ];
        assert_eq!(
            best_correct(s.view(), &gt),
            vec![Some(2), Some(1), None, None]
        );
    }
}
