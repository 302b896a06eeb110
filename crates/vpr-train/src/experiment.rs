//! Training an experiment's classifier: PCA on the training rows, difference features and
//! multi-hot targets of the curated queries, an optional seeded sweep, the model and its log
//! into the store.

use std::path::PathBuf;

use ndarray::{Array2, Axis, concatenate};
use vpr_classifier::features::difference_features;
use vpr_classifier::{ClassifierParams, ModelConfig, Pca};
use vpr_pipeline::{DatasetData, ExperimentRun, PipelineError, pca_rows};

use crate::Result;
use crate::classifier::{TrainingLog, Trial, sweep, train};

/// One seed's model.
pub struct SeedModel {
    /// The seed it was trained with.
    pub seed: u64,
    /// The model in the store.
    pub path: PathBuf,
    /// Its training log when trained now; `None` when the store held it.
    pub log: Option<TrainingLog>,
}

/// What training produced.
pub struct Trained {
    /// Every seed's model, the deployed one (the experiment's seed) first.
    pub models: Vec<SeedModel>,
    /// The sweep's trials, best first (empty without a sweep).
    pub trials: Vec<Trial>,
    /// Training rows.
    pub n_train: usize,
    /// Validation rows.
    pub n_val: usize,
    /// PCA components.
    pub pca_dims: usize,
}

fn stack(what: &'static str, m: &[Array2<f32>]) -> Result<Array2<f32>> {
    concatenate(Axis(0), &m.iter().map(|a| a.view()).collect::<Vec<_>>()).map_err(|e| {
        PipelineError::Shape {
            what,
            reason: e.to_string(),
        }
        .into()
    })
}

/// Features and multi-hot targets of the curated queries of one split of every dataset; the
/// reference of each query is the correct one the experiment's `train_reference` names (what
/// training may know).
fn split_rows(
    run: &ExperimentRun<'_>,
    pca: &Pca,
    data: &[DatasetData<'_>],
    range: impl Fn(&DatasetData<'_>) -> std::ops::Range<usize>,
) -> Result<(Array2<f32>, Array2<f32>)> {
    let none = run.experiment().params.classifier.none_class;
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    for d in data {
        let queries: Vec<usize> = d.labels.curated(range(d));
        let choice = run.classifier().train_reference;
        let gt = d.sd.ds.ground_truth();
        let pairs: Vec<(usize, usize)> = queries
            .iter()
            .filter_map(|&q| {
                choice
                    .pick(gt.correct(q), d.base_best_correct[q])
                    .map(|r| (q, r))
            })
            .collect();
        let (query_rows, ref_rows) = d.descriptors()?;
        xs.push(difference_features(
            pca,
            run.classifier().difference,
            query_rows.view(),
            ref_rows.view(),
            &pairs,
        )?);
        let cols = d.labels.candidates.len() + usize::from(none);
        let n = d.labels.candidates.len();
        // The optional last column is "none": no pair localises the query.
        let y = Array2::from_shape_fn((pairs.len(), cols), |(i, c)| {
            let row = d.labels.pairs.row(pairs[i].0);
            if c < n {
                f32::from(row[c])
            } else {
                f32::from(row.iter().all(|&v| v == 0))
            }
        });
        ys.push(y);
    }
    Ok((
        stack("training features", &xs)?,
        stack("training targets", &ys)?,
    ))
}

/// Fits PCA and trains the classifier on the training split, validating on the validation
/// split, once per seed of `n_seeds` ([`ExperimentRun::seeds`]; the first is the deployed
/// model); with `sweep_trials`, a seeded random search of that many settings first, the best
/// of which every seed trains. A seed whose model the store holds is not trained again unless
/// `force` (or a sweep) says so. Models and logs go into the store.
pub fn train_experiment(
    run: &ExperimentRun<'_>,
    data: &[DatasetData<'_>],
    sweep_trials: Option<usize>,
    n_seeds: usize,
    force: bool,
) -> Result<Trained> {
    let exp = run.experiment();
    let c = &exp.params.classifier;
    let rows = pca_rows(data)?;
    let k = c.pca_dims.min(rows.ncols()).min(rows.nrows());
    let pca = Pca::fit(rows.view(), k, c.seed)?;
    let (train_x, train_y) = split_rows(run, &pca, data, |d| d.splits.train.clone())?;
    let (val_x, val_y) = split_rows(run, &pca, data, |d| d.splits.val.clone())?;
    let config = ModelConfig {
        base: exp.base.name.clone(),
        candidates: run.candidate_names(),
        none_class: c.none_class,
        hidden: c.hidden.clone(),
        dropout: c.dropout,
        difference: c.difference,
    };
    // The model's shape is whatever the (swept) settings say; train() records it.
    let mut params = run.classifier().clone();
    let trials = match sweep_trials {
        Some(n) => sweep(
            &config,
            &pca,
            &params,
            n,
            c.seed,
            (train_x.view(), train_y.view()),
            (val_x.view(), val_y.view()),
        )?,
        None => Vec::new(),
    };
    if let Some(best) = trials.first() {
        params = best.params.clone();
    }
    let store = run.pipeline().store();
    let mut models = Vec::new();
    for seed in run.seeds(n_seeds) {
        if !force
            && sweep_trials.is_none()
            && let Some(path) = run.seed_model_is_stored(seed)?
        {
            models.push(SeedModel {
                seed,
                path,
                log: None,
            });
            continue;
        }
        let seeded = ClassifierParams {
            seed,
            ..params.clone()
        };
        let (model, log) = train(
            config.clone(),
            pca.clone(),
            &seeded,
            (train_x.view(), train_y.view()),
            (val_x.view(), val_y.view()),
        )?;
        let key = run.seed_model_key(seed)?;
        let log_bytes = serde_json::to_vec_pretty(&log).map_err(|e| PipelineError::Json {
            what: "the training log",
            reason: e.to_string(),
        })?;
        // The log first: a stored model means its seed is done, so a run killed between the
        // two writes trains that seed again and rewrites the log, never leaving it half there.
        store.save_bytes(&key, "log.json", &log_bytes)?;
        let path = store.save_bytes(&key, "safetensors", &model.to_bytes()?)?;
        models.push(SeedModel {
            seed,
            path,
            log: Some(log),
        });
    }
    Ok(Trained {
        models,
        trials,
        n_train: train_x.nrows(),
        n_val: val_x.nrows(),
        pca_dims: k,
    })
}
