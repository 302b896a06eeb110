//! The describe and similarity stages: techniques built from manifest entries, their
//! descriptors and similarity matrices computed once and kept in the artifact store.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use anyhow::{Context as _, Result, bail};
use ndarray::Array2;
use serde::de::DeserializeOwned;
use serde_json::json;
use vpr_data::{
    ArtifactKey, DataError, Dataset, NeededFile, TechniqueEntry, content_checksum, read_precomputed,
};
use vpr_descriptors::cohog::CoHogParams;
use vpr_descriptors::densevlad::DenseVladParams;
use vpr_descriptors::hog::HogParams;
use vpr_descriptors::onnx::{OnnxParams, OnnxTechnique, learned_fingerprint, resolve_model_path};
use vpr_descriptors::sad::SadParams;
use vpr_descriptors::vlad::{PcaWhitening, Vocabulary};
use vpr_descriptors::{DescriptorError, Technique, describe_all};

use crate::context::Context;
pub use crate::learned::Training;
use crate::progress;

/// A technique ready to run.
pub enum Built {
    /// A technique implemented in Rust.
    Native(Box<dyn Technique>),
    /// A network run by ONNX Runtime, described in batches; loaded on first use.
    Onnx(Box<LazyOnnx>),
    /// A matrix VPR-Bench stored: no descriptors, only similarities.
    Precomputed { dataset: String, folder: String },
}

impl Built {
    /// The technique itself, loading a network on first use; VPR-Bench imports have none.
    pub fn technique(&self, name: &str) -> Result<&dyn Technique> {
        match self {
            Built::Native(t) => Ok(t.as_ref()),
            Built::Onnx(t) => Ok(t.get()?),
            Built::Precomputed { .. } => bail!(
                "technique `{name}` is a VPR-Bench import: it holds scores of VPR-Bench's own queries and cannot describe images"
            ),
        }
    }
}

/// An ONNX technique whose model is loaded (read, checked and given a session) only when it
/// first has images to describe, so that a run that finds everything in the store never pays
/// for it. Learned state (a `vlad` vocabulary, a whitening) is held here and handed to the
/// technique when it loads.
pub struct LazyOnnx {
    /// The technique's manifest name, for messages.
    name: String,
    /// Its checked parameters.
    params: OnnxParams,
    /// What determines its descriptors, without the learned state.
    base_fingerprint: serde_json::Value,
    /// The `vlad` pooling's vocabulary, once learned.
    vocabulary: Option<Vocabulary>,
    /// The whitening, once learned.
    pca: Option<Arc<PcaWhitening>>,
    /// The loaded technique.
    loaded: OnceLock<OnnxTechnique>,
}

impl LazyOnnx {
    /// What determines its descriptors (no model loading needed).
    pub fn fingerprint(&self) -> serde_json::Value {
        learned_fingerprint(
            self.base_fingerprint.clone(),
            self.vocabulary.as_ref(),
            self.pca.as_deref(),
        )
    }

    /// The technique's manifest name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Its checked parameters.
    pub fn params(&self) -> &OnnxParams {
        &self.params
    }

    /// The loaded technique, loading it on the first call.
    pub fn get(&self) -> Result<&OnnxTechnique> {
        if let Some(t) = self.loaded.get() {
            return Ok(t);
        }
        let context = || format!("technique `{}`", self.name);
        let mut t = self.params.clone().validate().with_context(context)?;
        if let Some(v) = &self.vocabulary {
            t.set_vocabulary(v.clone()).with_context(context)?;
        }
        if let Some(p) = &self.pca {
            t.set_pca(Arc::clone(p)).with_context(context)?;
        }
        Ok(self.loaded.get_or_init(|| t))
    }

    /// Sets the learned vocabulary (also on the technique, if loaded).
    pub fn set_vocabulary(&mut self, vocabulary: Vocabulary) -> Result<()> {
        if let Some(t) = self.loaded.get_mut() {
            t.set_vocabulary(vocabulary.clone())?;
        }
        self.vocabulary = Some(vocabulary);
        Ok(())
    }

