//! Techniques built from their manifest entries: native ones, ONNX networks loaded on first use,
//! and VPR-Bench's precomputed matrices; and the set an experiment builds once.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde_json::json;
use vpr_data::vpr_bench::precomputed_path;
use vpr_descriptors::Technique;
use vpr_descriptors::onnx::network::SharedNetwork;
use vpr_descriptors::onnx::{LazyOnnx, OnnxParams, resolve_model_path};
use vpr_descriptors::spec::{PrecomputedParams, TechniqueSpec};
use vpr_project::{NeededFile, TechniqueEntry};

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
            Built::Onnx(t) => t
                .get()
                .map(|t| t as &dyn Technique)
                .map_err(|e| PipelineError::from(e).in_technique(name)),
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

    /// The network this technique shares with others of its set
    /// ([`Techniques::share_networks`]), if it shares one.
    pub fn shared_network(&self) -> Option<&Arc<SharedNetwork>> {
        match self {
            Built::Onnx(t) => t.shared_network(),
            _ => None,
        }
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

/// The entry's specification: its kind with its parameters, `overrides` on them, deserialised
/// as the kind's parameters.
pub fn entry_spec(entry: &TechniqueEntry, overrides: &toml::Table) -> Result<TechniqueSpec> {
    let invalid = |reason: String| {
        let error = PipelineError::InvalidParams {
            technique: entry.name.clone(),
            reason,
        };
        from_entry(entry, overrides, error)
    };
    let mut table = entry.params.clone();
    table.extend(overrides.clone());
    // The kind is the entry's; a parameter of that name would change the implementation.
    if table.contains_key(KIND) {
        return Err(invalid(format!(
            "unknown field `{KIND}`: the kind is the entry's, not a parameter"
        )));
    }
    table.insert(KIND.to_owned(), entry.kind.as_str().into());
    toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| invalid(e.to_string()))
}

/// The field that names a spec's kind.
const KIND: &str = "kind";

/// A validation's error, naming where the parameters come from.
fn checked<V>(
    entry: &TechniqueEntry,
    overrides: &toml::Table,
    validated: vpr_descriptors::Result<V>,
) -> Result<V> {
    validated.map_err(|e| from_entry(entry, overrides, e.into()))
}

/// How to get a technique's model file when its entry does not say.
const DEFAULT_MODEL_HOW: &str =
    "put the onnx model there (see the technique's entry in data-manifests/)";

/// How to get VPR-Bench's precomputed matrices.
const PRECOMPUTED_HOW: &str = "run `vpr data source vpr-bench` (VPR-Bench's archive into the \
    cache), or set VPR_BENCH_DIR (or --vpr-bench-dir) to VPR-Bench's files (precomputed_matches/ \
    as VPR-Bench ships them)";

/// The model file of an onnx entry with parameters `p`, resolved, and how to get it.
fn onnx_model(entry: &TechniqueEntry, p: &OnnxParams) -> Result<NeededFile> {
    let path = resolve_model_path(&p.model)
        .map_err(|e| PipelineError::from(e).in_technique(&entry.name))?;
    let how = entry
        .obtain
        .as_deref()
        .unwrap_or(DEFAULT_MODEL_HOW)
        .to_owned();
    Ok(NeededFile {
        what: "model file".into(),
        path,
        how,
    })
}

/// A `vpr-bench-precomputed` entry's matrix under `vpr_bench_dir`.
fn precomputed(p: PrecomputedParams, vpr_bench_dir: &Path) -> Built {
    let path = precomputed_path(vpr_bench_dir, &p.dataset, &p.folder);
    Built::Precomputed {
        dataset: p.dataset,
        folder: p.folder,
        path,
    }
}

