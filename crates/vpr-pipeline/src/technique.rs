//! Techniques built from their manifest entries: native ones, ONNX networks loaded on first use,
//! and VPR-Bench's precomputed matrices; and the set an experiment builds once.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use serde::de::DeserializeOwned;
use serde_json::json;
use vpr_data::DataError;
use vpr_data::vpr_bench::precomputed_path;
use vpr_descriptors::Technique;
use vpr_descriptors::cohog::CoHogParams;
use vpr_descriptors::densevlad::DenseVladParams;
use vpr_descriptors::hog::HogParams;
use vpr_descriptors::onnx::{OnnxParams, OnnxTechnique, learned_fingerprint, resolve_model_path};
use vpr_descriptors::sad::SadParams;
use vpr_descriptors::vlad::{PcaWhitening, Vocabulary};
use vpr_project::{NeededFile, TechniqueEntry, TechniqueKind};

use crate::learned::{self, Training};
use crate::{Pipeline, PipelineError, Result};

/// A technique ready to run.
pub enum Built {
    /// A technique implemented in Rust.
    Native(Box<dyn Technique>),
    /// A network run by ONNX Runtime, described in batches; loaded on first use.
    Onnx(Box<LazyOnnx>),
    /// A matrix VPR-Bench stored: no descriptors, only similarities.
    Precomputed {
        /// VPR-Bench's dataset folder name.
        dataset: String,
        /// VPR-Bench's technique folder name.
        folder: String,
        /// The matrix's file.
        path: PathBuf,
    },
}

impl Built {
    /// The technique itself, loading a network on first use; VPR-Bench imports have none.
    pub fn technique(&self, name: &str) -> Result<&dyn Technique> {
        match self {
            Built::Native(t) => Ok(t.as_ref()),
            Built::Onnx(t) => Ok(t.get()?),
            Built::Precomputed { .. } => Err(PipelineError::Precomputed {
                technique: name.to_owned(),
            }),
        }
    }

    /// Everything that determines what the technique computes.
    pub fn fingerprint(&self) -> serde_json::Value {
        match self {
            Built::Native(t) => t.fingerprint(),
            Built::Onnx(t) => t.fingerprint(),
            Built::Precomputed {
                dataset, folder, ..
            } => json!({ "vpr-bench": [dataset, folder] }),
        }
    }

    /// Whether this is a VPR-Bench import.
    pub fn is_precomputed(&self) -> bool {
        matches!(self, Built::Precomputed { .. })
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
        let load = || -> vpr_descriptors::Result<OnnxTechnique> {
            let mut t = self.params.clone().validate()?;
            if let Some(v) = &self.vocabulary {
                t.set_vocabulary(v.clone())?;
            }
            if let Some(p) = &self.pca {
                t.set_pca(Arc::clone(p))?;
            }
            Ok(t)
        };
        let t = load().map_err(|e| PipelineError::from(e).in_technique(&self.name))?;
        Ok(self.loaded.get_or_init(|| t))
    }

    /// Sets the learned vocabulary (also on the technique, if loaded).
    pub(crate) fn set_vocabulary(&mut self, vocabulary: Vocabulary) -> Result<()> {
        if let Some(t) = self.loaded.get_mut() {
            t.set_vocabulary(vocabulary.clone())?;
        }
        self.vocabulary = Some(vocabulary);
        Ok(())
    }

    /// Sets the learned whitening (also on the technique, if loaded).
    pub(crate) fn set_pca(&mut self, pca: Arc<PcaWhitening>) -> Result<()> {
        if let Some(t) = self.loaded.get_mut() {
            t.set_pca(Arc::clone(&pca))?;
        }
        self.pca = Some(pca);
        Ok(())
    }
}