    /// Sets the learned whitening (also on the technique, if loaded).
    pub fn set_pca(&mut self, pca: Arc<PcaWhitening>) -> Result<()> {
        if let Some(t) = self.loaded.get_mut() {
            t.set_pca(Arc::clone(&pca))?;
        }
        self.pca = Some(pca);
        Ok(())
    }
}

/// An error of either the data or the descriptor layer, for [`describe_all`].
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// Reading an image failed.
    #[error(transparent)]
    Data(#[from] DataError),
    /// Describing it failed.
    #[error(transparent)]
    Descriptor(#[from] DescriptorError),
}

/// Parses `key=value` overrides: the value as a TOML value, else as a string.
pub fn parse_overrides(sets: &[String]) -> Result<toml::Table> {
    let mut table = toml::Table::new();
    for set in sets {
        let (key, value) = set
            .split_once('=')
            .with_context(|| format!("--set `{set}`: expected key=value"))?;
        let parsed = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_owned()));
        table.insert(key.trim().to_owned(), parsed);
    }
    Ok(table)
}

fn params<T: DeserializeOwned>(entry: &TechniqueEntry, overrides: &toml::Table) -> Result<T> {
    let mut table = entry.params.clone();
    table.extend(overrides.clone());
    toml::Value::Table(table)
        .try_into()
        .with_context(|| format!("technique `{}`: invalid parameters", entry.name))
}

/// How to get a technique's model file when its entry does not say.
const DEFAULT_MODEL_HOW: &str =
    "put the onnx model there (see the technique's entry in data-manifests/)";

/// How to get VPR-Bench's precomputed matrices.
const PRECOMPUTED_HOW: &str = "run `vpr data source vpr-bench` (VPR-Bench's archive into the \
    cache), or set VPR_BENCH_DIR (or --vpr-bench-dir) to VPR-Bench's files (precomputed_matches/ \
    as VPR-Bench ships them)";

/// Where a `vpr-bench-precomputed` technique's matrix lies.
fn precomputed_path(vpr_bench_dir: &Path, dataset: &str, folder: &str) -> std::path::PathBuf {
    vpr_bench_dir
        .join("precomputed_matches")
        .join(dataset)
        .join(folder)
        .join("precomputed_data_corrected.npy")
}

/// The model file of an onnx entry, resolved (with `overrides`), and how to get it.
fn onnx_model(entry: &TechniqueEntry, overrides: &toml::Table) -> Result<(OnnxParams, NeededFile)> {
    let p: OnnxParams = params(entry, overrides)?;
    let path =
        resolve_model_path(&p.model).with_context(|| format!("technique `{}`", entry.name))?;
    let how = entry
        .obtain
        .as_deref()
        .unwrap_or(DEFAULT_MODEL_HOW)
        .to_owned();
    let file = NeededFile {
        what: "model file".into(),
        path,
        how,
    };
    Ok((p, file))
}

/// The files a technique needs besides the images (without overrides): an onnx entry's model,
/// a VPR-Bench import's matrix. `Err` when they cannot be located (the reason, for
/// [`vpr_data::Missing::Unresolved`]).
pub fn needed_files(
    entry: &TechniqueEntry,
    vpr_bench_dir: &Path,
) -> std::result::Result<Vec<NeededFile>, String> {
    match entry.kind.as_str() {
        "onnx" => onnx_model(entry, &toml::Table::new())
            .map(|(_, f)| vec![f])
            .map_err(|e| format!("{e:#}")),
        "vpr-bench-precomputed" => match precomputed(entry) {
            Ok(Built::Precomputed { dataset, folder }) => Ok(vec![NeededFile {
                what: "precomputed matrix".into(),
                path: precomputed_path(vpr_bench_dir, &dataset, &folder),
                how: PRECOMPUTED_HOW.into(),
            }]),
            Ok(_) => Ok(Vec::new()),
            Err(e) => Err(format!("{e:#}")),
        },
        _ => Ok(Vec::new()),
    }
}

