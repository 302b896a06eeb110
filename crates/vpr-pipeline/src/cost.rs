//! Measuring what a technique costs per query on a dataset: describing one query image and
//! matching it against every reference, medians over a few queries, kept in the artifact store
//! so a rerun measures nothing again. VPR-Bench imports take the times VPR-Bench stored.

use std::time::Instant;

use ndarray::s;
use serde_json::json;
use vpr_classifier::Classifier;
use vpr_data::read_precomputed;
use vpr_eval::cost::{OursRun, SharedPass, TechniqueCost, strategy_costs};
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

/// The sampled queries of `sd` ([`sample`]) and their images, decoded before any timing.
fn sampled_queries(
    sd: &StageDataset,
) -> Result<(
    Vec<usize>,
    std::collections::BTreeMap<usize, image::DynamicImage>,
)> {
    let queries = sample(sd.ds.n_queries());
    let images = queries
        .iter()
        .map(|&q| Ok((q, vpr_data::dataset::load_image(&sd.ds.queries()[q])?)))
        .collect::<Result<_>>()?;
    Ok((queries, images))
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
                shares_pass_with: Vec::new(),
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
        self.kept_json(&key, "a technique cost", || self.measure(sd, name, built))
    }

    /// The JSON value kept under `key` (`what` names it in errors), else `compute`'s, kept.
    fn kept_json<T: serde::Serialize + serde::de::DeserializeOwned>(
        &self,
        key: &ArtifactKey,
        what: &'static str,
        compute: impl FnOnce() -> Result<T>,
    ) -> Result<T> {
        if let Some(bytes) = self.store().load_bytes(key, "json")? {
            return serde_json::from_slice(&bytes).map_err(|e| PipelineError::Stored {
                path: self.store().path(key, "json"),
                reason: format!("not {what}: {e}"),
            });
        }
        let value = compute()?;
        let bytes = serde_json::to_vec_pretty(&value).map_err(|e| PipelineError::Json {
            what,
            reason: e.to_string(),
        })?;
        self.store().save_bytes(key, "json", &bytes)?;
        Ok(value)
    }

    /// [`Pipeline::technique_cost`] measured: describing a sampled query, then matching its
    /// descriptor against every reference.
    fn measure(&self, sd: &StageDataset, name: &str, built: &Built) -> Result<TechniqueCost> {
        let technique = built.technique(name)?;
        let (queries, images) = sampled_queries(sd)?;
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
            shares_pass_with: Vec::new(),
        })
    }

    /// What describing one query of `sd` with all of `group` (techniques that read one
    /// network) in one pass costs: from the store, else measured and stored.
    pub fn shared_pass_cost(
        &self,
        sd: &StageDataset,
        group: &[(&str, &Built)],
    ) -> Result<SharedPass> {
        let names: Vec<String> = group.iter().map(|(n, _)| (*n).to_owned()).collect();
        let key = ArtifactKey::new(
            sd.ds.name(),
            &names.join("+"),
            "pass-cost",
            &json!({
                "version": COST_VERSION,
                "techniques": group.iter().map(|(_, b)| b.fingerprint()).collect::<Vec<_>>(),
                "dataset": sd.checksum,
            }),
        );
        self.kept_json(&key, "a shared pass's cost", || {
            let techniques = group
                .iter()
                .map(|(n, b)| b.technique(n))
                .collect::<Result<Vec<_>>>()?;
            let (queries, images) = sampled_queries(sd)?;
            let describe_ms = median_ms(&queries, |q| {
                drop(vpr_descriptors::describe_together(
                    &techniques,
                    &images[&q],
                )?);
                Ok(())
            })?;
            Ok(SharedPass {
                techniques: names,
                describe_ms,
            })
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

    /// The experiment's techniques (base and candidates) that read one network, two or more
    /// a group, in the experiment's order; precomputed imports share nothing.
    fn pass_groups(&self) -> Vec<Vec<(&str, &Built)>> {
        let exp = &self.experiment;
        let names: Vec<&str> = [&exp.base]
            .into_iter()
            .chain(&exp.candidates)
            .map(|t| t.name.as_str())
            .collect();
        let mut groups: Vec<Vec<(&str, &Built)>> = Vec::new();
        for &name in &names {
            if groups.iter().flatten().any(|(n, _)| *n == name) {
                continue;
            }
            let partners = self.techniques.network_partners(name);
            let group: Vec<(&str, &Built)> = names
                .iter()
                .filter_map(|n| partners.iter().find(|(p, _)| p == n).copied())
                .collect();
            if group.len() > 1 {
                groups.push(group);
            }
        }
        groups
    }

    /// What `costs.json` holds: every technique's measured cost per query on every dataset, the
    /// classifier's, and each strategy's from them (a shared network pass counted once where a
    /// strategy runs several of its techniques).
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
                let mut measured = techniques
                    .iter()
                    .map(|t| self.pipeline.technique_cost(d.sd, &t.name, self.built(t)?))
                    .collect::<Result<Vec<_>>>()?;
                let groups = self.pass_groups();
                let shared_passes = groups
                    .iter()
                    .map(|g| self.pipeline.shared_pass_cost(d.sd, g))
                    .collect::<Result<Vec<_>>>()?;
                for (cost, t) in measured.iter_mut().zip(&techniques) {
                    cost.shares_pass_with = shared_passes
                        .iter()
                        .filter(|p| p.techniques.contains(&t.name))
                        .flat_map(|p| p.techniques.iter().filter(|n| **n != t.name).cloned())
                        .collect();
                }
                let classifier_ms = self.classifier_cost(model, d)?;
                let specific = position(row.dataset_pair.as_deref().unwrap_or_default());
                Ok(DatasetCosts {
                    dataset: d.name.clone(),
                    strategies: strategy_costs(
                        &table.strategies,
                        &measured[0],
                        &measured[1..],
                        &shared_passes,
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
                    shared_passes,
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
