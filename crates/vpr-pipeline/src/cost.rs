//! Measuring what a technique costs per query on a dataset: describing one query image and
//! matching it against every reference, medians over a few queries, kept in the artifact store
//! so a rerun measures nothing again. VPR-Bench imports take the times VPR-Bench stored.

use std::time::Instant;

use ndarray::s;
use serde_json::json;
use vpr_classifier::Classifier;
use vpr_data::read_precomputed;
use vpr_eval::cost::{OursRun, TechniqueCost, strategy_costs};
use vpr_eval::report::{Costs, DatasetCosts};
use vpr_eval::strategies::TableTwo;
use vpr_project::ArtifactKey;

use crate::evaluation::Model;
use crate::experiment::{DatasetData, ExperimentRun};
use crate::stage::{Side, StageDataset};
use crate::technique::Built;
use crate::{Pipeline, PipelineError, Result};

/// Queries timed per technique and dataset.
const SAMPLES: usize = 5;

/// Bumped whenever what is measured changes.
const COST_VERSION: u32 = 1;

/// `SAMPLES` query indices spread evenly over `n`.
fn sample(n: usize) -> Vec<usize> {
    let k = SAMPLES.min(n);
    (0..k).map(|i| i * n / k.max(1)).collect()
}

/// The median of the milliseconds `f` takes on each sampled query, after one untimed call (the
/// first run of a network also builds its session).
fn median_ms(queries: &[usize], mut f: impl FnMut(usize) -> Result<()>) -> Result<f64> {
    if let Some(&q) = queries.first() {
        f(q)?;
    }
    let mut times = Vec::with_capacity(queries.len());
    for &q in queries {
        let start = Instant::now();
        f(q)?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    Ok(times.get(times.len() / 2).copied().unwrap_or(0.0))
}

impl Pipeline {
    /// What technique `name` costs per query on `sd`: from the store, else measured and stored.
    pub fn technique_cost(
        &self,
        sd: &StageDataset,
        name: &str,
        built: &Built,
    ) -> Result<TechniqueCost> {
        if let Built::Precomputed { path, .. } = built {
            let stored = read_precomputed(path)?;
            return Ok(TechniqueCost {
                technique: name.to_owned(),
                describe_ms: stored.encode_seconds * 1e3,
                match_ms: stored.match_seconds * sd.ds.n_refs() as f64 * 1e3,
                source: "vpr-bench".into(),
            });
        }
        let key = ArtifactKey::new(
            sd.ds.name(),
            name,
            "cost",
            &json!({
                "version": COST_VERSION,
                "technique": built.fingerprint(),
                "dataset": sd.checksum,
            }),
        );
        if let Some(bytes) = self.store().load_bytes(&key, "json")? {
            return serde_json::from_slice(&bytes).map_err(|e| PipelineError::Stored {
                path: self.store().path(&key, "json"),
                reason: format!("not a technique cost: {e}"),
            });
        }
        let cost = self.measure(sd, name, built)?;
        let bytes = serde_json::to_vec_pretty(&cost).map_err(|e| PipelineError::Json {
            what: "a technique cost",
            reason: e.to_string(),
        })?;
        self.store().save_bytes(&key, "json", &bytes)?;
        Ok(cost)
    }

    /// [`Pipeline::technique_cost`] measured: describing a sampled query, then matching its
    /// descriptor against every reference.
    fn measure(&self, sd: &StageDataset, name: &str, built: &Built) -> Result<TechniqueCost> {
        let technique = built.technique(name)?;
        let queries = sample(sd.ds.n_queries());
        let images = queries
            .iter()
            .map(|&q| Ok((q, vpr_data::dataset::load_image(&sd.ds.queries()[q])?)))
            .collect::<Result<std::collections::BTreeMap<_, _>>>()?;
        // One query at a time, as the online path describes it (a network's batch of one).
        let describe_ms = median_ms(&queries, |q| {
            drop(technique.describe(&images[&q])?);
            Ok(())
        })?;
        let descriptors = self.descriptors(sd, name, built, Side::Query)?;
        let refs = self.descriptors(sd, name, built, Side::Ref)?;
        let match_ms = median_ms(&queries, |q| {
            let one = descriptors.slice(s![q..q + 1, ..]);
            drop(technique.similarity(one, refs.view())?);
            Ok(())
        })?;
        Ok(TechniqueCost {
            technique: name.to_owned(),
            describe_ms,
            match_ms,
            source: "measured".into(),
        })
    }
}

/// Milliseconds for the classifier to choose for one query of `d`: its difference features
/// from the base's top-1 and the forward pass.
pub fn classifier_ms(model: &Classifier, d: &DatasetData<'_>) -> Result<f64> {
    let (queries, refs) = d.descriptors()?;
    median_ms(&sample(queries.nrows()), |q| {
        let r = d.base_top1[q];
        let features = model.features(queries.row(q), refs.row(r))?;
        std::hint::black_box(model.choose(model.logits(features.view()).view()));
        Ok(())
    })
}

impl ExperimentRun<'_> {
    /// [`classifier_ms`] of `model` on `d`: from the store, else measured and stored (keyed by
    /// the model, so that a rerun reads no descriptors for it).
    fn classifier_cost(&self, model: &Model, d: &DatasetData<'_>) -> Result<f64> {
        let key = ArtifactKey::new(
            d.sd.ds.name(),
            &self.experiment.params.name,
            "classifier-cost",
            &json!({ "version": COST_VERSION, "model": model.key.fingerprint }),
        );
        let store = self.pipeline.store();
        if let Some(stored) = store.load_array::<f64, ndarray::Ix1>(&key)?
            && let [ms] = stored.as_slice().unwrap_or_default()
        {
            return Ok(*ms);
        }
        let ms = classifier_ms(&model.classifier, d)?;
        // Keeping it only saves the measurement next run: a store that cannot keep it
        // (read-only) is not an error.
        if let Err(e) = store.save_array(&key, &ndarray::arr1(&[ms])) {
            tracing::debug!(error = %e, "classifier cost not kept");
        }
        Ok(ms)
    }

    /// What `costs.json` holds: every technique's measured cost per query on every dataset, the
    /// classifier's, and each strategy's from them.
    pub fn costs(
        &self,
        data: &[DatasetData<'_>],
        table: &TableTwo,
        model: &Model,
    ) -> Result<Costs> {
        let exp = &self.experiment;
        let techniques: Vec<_> = [&exp.base].into_iter().chain(&exp.candidates).collect();
        let candidates = self.candidate_names();
        let position = |name: &str| candidates.iter().position(|c| c == name).unwrap_or(0);
        let average = position(&table.best_average_pair);
        let datasets = data
            .iter()
            .zip(table.all_rows())
            .zip(&table.traces)
            .map(|((d, row), trace)| {
                let measured = techniques
                    .iter()
                    .map(|t| self.pipeline.technique_cost(d.sd, &t.name, self.built(t)?))
                    .collect::<Result<Vec<_>>>()?;
                let classifier_ms = self.classifier_cost(model, d)?;
                let specific = position(row.dataset_pair.as_deref().unwrap_or_default());
                Ok(DatasetCosts {
                    dataset: d.name.clone(),
                    strategies: strategy_costs(
                        &table.strategies,
                        &measured[0],
                        &measured[1..],
                        average,
                        specific,
                        OursRun {
                            classifier_ms,
                            chosen_share: &trace.chosen_share,
                            gated: table
                                .gate
                                .map(|g| (g.fallback, row.abstention.unwrap_or(0.0))),
                        },
                    ),
                    techniques: measured,
                    classifier_ms,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Costs { datasets })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_spread_over_the_queries() {
        assert_eq!(sample(100), vec![0, 20, 40, 60, 80]);
        assert_eq!(sample(3), vec![0, 1, 2]);
        assert!(sample(0).is_empty());
    }

    #[test]
    fn the_median_is_the_middle_time() {
        let mut calls = 0;
        let ms = median_ms(&[0, 1, 2], |_| {
            calls += 1;
            Ok(())
        })
        .unwrap();
        // One untimed warm-up call, then one per query.
        assert_eq!(calls, 4);
        assert!((0.0..100.0).contains(&ms));
    }
}