/// A `vpr-bench-precomputed` entry's dataset and folder.
fn precomputed(entry: &TechniqueEntry) -> Result<Built> {
    let get = |k: &str| {
        entry
            .params
            .get(k)
            .and_then(|v| v.as_str())
            .map(str::to_owned)
            .with_context(|| {
                format!(
                    "technique `{}`: parameter `{k}` (a string) is missing",
                    entry.name
                )
            })
    };
    Ok(Built::Precomputed {
        dataset: get("dataset")?,
        folder: get("folder")?,
    })
}

/// Builds the technique a manifest entry describes, with `overrides` on its parameters; a
/// technique with learned state (`densevlad`) learns it from `training` or loads it from the
/// store (see [`crate::learned`]).
///
/// A model file that is absent fails here, naming the file, where it goes and how to get it
/// (the entry's `obtain`); an unpinned model (no `sha256`) is loaded with a warning.
pub fn build(
    ctx: &Context,
    entry: &TechniqueEntry,
    overrides: &toml::Table,
    training: &Training<'_>,
) -> Result<Built> {
    let native = |t: Box<dyn Technique>| Ok(Built::Native(t));
    match entry.kind.as_str() {
        "densevlad" => {
            let spec = params::<DenseVladParams>(entry, overrides)?
                .validate()
                .with_context(|| format!("technique `{}`", entry.name))?;
            // Overridden parameters learn state of their own (the name keys the artifacts).
            native(Box::new(crate::learned::densevlad(
                ctx,
                &entry.name,
                spec,
                training,
            )?))
        }
        "sad" => native(Box::new(params::<SadParams>(entry, overrides)?.validate()?)),
        "hog" => native(Box::new(params::<HogParams>(entry, overrides)?.validate()?)),
        "cohog" => native(Box::new(
            params::<CoHogParams>(entry, overrides)?.validate()?,
        )),
        "onnx" => {
            let (p, model) = onnx_model(entry, overrides)?;
            if !model.path.is_file() {
                bail!(
                    "technique `{}`: {} {} is missing: {}",
                    entry.name,
                    model.what,
                    model.path.display(),
                    model.how
                );
            }
            p.check()
                .with_context(|| format!("technique `{}`", entry.name))?;
            // An unpinned model is identified by the sha256 it is found to have; a pinned one
            // by its entry alone, so that nothing is read until the network runs.
            let found = if p.sha256.is_none() {
                let bytes = std::fs::read(&model.path)
                    .with_context(|| format!("cannot read {}", model.path.display()))?;
                let sha = vpr_descriptors::onnx::sha256_hex(&bytes);
                tracing::warn!(
                    "technique `{}`: model {} is not pinned by a sha256 in its manifest entry; its sha256 {sha} keys the artifacts",
                    entry.name,
                    model.path.display(),
                );
                Some(sha)
            } else {
                None
            };
            let mut lazy = LazyOnnx {
                name: entry.name.clone(),
                base_fingerprint: p.fingerprint(found.as_deref()),
                params: p,
                vocabulary: None,
                pca: None,
                loaded: OnceLock::new(),
            };
            if lazy.params.learns() {
                crate::learned::onnx(ctx, &mut lazy, training)?;
            }
            Ok(Built::Onnx(Box::new(lazy)))
        }
        "vpr-bench-precomputed" => precomputed(entry),
        other => bail!(
            "technique `{}`: unknown kind `{other}` (known: sad, hog, cohog, densevlad, onnx, vpr-bench-precomputed)",
            entry.name
        ),
    }
}

/// Which images of a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The query images.
    Query,
    /// The reference images.
    Ref,
}

/// A dataset opened for the stages, with the checksum that keys its artifacts.
pub struct StageDataset {
    /// The dataset.
    pub ds: Dataset,
    /// Its content checksum.
    pub checksum: String,
}

