//! An experiment's trained model, its stored predictions, Table II and the report assembled from
//! every technique's matrices, and the best average pair.

use std::path::PathBuf;

use ndarray::Array1;
use vpr_classifier::Classifier;
use vpr_classifier::features::difference_features;
use vpr_data::DatasetRole;
use vpr_eval::report::{DatasetInfo, ExampleQuery, Report};
use vpr_eval::stats::BootstrapSpec;
use vpr_eval::strategies::{
    DatasetInput, TableOptions, TableTwo, TestQueries, best_pair, table_two,
};
use vpr_fusion::shortlist::Fusion;
use vpr_project::{ArtifactKey, Protocol};

use crate::experiment::{DatasetData, ExperimentRun};
use crate::{PipelineError, Result};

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

/// Bumped whenever how a model's choices are made from its inputs changes (stored predictions
/// are found again by the model alone).
const PREDICTIONS_VERSION: u32 = 1;

/// Whether predictions computed now must be kept in the store.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Keep {
    /// A store that cannot keep them is an error: a later stage reads them.
    Required,
    /// They only save time next run (the other seeds' models' choices).
    IfPossible,
}

/// What a classifier chose for every query of one dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct Choices {
    /// The chosen candidate of each query.
    pub chosen: Vec<usize>,
    /// The probability the classifier gave each choice.
    pub confidence: Vec<f32>,
}

/// The candidate the classifier chooses for every query of `d`, given the base's top-1, and
/// how confident it is.
pub fn choose(model: &Classifier, d: &DatasetData<'_>) -> Result<Choices> {
    let pairs: Vec<(usize, usize)> = d.base_top1.iter().copied().enumerate().collect();
    let (queries, refs) = d.descriptors()?;
    let features = difference_features(
        &model.pca,
        model.config.difference,
        queries.view(),
        refs.view(),
        &pairs,
    )?;
    let logits = model.logits_batch(features.view());
    let (chosen, confidence) = logits
        .outer_iter()
        .map(|l| model.choose_with_confidence(l))
        .unzip();
    Ok(Choices { chosen, confidence })
}

/// How a protocol evaluates Table II: the paper reports its curated test queries first and knows
/// no gate; the toolkit reports every test query first and adds the gated selector. Both use
/// the default bootstrap (10,000 resamples, 95 %, seed 0).
pub(crate) fn table_options(protocol: Protocol) -> TableOptions {
    match protocol {
        Protocol::Toolkit => TableOptions {
            bootstrap: BootstrapSpec::default(),
            first: TestQueries::All,
            gate: true,
            sequence: None,
            fusion: Fusion::Mpf,
        },
        Protocol::Paper => TableOptions {
            bootstrap: BootstrapSpec::default(),
            first: TestQueries::Curated,
            gate: false,
            sequence: None,
            fusion: Fusion::Mpf,
        },
    }
}

