//! Learned state of techniques (DenseVLAD's vocabulary and PCA-whitening; an ONNX technique's
//! `vlad` vocabulary and `pca_whiten` whitening): learned from training images, kept in the
//! artifact store, loaded once per process.
//!
//! Which images train a technique ([`Training`]): in an experiment, the training split of every
//! combined dataset — the training queries and the same leading share of the references, as the
//! classifier's PCA uses (`experiment::pca_rows`); for `vpr similarity --dataset DIR` outside
//! an experiment, that dataset's reference images (documented fallback: the references are the
//! map, never the queries under test). The vocabulary is keyed by the technique's
//! vocabulary-determining parameters and the training images' identity (each dataset's content
//! checksum and the index ranges used); the PCA additionally by the vocabulary's checksum. The
//! technique's fingerprint holds both checksums, so its descriptors are re-keyed whenever the
//! learned state changes. An ONNX technique's state is keyed the same way by its fingerprint
//! (model checksum and parameters) and the training images; its network is loaded only when
//! something is not yet in the store.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, OnceLock};

use anyhow::{Context as _, Result, bail};
use ndarray::{Array1, Array2, Axis, concatenate, s};
use rayon::prelude::*;
use serde_json::{Value, json};
use vpr_data::{ArtifactKey, DatasetRole, Experiment, Splits};
use vpr_descriptors::densevlad::{DenseVlad, DenseVladSpec};
use vpr_descriptors::onnx::Pooling;
use vpr_descriptors::vlad::{PcaWhitening, Vocabulary};

use crate::context::Context;
use crate::pipeline::{LazyOnnx, StageDataset, StageError};
use crate::progress;

/// Bumped whenever the way learned state is computed from the same inputs changes.
const VERSION: u32 = 1;

/// Where a learned technique's training images come from.
pub enum Training<'a> {
    /// An experiment: the training split of its combined datasets.
    Experiment(&'a Experiment),
    /// Outside an experiment: the reference images of this dataset.
    Dataset(&'a StageDataset),
    /// None known: building a learned technique fails.
    None,
}

/// The training images and what identifies them.
struct TrainingImages {
    paths: Vec<PathBuf>,
    identity: Value,
}

fn training_images(ctx: &Context, training: &Training<'_>) -> Result<TrainingImages> {
    match training {
        Training::Dataset(sd) => Ok(TrainingImages {
            paths: sd.ds.refs().to_vec(),
            identity: json!([{ "dataset": sd.checksum, "refs": [0, sd.ds.refs().len()] }]),
        }),
        Training::Experiment(exp) => {
            let mut paths = Vec::new();
            let mut identity = Vec::new();
            for (entry, role) in &exp.datasets {
                if *role != DatasetRole::Combined {
                    continue;
                }
                let sd = StageDataset::open_entry(ctx, entry)?;
                let n_queries = sd.ds.n_queries();
                let splits = Splits::for_role(*role, n_queries, exp.split);
                let share = splits.train.len() as f64 / n_queries.max(1) as f64;
                let ref_end = ((sd.ds.refs().len() as f64) * share).round() as usize;
                paths.extend_from_slice(&sd.ds.queries()[splits.train.clone()]);
                paths.extend_from_slice(&sd.ds.refs()[..ref_end]);
                identity.push(json!({
                    "dataset": sd.checksum,
                    "queries": [splits.train.start, splits.train.end],
                    "refs": [0, ref_end],
                }));
            }
            if paths.is_empty() {
                bail!(
                    "experiment `{}` has no combined dataset to learn from",
                    exp.params.name
                );
            }
            Ok(TrainingImages {
                paths,
                identity: Value::Array(identity),
            })
        }
        Training::None => bail!(
            "this technique learns from training images: use it in an experiment, or with `vpr similarity --dataset DIR` (which learns from DIR's references)"
        ),
    }
}

/// The learned techniques loaded in this process, by their PCA key's fingerprint.
fn cache() -> &'static Mutex<HashMap<String, Arc<DenseVlad>>> {
    static CACHE: OnceLock<Mutex<HashMap<String, Arc<DenseVlad>>>> = OnceLock::new();
    CACHE.get_or_init(|| Mutex::new(HashMap::new()))
}

/// The whitenings of ONNX techniques loaded in this process, by their key's fingerprint.
fn pca_cache() -> &'static Mutex<HashMap<String, Arc<PcaWhitening>>> {
    static CACHE: OnceLock<Mutex<HashMap<String, Arc<PcaWhitening>>>> = OnceLock::new();
    CACHE.get_or_init(|| Mutex::new(HashMap::new()))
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