/// The files a technique needs besides the images (without overrides): an onnx entry's model,
/// a VPR-Bench import's matrix. `Err` when they cannot be located (the reason, for
/// [`vpr_project::Missing::Unresolved`]).
pub fn needed_files(
    entry: &TechniqueEntry,
    vpr_bench_dir: &Path,
) -> std::result::Result<Vec<NeededFile>, String> {
    let needed = || -> Result<Vec<NeededFile>> {
        Ok(match entry_spec(entry, &toml::Table::new())? {
            TechniqueSpec::Onnx(p) => vec![onnx_model(entry, &p)?],
            TechniqueSpec::VprBenchPrecomputed(p) => vec![NeededFile {
                what: "precomputed matrix".into(),
                path: precomputed_path(vpr_bench_dir, &p.dataset, &p.folder),
                how: PRECOMPUTED_HOW.into(),
            }],
            TechniqueSpec::Sad(_)
            | TechniqueSpec::Hog(_)
            | TechniqueSpec::CoHog(_)
            | TechniqueSpec::DenseVlad(_) => Vec::new(),
        })
    };
    needed().map_err(|e| e.to_string())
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
        match entry_spec(entry, overrides)? {
            TechniqueSpec::DenseVlad(p) => {
                let spec = checked(entry, overrides, p.validate())?;
                // Overridden parameters learn state of their own (the name keys the artifacts).
                native(Box::new(learned::densevlad(
                    self,
                    &entry.name,
                    spec,
                    training,
                )?))
            }
            TechniqueSpec::Sad(p) => native(Box::new(checked(entry, overrides, p.validate())?)),
            TechniqueSpec::Hog(p) => native(Box::new(checked(entry, overrides, p.validate())?)),
            TechniqueSpec::CoHog(p) => native(Box::new(checked(entry, overrides, p.validate())?)),
            TechniqueSpec::Onnx(p) => self.build_onnx(entry, overrides, p, training),
            TechniqueSpec::VprBenchPrecomputed(p) => Ok(precomputed(p, self.vpr_bench_dir())),
        }
    }

    /// [`Pipeline::build`] of an ONNX entry: its model located and identified, its learned state
    /// learned or loaded; the network itself is loaded only when it has images to describe.
    fn build_onnx(
        &self,
        entry: &TechniqueEntry,
        overrides: &toml::Table,
        p: OnnxParams,
        training: &Training<'_>,
    ) -> Result<Built> {
        let model = onnx_model(entry, &p)?;
        if !model.path.is_file() {
            return Err(PipelineError::MissingFile {
                technique: entry.name.clone(),
                what: model.what,
                path: model.path,
                how: model.how,
            });
        }
        // The parameters are checked before the model is read.
        p.check()
            .map_err(|e| from_entry(entry, overrides, e.into()))?;
        let found = unpinned_sha256(&entry.name, &p, &model.path)?;
        let lazy = LazyOnnx::new(p, found.as_deref())
            .map_err(|e| from_entry(entry, overrides, e.into()))?;
        let lazy = if lazy.params().learns().any() {
            learned::onnx(self, &entry.name, lazy, training)?
        } else {
            lazy
        };
        Ok(Built::Onnx(Box::new(lazy)))
    }
}

/// The sha256 an unpinned model is found to have, which identifies it (with a warning that it
/// is unpinned); `None` for a model its parameters pin, identified by them alone, so that nothing
/// is read until the network runs.
fn unpinned_sha256(technique: &str, p: &OnnxParams, model: &Path) -> Result<Option<String>> {
    if p.sha256.is_some() {
        return Ok(None);
    }
    let sha = vpr_data::dataset::file_sha256(model)?;
    tracing::warn!(
        "technique `{technique}`: model {} is not pinned by a sha256 in its parameters; its sha256 {sha} identifies it",
        model.display(),
    );
    Ok(Some(sha))
}

/// Builds the technique `spec` gives outside a project, with no manifest entry and no artifact
/// store (the Python module's `Technique`): a technique that learns is fitted on `training`, or
/// without training not built (`None`). An ONNX model is found where its parameters say
/// (`${VAR}` expanded), checked before it is read, and loaded only when the network first
/// runs. `name` names the technique in errors.
pub fn build_alone<T>(
    name: &str,
    spec: TechniqueSpec,
    training: Option<&T>,
) -> std::result::Result<Option<Built>, T::Error>
where
    T: vpr_descriptors::learn::Training,
    T::Error: From<PipelineError>,
{
    let native = |t: Box<dyn Technique>| Ok(Some(Built::Native(t)));
    let pipeline = T::Error::from;
    match spec {
        TechniqueSpec::Sad(p) => native(Box::new(p.validate()?)),
        TechniqueSpec::Hog(p) => native(Box::new(p.validate()?)),
        TechniqueSpec::CoHog(p) => native(Box::new(p.validate()?)),
        TechniqueSpec::DenseVlad(p) => {
            let spec = p.validate()?;
            match training {
                Some(t) => native(Box::new(spec.fit(t)?)),
                None => Ok(None),
            }
        }
        TechniqueSpec::Onnx(p) => {
            let path = resolve_model_path(&p.model)?;
            if !path.is_file() {
                return Err(pipeline(PipelineError::MissingFile {
                    technique: name.to_owned(),
                    what: "model file".into(),
                    path,
                    how: "give the path of an ONNX model file".into(),
                }));
            }
            p.check()?;
            let found = unpinned_sha256(name, &p, &path).map_err(pipeline)?;
            let lazy = LazyOnnx::new(p, found.as_deref())?;
            match (lazy.params().learns().any(), training) {
                (false, _) => Ok(Some(Built::Onnx(Box::new(lazy)))),
                (true, Some(t)) => Ok(Some(Built::Onnx(Box::new(lazy.fit(t)?)))),
                (true, None) => Ok(None),
            }
        }
        TechniqueSpec::VprBenchPrecomputed(_) => Err(pipeline(PipelineError::Precomputed {
            technique: name.to_owned(),
        })),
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
        let mut techniques = Techniques { built };
        techniques.share_networks();
        Ok(techniques)
    }

    /// Lets the ONNX techniques that read one network share it, so that one pass describes
    /// them all ([`vpr_descriptors::onnx::share_networks`]); their descriptors are unchanged.
    pub fn share_networks(&mut self) {
        let mut onnx: Vec<&mut LazyOnnx> = self
            .built
            .values_mut()
            .filter_map(|b| match b {
                Built::Onnx(t) => Some(t.as_mut()),
                _ => None,
            })
            .collect();
        vpr_descriptors::onnx::share_networks(&mut onnx);
    }

    /// The techniques (`name` among them, by name) that share `name`'s network; empty when it
    /// shares none.
    pub fn network_partners(&self, name: &str) -> Vec<(&str, &Built)> {
        let Some(network) = self.built.get(name).and_then(Built::shared_network) else {
            return Vec::new();
        };
        self.iter()
            .filter(|(_, b)| b.shared_network().is_some_and(|n| Arc::ptr_eq(n, network)))
            .collect()
    }

    /// Adds (or replaces) the technique called `name`.
    pub(crate) fn insert(&mut self, name: &str, built: Built) {
        self.built.insert(name.to_owned(), built);
    }

    /// The technique called `name`, or an error naming it when it is not in the set.
    pub fn get(&self, name: &str) -> Result<&Built> {
        self.built.get(name).ok_or_else(|| PipelineError::NotBuilt {
            technique: name.to_owned(),
        })
    }

    /// Every technique, by name.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Built)> {
        self.built.iter().map(|(n, b)| (n.as_str(), b))
    }
}