impl StageDataset {
    /// Opens a dataset folder and computes its content checksum (once per folder and process:
    /// a stage opens the datasets of its experiment again for every learned technique).
    pub fn open(dir: &Path) -> Result<Self> {
        static CHECKSUMS: OnceLock<Mutex<HashMap<PathBuf, String>>> = OnceLock::new();
        let ds = Dataset::open(dir)?;
        let key = dir.canonicalize().unwrap_or_else(|_| dir.to_owned());
        let checksums = CHECKSUMS.get_or_init(Default::default);
        let known = checksums
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&key)
            .cloned();
        let checksum = match known {
            Some(c) => c,
            None => {
                let c = content_checksum(dir)?;
                checksums
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .insert(key, c.clone());
                c
            }
        };
        Ok(StageDataset { ds, checksum })
    }

    /// Opens a manifest dataset under the data root, saying how to fetch it when it is missing.
    pub fn open_entry(ctx: &Context, entry: &vpr_data::DatasetEntry) -> Result<Self> {
        Self::open(&ctx.data_root.join(&entry.folder))
            .with_context(|| format!("dataset `{}` ({})", entry.name, entry.how_to_get()))
    }
}

/// Everything that determines what a built technique computes.
pub fn fingerprint(built: &Built) -> serde_json::Value {
    match built {
        Built::Native(t) => t.fingerprint(),
        Built::Onnx(t) => t.fingerprint(),
        Built::Precomputed { dataset, folder } => json!({ "vpr-bench": [dataset, folder] }),
    }
}

/// The descriptors of one side of a dataset, from the store or computed.
pub fn descriptors(
    ctx: &Context,
    sd: &StageDataset,
    name: &str,
    built: &Built,
    side: Side,
) -> Result<Array2<f32>> {
    let (kind, paths) = match side {
        Side::Query => ("query-descriptors", sd.ds.queries()),
        Side::Ref => ("ref-descriptors", sd.ds.refs()),
    };
    let key = ArtifactKey::new(
        sd.ds.name(),
        name,
        kind,
        &json!({ "technique": fingerprint(built), "dataset": sd.checksum }),
    );
    let label = format!(
        "{name} {}",
        if side == Side::Query {
            "queries"
        } else {
            "refs"
        }
    );
    ctx.store.get_or_compute(&key, || -> Result<Array2<f32>> {
        let bar = progress::bar(paths.len() as u64, &label, ctx.quiet);
        let load = |i: usize| vpr_data::dataset::load_image(&paths[i]);
        let tick = || bar.inc(1);
        let out = match built {
            Built::Native(t) => {
                describe_all::<StageError>(t.as_ref(), paths.len(), |i| Ok(load(i)?), &tick)?
            }
            Built::Onnx(t) => {
                t.get()?
                    .describe_all::<StageError>(paths.len(), |i| Ok(load(i)?), &tick)?
            }
            Built::Precomputed { .. } => {
                bail!("technique `{name}` is a VPR-Bench import and has no descriptors")
            }
        };
        bar.finish_and_clear();
        Ok(out)
    })
}

/// The query×reference similarity matrix of a technique on a dataset, from the store or
/// computed (describing what is not yet described).
pub fn similarity(
    ctx: &Context,
    sd: &StageDataset,
    name: &str,
    built: &Built,
    vpr_bench_dir: &Path,
) -> Result<Array2<f32>> {
    if let Built::Precomputed { dataset, folder } = built {
        let path = precomputed_path(vpr_bench_dir, dataset, folder);
        let source = vpr_data::dataset::file_sha256(&path)?;
        let key = ArtifactKey::new(
            sd.ds.name(),
            name,
            "similarity",
            &json!({ "source": source }),
        );
        return ctx.store.get_or_compute(&key, || -> Result<_> {
            let m = read_precomputed(&path)?.similarity;
            sd.ds.check_matrix(&path, m.nrows(), m.ncols())?;
            Ok(m)
        });
    }
    let key = ArtifactKey::new(
        sd.ds.name(),
        name,
        "similarity",
        &json!({ "technique": fingerprint(built), "dataset": sd.checksum }),
    );
    if let Some(m) = ctx.store.load_array(&key)? {
        return Ok(m);
    }
    let q = descriptors(ctx, sd, name, built, Side::Query)?;
    let r = descriptors(ctx, sd, name, built, Side::Ref)?;
    let m = match built {
        Built::Native(t) => t.similarity(q.view(), r.view())?,
        Built::Onnx(t) => t.get()?.similarity(q.view(), r.view())?,
        Built::Precomputed { .. } => bail!("technique `{name}` is a VPR-Bench import"),
    };
    ctx.store.save_array(&key, &m)?;
    Ok(m)
}