/// Learns what an ONNX technique learns — its `vlad` vocabulary, then its whitening of the
/// pooled rows — on `training`, or loads it from the store, and sets it on `lazy`.
pub fn onnx(ctx: &Context, lazy: &mut LazyOnnx, training: &Training<'_>) -> Result<()> {
    let images = training_images(ctx, training)?;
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
        let centres = ctx
            .store
            .get_or_compute(&key("vocabulary", lazy), || -> Result<Array2<f32>> {
                let t = lazy.get()?;
                let quota = t.vlad_quota(n);
                let bar = progress::bar(n as u64, &format!("{name} vocabulary samples"), ctx.quiet);
                let features = t.local_features_all(n, quota, load, &|| bar.inc(1))?;
                bar.finish_and_clear();
                ctx.say(format!(
                    "{name}: learning the vlad vocabulary from {} local features of {n} training images",
                    features.nrows()
                ));
                Ok(t.train_vocabulary(features.view())?.centres().to_owned())
            })
            .with_context(|| format!("technique `{name}`: vocabulary"))?;
        lazy.set_vocabulary(Vocabulary::new(centres)?)?;
    }
    if lazy.params().pca_whiten.is_some() {
        let pca_key = key("pca", lazy);
        let cached = pca_cache()
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&pca_key.fingerprint)
            .cloned();
        let pca = match cached {
            Some(p) => p,
            None => {
                let stacked = ctx
                    .store
                    .get_or_compute(&pca_key, || -> Result<Array2<f32>> {
                        let t = lazy.get()?;
                        let bar = progress::bar(n as u64, &format!("{name} pca rows"), ctx.quiet);
                        let rows = t.describe_pooled_all(n, load, &|| bar.inc(1))?;
                        bar.finish_and_clear();
                        ctx.say(format!(
                            "{name}: learning the pca-whitening of {n} training rows"
                        ));
                        let p = t.fit_pca(rows.view())?.context("pca_whiten is set")?;
                        Ok(stack_pca(&p))
                    })
                    .with_context(|| format!("technique `{name}`: pca-whitening"))?;
                let p = Arc::new(unstack_pca(&stacked)?);
                pca_cache()
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .insert(pca_key.fingerprint, Arc::clone(&p));
                p
            }
        };
        lazy.set_pca(pca)?;
    }
    Ok(())
}

/// DenseVLAD with its vocabulary and PCA learned on `training` (from the store when there).
pub fn densevlad(
    ctx: &Context,
    name: &str,
    spec: DenseVladSpec,
    training: &Training<'_>,
) -> Result<Arc<DenseVlad>> {
    let images = training_images(ctx, training)?;
    let load = |i: usize| vpr_data::dataset::load_image(&images.paths[i]);
    let n = images.paths.len();
    let voc_key = ArtifactKey::new(
        "_",
        name,
        "vocabulary",
        &json!({ "spec": spec.vocabulary_fingerprint(), "images": images.identity, "version": VERSION }),
    );
    let centres = ctx
        .store
        .get_or_compute(&voc_key, || -> Result<Array2<f32>> {
            let quota = spec.params().training_descriptors.div_ceil(n.max(1));
            let bar = progress::bar(n as u64, &format!("{name} vocabulary samples"), ctx.quiet);
            let samples = (0..n)
                .into_par_iter()
                .map(|i| -> Result<Array2<f32>> {
                    let image = load(i)?;
                    let s = spec.training_sample(&image, quota)?;
                    bar.inc(1);
                    Ok(s)
                })
                .collect::<Result<Vec<_>>>()?;
            bar.finish_and_clear();
            let views: Vec<_> = samples.iter().map(|s| s.view()).collect();
            let all = concatenate(Axis(0), &views)?;
            let cap = spec.params().training_descriptors;
            let all = if all.nrows() > cap {
                all.slice(s![..cap, ..]).to_owned()
            } else {
                all
            };
            ctx.say(format!(
                "{name}: learning {} words from {} descriptors of {n} training images",
                spec.params().words,
                all.nrows()
            ));
            Ok(spec.train_vocabulary(all.view())?.centres().to_owned())
        })
        .with_context(|| format!("technique `{name}`: vocabulary"))?;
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
    if let Some(t) = cache()
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .get(&pca_key.fingerprint)
    {
        return Ok(Arc::clone(t));
    }
    let pca = if spec.params().pca_dims == 0 {
        None
    } else {
        // Stored as one array: the mean, then the projection's rows.
        let stacked = ctx
            .store
            .get_or_compute(&pca_key, || -> Result<Array2<f32>> {
                let bar = progress::bar(n as u64, &format!("{name} pca vlad"), ctx.quiet);
                let d = vocabulary.vlad_dim();
                let mut rows = Array2::<f32>::zeros((n, d));
                rows.outer_iter_mut()
                    .into_par_iter()
                    .enumerate()
                    .try_for_each(|(i, mut row)| -> Result<()> {
                        row.assign(&spec.vlad(&load(i)?, &vocabulary)?);
                        bar.inc(1);
                        Ok(())
                    })?;
                bar.finish_and_clear();
                ctx.say(format!(
                    "{name}: learning the pca-whitening of {n} vlad vectors"
                ));
                let p = spec
                    .train_pca(rows.view())?
                    .context("pca_dims is positive")?;
                Ok(stack_pca(&p))
            })
            .with_context(|| format!("technique `{name}`: pca-whitening"))?;
        Some(unstack_pca(&stacked)?)
    };
    let t = Arc::new(DenseVlad::new(spec, vocabulary, pca)?);
    cache()
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .insert(pca_key.fingerprint, Arc::clone(&t));
    Ok(t)
}