/// Wraps an error about `entry`'s parameters with where they come from: its manifest file, and
/// `--set` when overridden.
fn from_entry(
    entry: &TechniqueEntry,
    overrides: &toml::Table,
    error: PipelineError,
) -> PipelineError {
    PipelineError::Params {
        manifest: entry.manifest.clone(),
        entry: entry.name.clone(),
        overridden: !overrides.is_empty(),
        error: Box::new(error),
    }
}

/// The entry's parameters with `overrides` on them, as `T`.
fn params<T: DeserializeOwned>(entry: &TechniqueEntry, overrides: &toml::Table) -> Result<T> {
    let mut table = entry.params.clone();
    table.extend(overrides.clone());
    toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| {
            let error = PipelineError::InvalidParams {
                technique: entry.name.clone(),
                reason: e.to_string(),
            };
            from_entry(entry, overrides, error)
        })
}

/// [`params`], then the implementation's own check of them; either error names where the
/// parameters come from.
fn checked<T: DeserializeOwned, V>(
    entry: &TechniqueEntry,
    overrides: &toml::Table,
    validate: impl FnOnce(T) -> vpr_descriptors::Result<V>,
) -> Result<V> {
    validate(params(entry, overrides)?).map_err(|e| from_entry(entry, overrides, e.into()))
}

/// How to get a technique's model file when its entry does not say.
const DEFAULT_MODEL_HOW: &str =
    "put the onnx model there (see the technique's entry in data-manifests/)";

/// How to get VPR-Bench's precomputed matrices.
const PRECOMPUTED_HOW: &str = "run `vpr data source vpr-bench` (VPR-Bench's archive into the \
    cache), or set VPR_BENCH_DIR (or --vpr-bench-dir) to VPR-Bench's files (precomputed_matches/ \
    as VPR-Bench ships them)";

/// The model file of an onnx entry, resolved (with `overrides`), and how to get it.
fn onnx_model(entry: &TechniqueEntry, overrides: &toml::Table) -> Result<(OnnxParams, NeededFile)> {
    let p: OnnxParams = params(entry, overrides)?;
    let path = resolve_model_path(&p.model)
        .map_err(|e| PipelineError::from(e).in_technique(&entry.name))?;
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

/// A `vpr-bench-precomputed` entry's matrix under `vpr_bench_dir`.
fn precomputed(entry: &TechniqueEntry, vpr_bench_dir: &Path) -> Result<Built> {
    let get = |param: &'static str| {
        entry
            .params
            .get(param)
            .and_then(|v| v.as_str())
            .map(str::to_owned)
            .ok_or_else(|| PipelineError::MissingParam {
                technique: entry.name.clone(),
                param,
            })
    };
    let (dataset, folder) = (get("dataset")?, get("folder")?);
    let path = precomputed_path(vpr_bench_dir, &dataset, &folder);
    Ok(Built::Precomputed {
        dataset,
        folder,
        path,
    })
}

/// The files a technique needs besides the images (without overrides): an onnx entry's model,
/// a VPR-Bench import's matrix. `Err` when they cannot be located (the reason, for
/// [`vpr_project::Missing::Unresolved`]).
pub fn needed_files(
    entry: &TechniqueEntry,
    vpr_bench_dir: &Path,
) -> std::result::Result<Vec<NeededFile>, String> {
    match entry.kind {
        TechniqueKind::Onnx => onnx_model(entry, &toml::Table::new())
            .map(|(_, f)| vec![f])
            .map_err(|e| e.to_string()),
        TechniqueKind::VprBenchPrecomputed => match precomputed(entry, vpr_bench_dir) {
            Ok(Built::Precomputed { path, .. }) => Ok(vec![NeededFile {
                what: "precomputed matrix".into(),
                path,
                how: PRECOMPUTED_HOW.into(),
            }]),
            Ok(_) => Ok(Vec::new()),
            Err(e) => Err(e.to_string()),
        },
        _ => Ok(Vec::new()),
    }
}