/// Names the ONNX Runtime library the ONNX techniques load when one first runs:
/// `$ORT_DYLIB_PATH`, else where `cargo xtask setup` puts it in the toolkit's cache. Nothing is
/// loaded here, and a missing file is reported, with what to run, only by a technique that
/// needs it. `vpr` and the Python module call it once at start.
pub fn name_onnx_runtime() {
    let given = std::env::var_os("ORT_DYLIB_PATH")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from);
    let path = given.or_else(|| {
        vpr_project::upstream::cache_dir()
            .map(|cache| vpr_descriptors::onnx::runtime::in_cache(&cache))
    });
    if let Some(path) = path {
        // One process names one library; naming the same file again is fine.
        let _ = vpr_descriptors::onnx::runtime::use_library(path);
    }
}

#[cfg(test)]
mod tests {
    use vpr_project::TechniqueKind;

    use super::*;

    fn entry(kind: TechniqueKind, params: toml::Table) -> TechniqueEntry {
        TechniqueEntry {
            name: "t".into(),
            kind,
            description: String::new(),
            obtain: None,
            params,
            manifest: "techniques.toml".into(),
        }
    }

    /// Every kind a manifest may name deserialises to its own spec: the match is exhaustive,
    /// so a kind added to the manifests without a spec fails to compile here.
    #[test]
    fn every_manifest_kind_has_its_spec() {
        use TechniqueKind::*;
        for kind in [Sad, Hog, CoHog, DenseVlad, Onnx, VprBenchPrecomputed] {
            let (params, is_its_spec): (toml::Table, fn(&TechniqueSpec) -> bool) = match kind {
                Sad => (toml::Table::new(), |s| matches!(s, TechniqueSpec::Sad(_))),
                Hog => (toml::Table::new(), |s| matches!(s, TechniqueSpec::Hog(_))),
                CoHog => (toml::Table::new(), |s| matches!(s, TechniqueSpec::CoHog(_))),
                DenseVlad => (toml::Table::new(), |s| {
                    matches!(s, TechniqueSpec::DenseVlad(_))
                }),
                Onnx => (
                    toml::toml! { model = "m.onnx"
                    input = "x"
                    width = 224
                    height = 224
                    output = "y" },
                    |s| matches!(s, TechniqueSpec::Onnx(_)),
                ),
                VprBenchPrecomputed => (
                    toml::toml! { dataset = "d"
                    folder = "f" },
                    |s| matches!(s, TechniqueSpec::VprBenchPrecomputed(_)),
                ),
            };
            let spec = entry_spec(&entry(kind, params), &toml::Table::new()).unwrap();
            assert!(is_its_spec(&spec), "{kind}: {spec:?}");
        }
    }

    #[test]
    fn overrides_apply_and_cannot_change_the_kind() {
        let hog = entry(TechniqueKind::Hog, toml::Table::new());
        let spec = entry_spec(&hog, &toml::toml! { size = 256 }).unwrap();
        assert!(matches!(spec, TechniqueSpec::Hog(p) if p.size == 256));
        let e = entry_spec(&hog, &toml::toml! { kind = "sad" }).unwrap_err();
        assert_eq!(
            e.to_string(),
            "techniques.toml: entry `t` with --set: technique `t`: invalid parameters: unknown field `kind`: the kind is the entry's, not a parameter"
        );
    }
}