/// The candidate with the most Recall@1 over the combined datasets' training queries, ties to
/// the lower index: the best average pair of the paper, as Table II chooses it.
pub fn best_average_pair(data: &[DatasetData<'_>], n_candidates: usize) -> usize {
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
    best_pair(n_candidates, hits).unwrap_or(0)
}

impl ExperimentRun<'_> {
    /// Loads the trained model of the experiment on these datasets, checking it was trained for
    /// the experiment's techniques; `given` is the experiment as the user named it (for the hint
    /// when there is none).
    pub fn model(&self, given: &str) -> Result<Model> {
        self.seed_model(self.classifier().seed, given)
    }

    /// [`ExperimentRun::model`] trained with `seed` (one of [`ExperimentRun::seeds`]).
    pub fn seed_model(&self, seed: u64, given: &str) -> Result<Model> {
        let exp = &self.experiment;
        let key = self.seed_model_key(seed)?;
        let store = self.pipeline.store();
        let path = store.path(&key, "safetensors");
        let Some(bytes) = store.load_bytes(&key, "safetensors")? else {
            return Err(PipelineError::NoModel {
                experiment: exp.params.name.clone(),
                seed,
                path,
                given: given.to_owned(),
            });
        };
        let classifier = Classifier::from_bytes(&path, &bytes)?;
        classifier.check_techniques(&path, &exp.base.name, &self.candidate_names())?;
        Ok(Model {
            classifier,
            path,
            key,
            bytes,
        })
    }

    /// The artifact key of the predictions (`what`: `predictions` or `confidence`) on dataset
    /// `d`.
    fn predictions_key(&self, model: &Model, d: &DatasetData<'_>, what: &str) -> ArtifactKey {
        ArtifactKey::new(
            d.sd.ds.name(),
            &self.experiment.params.name,
            what,
            &serde_json::json!({ "model": model.key.fingerprint, "version": PREDICTIONS_VERSION }),
        )
    }

    /// Stores the predictions of every dataset: the choices and their confidence.
    pub fn save_predictions(
        &self,
        model: &Model,
        data: &[DatasetData<'_>],
        choices: &[Choices],
    ) -> Result<()> {
        let store = self.pipeline.store();
        for (d, c) in data.iter().zip(choices) {
            let chosen = Array1::from_iter(c.chosen.iter().map(|&i| i as i64));
            let confidence = Array1::from(c.confidence.clone());
            store.save_array(&self.predictions_key(model, d, "confidence"), &confidence)?;
            store.save_array(&self.predictions_key(model, d, "predictions"), &chosen)?;
        }
        Ok(())
    }

    /// Reads the stored predictions of every dataset, saying how to make them when absent.
    pub fn load_predictions(
        &self,
        model: &Model,
        data: &[DatasetData<'_>],
        given: &str,
    ) -> Result<Vec<Choices>> {
        data.iter()
            .map(|d| {
                self.stored_predictions(model, d)?
                    .ok_or_else(|| PipelineError::NoPredictions {
                        experiment: self.experiment.params.name.clone(),
                        dataset: d.name.clone(),
                        given: given.to_owned(),
                    })
            })
            .collect()
    }

    /// The predictions of `model` on every dataset: the stored ones, else chosen now and
    /// stored (they depend on nothing but the model, whose key keys them, and the data it
    /// was trained on); a store that cannot keep them is an error (`vpr evaluate` reads them).
    pub fn predictions(&self, model: &Model, data: &[DatasetData<'_>]) -> Result<Vec<Choices>> {
        self.predictions_kept(model, data, Keep::Required)
    }

    /// [`predictions`](Self::predictions), keeping them as `keep` says.
    fn predictions_kept(
        &self,
        model: &Model,
        data: &[DatasetData<'_>],
        keep: Keep,
    ) -> Result<Vec<Choices>> {
        data.iter()
            .map(|d| {
                if let Some(stored) = self.stored_predictions(model, d)? {
                    return Ok(stored);
                }
                let choices = choose(&model.classifier, d)?;
                let one = std::slice::from_ref(d);
                match self.save_predictions(model, one, std::slice::from_ref(&choices)) {
                    Err(e) if keep == Keep::IfPossible => {
                        tracing::debug!(error = %e, "predictions not kept");
                    }
                    kept => kept?,
                }
                Ok(choices)
            })
            .collect()
    }

    /// The stored predictions of `model` on dataset `d`, if the store holds them.
    fn stored_predictions(&self, model: &Model, d: &DatasetData<'_>) -> Result<Option<Choices>> {
        let store = self.pipeline.store();
        let key = self.predictions_key(model, d, "predictions");
        let Some(values) = store.load_array::<i64, ndarray::Ix1>(&key)? else {
            return Ok(None);
        };
        let chosen = values
            .iter()
            .map(|&v| {
                usize::try_from(v).map_err(|_| PipelineError::Stored {
                    path: store.path(&key, "npy"),
                    reason: format!("a negative choice {v}"),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let key = self.predictions_key(model, d, "confidence");
        let Some(confidence) = store.load_array::<f32, ndarray::Ix1>(&key)? else {
            return Ok(None);
        };
        if confidence.len() != chosen.len() {
            return Err(PipelineError::Stored {
                path: store.path(&key, "npy"),
                reason: format!(
                    "{} confidences for {} choices",
                    confidence.len(),
                    chosen.len()
                ),
            });
        }
        Ok(Some(Choices {
            chosen,
            confidence: confidence.to_vec(),
        }))
    }

    /// The choices of the models trained with every seed but the deployed one's, of `n_seeds`
    /// (see [`ExperimentRun::seeds`]): per dataset, one list per seed. Each model's predictions
    /// are kept in the store as the deployed model's are.
    pub fn seed_choices(
        &self,
        data: &[DatasetData<'_>],
        n_seeds: usize,
        given: &str,
    ) -> Result<Vec<Vec<Vec<usize>>>> {
        let mut per_dataset = vec![Vec::new(); data.len()];
        for seed in self.seeds(n_seeds).into_iter().skip(1) {
            let model = self.seed_model(seed, given)?;
            let predicted = self.predictions_kept(&model, data, Keep::IfPossible)?;
            for (choices, predicted) in per_dataset.iter_mut().zip(predicted) {
                choices.push(predicted.chosen);
            }
        }
        Ok(per_dataset)
    }

    /// Table II of the experiment from every dataset's matrices, the deployed classifier's
    /// choices and those of the other seeds' models (per dataset, one list per seed).
    pub fn table(
        &self,
        data: &[DatasetData<'_>],
        choices: &[Choices],
        seed_choices: &[Vec<Vec<usize>>],
    ) -> Result<TableTwo> {
        let exp = &self.experiment;
        let matrices = data
            .iter()
            .map(|d| {
                let base = self.similarity(d.sd, &exp.base)?;
                let candidates = exp
                    .candidates
                    .iter()
                    .map(|t| self.similarity(d.sd, t))
                    .collect::<Result<Vec<_>>>()?;
                Ok((base, candidates))
            })
            .collect::<Result<Vec<_>>>()?;
        let inputs: Vec<DatasetInput<'_>> = data
            .iter()
            .zip(&matrices)
            .zip(choices)
            .enumerate()
            .map(|(i, ((d, (base, candidates)), c))| DatasetInput {
                name: d.name.clone(),
                role: d.role,
                base: base.view(),
                candidates: candidates.iter().map(|m| m.view()).collect(),
                ground_truth: d.sd.ds.ground_truth(),
                splits: d.splits.clone(),
                chosen: c.chosen.clone(),
                confidence: c.confidence.clone(),
                seed_choices: seed_choices.get(i).cloned().unwrap_or_default(),
                sequential: exp
                    .datasets
                    .iter()
                    .any(|(entry, _)| entry.name == d.name && entry.sequential),
            })
            .collect();
        let mut options = table_options(exp.params.protocol);
        options.fusion = exp.params.fusion;
        // Checked when the experiment was read; an error here names the parameter again.
        options.sequence = exp
            .params
            .sequence
            .as_ref()
            .map(vpr_sequence::SequenceParams::validate)
            .transpose()
            .map_err(|e| PipelineError::Sequence {
                experiment: exp.params.name.clone(),
                error: e,
            })?;
        Ok(table_two(&inputs, &self.candidate_names(), &options)?)
    }

    /// What `report.json` holds: the experiment, its datasets' Table I, Table II and the match
    /// panels' example queries.
    pub fn report(
        &self,
        data: &[DatasetData<'_>],
        table: TableTwo,
        examples: Vec<ExampleQuery>,
    ) -> Report {
        let exp = &self.experiment;
        Report {
            experiment: exp.params.name.clone(),
            description: exp.params.description.clone(),
            base: exp.base.name.clone(),
            features: exp.features.name.clone(),
            candidates: self.candidate_names(),
            datasets: data
                .iter()
                .map(|d| DatasetInfo {
                    name: d.name.clone(),
                    role: d.role,
                    n_queries: d.sd.ds.n_queries(),
                    n_refs: d.sd.ds.n_refs(),
                    table_one: d.labels.table_one(&d.splits),
                })
                .collect(),
            table_two: table,
            examples,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_reports_curated_queries_first_and_no_gate() {
        let paper = table_options(Protocol::Paper);
        assert_eq!((paper.first, paper.gate), (TestQueries::Curated, false));
        let toolkit = table_options(Protocol::Toolkit);
        assert_eq!((toolkit.first, toolkit.gate), (TestQueries::All, true));
        assert_eq!(paper.bootstrap.params().resamples, 10_000);
    }
}