impl Pipeline {
    /// Builds the technique a manifest entry describes, with `overrides` on its parameters; a
    /// technique with learned state (DenseVLAD, an ONNX `vlad` pooling or whitening) learns it
    /// from `training` or loads it from the store (see [`Training`]).
    ///
    /// A model file that is absent fails here, naming the file, where it goes and how to get it
    /// (the entry's `obtain`); an unpinned model (no `sha256`) is loaded with a warning.
    pub fn build(
        &self,
        entry: &TechniqueEntry,
        overrides: &toml::Table,
        training: &Training<'_>,
    ) -> Result<Built> {
        let native = |t: Box<dyn Technique>| Ok(Built::Native(t));
        match entry.kind {
            TechniqueKind::DenseVlad => {
                let spec = checked(entry, overrides, DenseVladParams::validate)?;
                // Overridden parameters learn state of their own (the name keys the artifacts).
                native(Box::new(learned::densevlad(
                    self,
                    &entry.name,
                    spec,
                    training,
                )?))
            }
            TechniqueKind::Sad => native(Box::new(checked(entry, overrides, SadParams::validate)?)),
            TechniqueKind::Hog => native(Box::new(checked(entry, overrides, HogParams::validate)?)),
            TechniqueKind::CoHog => {
                native(Box::new(checked(entry, overrides, CoHogParams::validate)?))
            }
            TechniqueKind::Onnx => self.build_onnx(entry, overrides, training),
            TechniqueKind::VprBenchPrecomputed => precomputed(entry, self.vpr_bench_dir()),
        }
    }

    /// [`Pipeline::build`] of an ONNX entry: its model located and identified, its learned state
    /// learned or loaded; the network itself is loaded only when it has images to describe.
    fn build_onnx(
        &self,
        entry: &TechniqueEntry,
        overrides: &toml::Table,
        training: &Training<'_>,
    ) -> Result<Built> {
        let (p, model) = onnx_model(entry, overrides)?;
        if !model.path.is_file() {
            return Err(PipelineError::MissingFile {
                technique: entry.name.clone(),
                what: model.what,
                path: model.path,
                how: model.how,
            });
        }
        p.check()
            .map_err(|e| from_entry(entry, overrides, e.into()))?;
        // An unpinned model is identified by the sha256 it is found to have; a pinned one by
        // its entry alone, so that nothing is read until the network runs.
        let found = if p.sha256.is_none() {
            let bytes = std::fs::read(&model.path).map_err(|error| DataError::Io {
                path: model.path.clone(),
                error,
            })?;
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
            learned::onnx(self, &mut lazy, training)?;
        }
        Ok(Built::Onnx(Box::new(lazy)))
    }
}

/// Techniques built once, by their manifest names.
#[derive(Default)]
pub struct Techniques {
    built: BTreeMap<String, Built>,
}

impl Techniques {
    /// Builds every entry (each name once) without overrides, learning from `training`.
    pub fn build<'e>(
        pipeline: &Pipeline,
        entries: impl IntoIterator<Item = &'e TechniqueEntry>,
        training: &Training<'_>,
    ) -> Result<Self> {
        let mut built = BTreeMap::new();
        for entry in entries {
            if !built.contains_key(&entry.name) {
                let b = pipeline.build(entry, &toml::Table::new(), training)?;
                built.insert(entry.name.clone(), b);
            }
        }
        Ok(Techniques { built })
    }

    /// Adds (or replaces) the technique called `name`.
    pub(crate) fn insert(&mut self, name: &str, built: Built) {
        self.built.insert(name.to_owned(), built);
    }

    /// The technique called `name`.
    ///
    /// # Panics
    /// When `name` was not built: the set is built from the entries its caller then asks for.
    pub fn get(&self, name: &str) -> &Built {
        match self.built.get(name) {
            Some(b) => b,
            None => panic!("technique `{name}` was not built"),
        }
    }

    /// Every technique, by name.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Built)> {
        self.built.iter().map(|(n, b)| (n.as_str(), b))
    }
}
