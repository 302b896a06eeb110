//! Measuring what a technique costs per query on a dataset: describing one query image and
//! matching it against every reference, medians over a few queries, kept in the artifact store
//! so a rerun measures nothing again. VPR-Bench imports take the times VPR-Bench stored.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context as _, Result, bail};
use ndarray::s;
use serde_json::json;
use vpr_classifier::Classifier;
use vpr_data::{ArtifactKey, read_precomputed};
use vpr_descriptors::Technique as _;
use vpr_eval::cost::TechniqueCost;

use crate::context::Context;
use crate::experiment::DatasetData;
use crate::pipeline::{self, Built, Side, StageDataset};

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

/// What technique `name` costs per query on `sd`: from the store, else measured and stored.
pub fn technique(
    ctx: &Context,
    sd: &StageDataset,
    name: &str,
    built: &Built,
    vpr_bench_dir: &Path,
) -> Result<TechniqueCost> {
    if let Built::Precomputed { dataset, folder } = built {
        let path = vpr_bench_dir
            .join("precomputed_matches")
            .join(dataset)
            .join(folder)
            .join("precomputed_data_corrected.npy");
        let stored = read_precomputed(&path)?;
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
            "technique": pipeline::fingerprint(built),
            "dataset": sd.checksum,
        }),
    );
    if let Some(bytes) = ctx.store.load_bytes(&key, "json")? {
        let path = ctx.store.path(&key, "json");
        return serde_json::from_slice(&bytes)
            .with_context(|| format!("{}: not a technique cost", path.display()));
    }
    let queries = sample(sd.ds.n_queries());
    let images = queries
        .iter()
        .map(|&q| Ok((q, vpr_data::dataset::load_image(&sd.ds.queries()[q])?)))
        .collect::<Result<std::collections::BTreeMap<_, _>>>()?;
    let describe_ms = median_ms(&queries, |q| {
        match built {
            Built::Native(t) => drop(t.describe(&images[&q])?),
            Built::Onnx(t) => drop(t.get()?.describe_batch(std::slice::from_ref(&images[&q]))?),
            Built::Precomputed { .. } => bail!("technique `{name}` is a VPR-Bench import"),
        }
        Ok(())
    })?;
    let descriptors = pipeline::descriptors(ctx, sd, name, built, Side::Query)?;
    let refs = pipeline::descriptors(ctx, sd, name, built, Side::Ref)?;
    let match_ms = median_ms(&queries, |q| {
        let one = descriptors.slice(s![q..q + 1, ..]);
        match built {
            Built::Native(t) => drop(t.similarity(one, refs.view())?),
            Built::Onnx(t) => drop(t.get()?.similarity(one, refs.view())?),
            Built::Precomputed { .. } => bail!("technique `{name}` is a VPR-Bench import"),
        }
        Ok(())
    })?;
    let cost = TechniqueCost {
        technique: name.to_owned(),
        describe_ms,
        match_ms,
        source: "measured".into(),
    };
    ctx.store
        .save_bytes(&key, "json", &serde_json::to_vec_pretty(&cost)?)?;
    Ok(cost)
}

/// Milliseconds for the classifier to choose for one query of `d`: its difference features
/// from the base's top-1 and the forward pass.
pub fn classifier(model: &Classifier, d: &DatasetData) -> Result<f64> {
    median_ms(&sample(d.queries.nrows()), |q| {
        let r = d.base_top1[q];
        let features = model.features(d.queries.row(q), d.refs.row(r))?;
        std::hint::black_box(model.choose(model.logits(features.view()).view()));
        Ok(())
    })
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
