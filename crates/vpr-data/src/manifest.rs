//! Manifests (TOML) in `data-manifests/`: datasets, techniques and experiments.
//!
//! `datasets.toml` holds `[[dataset]]` tables, `techniques.toml` holds `[[technique]]` tables,
//! and `experiments/NAME.toml` holds one experiment each. Manifests are read unchecked
//! ([`ExperimentParams`]) and validated once against the dataset and technique lists into an
//! [`Experiment`] that later stages trust.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::split::{DatasetRole, SplitParams, SplitSpec};
use crate::{DataError, Result};

/// One dataset's entry in `datasets.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetEntry {
    /// The name experiments refer to it by.
    pub name: String,
    /// Its folder below the data root (and below a mirror).
    pub folder: String,
    /// What it is, in a sentence.
    pub description: String,
    /// Where it comes from (repository and commit, or publication).
    pub provenance: String,
    /// Its licence.
    pub licence: String,
    /// The condition change between queries and references.
    pub condition: String,
    /// Number of query images.
    pub n_queries: usize,
    /// Number of reference images.
    pub n_refs: usize,
    /// sha256 over the sorted (relative path, file sha256) list; see
    /// [`content_checksum`](crate::dataset::content_checksum).
    pub checksum: String,
    /// A zip archive of the dataset folder to download when no mirror has it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub url: Option<String>,
}

/// One technique's entry in `techniques.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TechniqueEntry {
    /// The name experiments and the CLI refer to it by.
    pub name: String,
    /// Which implementation runs it (`hog`, `cohog`, `sad`, `onnx`, `vpr-bench-precomputed`…).
    pub kind: String,
    /// What it is, in a sentence.
    #[serde(default)]
    pub description: String,
    /// The implementation's parameters, checked by the implementation.
    #[serde(default)]
    pub params: toml::Table,
}

/// A dataset's part in an experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentDataset {
    /// The dataset's name in `datasets.toml`.
    pub name: String,
    /// Combined (train/val/test) or unseen (test only).
    pub role: DatasetRole,
}

/// Classifier settings of an experiment (the paper's final model by default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassifierParams {
    /// PCA components of the base descriptor.
    pub pca_dims: usize,
    /// Width of each hidden layer.
    pub hidden: Vec<usize>,
    /// Dropout after each hidden layer.
    pub dropout: f64,
    /// Adam's learning rate.
    pub learning_rate: f64,
    /// Mini-batch size.
    pub batch_size: usize,
    /// Upper bound on epochs.
    pub max_epochs: usize,
    /// Seed of every random choice in training.
    pub seed: u64,
    /// Whether the network has an extra output for "no candidate localises the query".
    pub none_class: bool,
    /// The difference vector's sign: `query-minus-ref` (the paper) or `ref-minus-query` (the
    /// authors' code).
    pub difference: String,
}

impl Default for ClassifierParams {
    fn default() -> Self {
        ClassifierParams {
            pca_dims: 128,
            hidden: vec![32],
            dropout: 0.126450,
            learning_rate: 4.550325e-4,
            batch_size: 8,
            max_epochs: 100,
            seed: 0,
            none_class: false,
            difference: "query-minus-ref".into(),
        }
    }
}

/// An experiment as written in `experiments/NAME.toml`, not yet checked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentParams {
    /// The experiment's name.
    pub name: String,
    /// What it reproduces or tests, in a sentence or two.
    #[serde(default)]
    pub description: String,
    /// The datasets and their roles.
    pub datasets: Vec<ExperimentDataset>,
    /// The base technique (NetVLAD's role in the paper).
    pub base: String,
    /// The techniques the classifier chooses among.
    pub candidates: Vec<String>,
    /// The technique whose descriptors feed the classifier; the base when absent. (VPR-Bench's
    /// precomputed files hold scores, not descriptors, so an experiment on them names a proxy.)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub features: Option<String>,
    /// Split fractions of combined datasets.
    #[serde(default)]
    pub split: SplitParams,
    /// Classifier settings.
    #[serde(default)]
    pub classifier: ClassifierParams,
}

/// A validated experiment: every dataset and technique it names exists.
#[derive(Debug, Clone)]
pub struct Experiment {
    /// The manifest it came from.
    pub path: PathBuf,
    /// The checked parameters.
    pub params: ExperimentParams,
    /// Its datasets' entries, in the experiment's order, with their roles.
    pub datasets: Vec<(DatasetEntry, DatasetRole)>,
    /// The base technique's entry.
    pub base: TechniqueEntry,
    /// The candidates' entries.
    pub candidates: Vec<TechniqueEntry>,
    /// The entry of the technique whose descriptors feed the classifier.
    pub features: TechniqueEntry,
    /// The checked split.
    pub split: SplitSpec,
}

/// All manifests of a `data-manifests/` folder.
#[derive(Debug, Clone)]
pub struct Manifests {
    dir: PathBuf,
    datasets: Vec<DatasetEntry>,
    techniques: Vec<TechniqueEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DatasetsFile {
    #[serde(default)]
    dataset: Vec<DatasetEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TechniquesFile {
    #[serde(default)]
    technique: Vec<TechniqueEntry>,
}

/// Reads and parses one TOML file.
fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    toml::from_str(&text).map_err(|e| DataError::Manifest {
        path: path.to_owned(),
        reason: e.message().to_owned()
            + &e.span()
                .map_or(String::new(), |s| format!(" (at byte {})", s.start)),
    })
}

/// Errors if two entries share a name.
fn check_unique<'a>(path: &Path, names: impl Iterator<Item = &'a str>) -> Result<()> {
    let mut seen = BTreeMap::new();
    for name in names {
        if seen.insert(name, ()).is_some() {
            return Err(DataError::Manifest {
                path: path.to_owned(),
                reason: format!("`{name}` is defined twice"),
            });
        }
    }
    Ok(())
}

impl Manifests {
    /// Reads `datasets.toml` and `techniques.toml` from `dir`.
    pub fn read(dir: &Path) -> Result<Self> {
        let datasets_path = dir.join("datasets.toml");
        let techniques_path = dir.join("techniques.toml");
        let datasets = read_toml::<DatasetsFile>(&datasets_path)?.dataset;
        check_unique(&datasets_path, datasets.iter().map(|d| d.name.as_str()))?;
        // Techniques may be split by family: techniques.toml, then techniques-*.toml by name.
        let mut technique_files = vec![techniques_path.clone()];
        let mut families: Vec<PathBuf> = fs::read_dir(dir)
            .map_err(|e| DataError::io(dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("techniques-") && n.ends_with(".toml"))
            })
            .collect();
        families.sort();
        technique_files.extend(families);
        let mut techniques = Vec::new();
        for path in &technique_files {
            techniques.extend(read_toml::<TechniquesFile>(path)?.technique);
            check_unique(path, techniques.iter().map(|t| t.name.as_str()))?;
        }
        for d in &datasets {
            let hex_ok =
                d.checksum.len() == 64 && d.checksum.bytes().all(|b| b.is_ascii_hexdigit());
            if !hex_ok {
                return Err(DataError::Manifest {
                    path: datasets_path.clone(),
                    reason: format!("dataset `{}`: checksum is not 64 hex digits", d.name),
                });
            }
        }
        Ok(Manifests {
            dir: dir.to_owned(),
            datasets,
            techniques,
        })
    }

    /// Every dataset entry.
    pub fn datasets(&self) -> &[DatasetEntry] {
        &self.datasets
    }

    /// Every technique entry.
    pub fn techniques(&self) -> &[TechniqueEntry] {
        &self.techniques
    }

    /// The dataset called `name`.
    pub fn dataset(&self, name: &str) -> Result<&DatasetEntry> {
        self.datasets
            .iter()
            .find(|d| d.name == name)
            .ok_or_else(|| DataError::Unknown {
                kind: "dataset",
                name: name.to_owned(),
                known: join(self.datasets.iter().map(|d| d.name.as_str())),
            })
    }

    /// The technique called `name`.
    pub fn technique(&self, name: &str) -> Result<&TechniqueEntry> {
        self.techniques
            .iter()
            .find(|t| t.name == name)
            .ok_or_else(|| DataError::Unknown {
                kind: "technique",
                name: name.to_owned(),
                known: join(self.techniques.iter().map(|t| t.name.as_str())),
            })
    }

    /// The experiment manifest's path for a name or a path.
    pub fn experiment_path(&self, name_or_path: &str) -> PathBuf {
        let as_path = Path::new(name_or_path);
        if as_path.extension().is_some_and(|e| e == "toml") {
            as_path.to_owned()
        } else {
            self.dir
                .join("experiments")
                .join(format!("{name_or_path}.toml"))
        }
    }

    /// Reads and validates an experiment by name (`experiments/NAME.toml`) or path.
    pub fn experiment(&self, name_or_path: &str) -> Result<Experiment> {
        let path = self.experiment_path(name_or_path);
        let params: ExperimentParams = read_toml(&path)?;
        self.validate(path, params)
    }

    /// Checks an experiment against the dataset and technique lists.
    pub fn validate(&self, path: PathBuf, params: ExperimentParams) -> Result<Experiment> {
        let invalid = |reason: String| DataError::Manifest {
            path: path.clone(),
            reason,
        };
        if params.datasets.is_empty() {
            return Err(invalid("no datasets".into()));
        }
        if params.candidates.is_empty() {
            return Err(invalid("no candidate techniques".into()));
        }
        if params.candidates.contains(&params.base) {
            return Err(invalid(format!(
                "the base `{}` is also a candidate",
                params.base
            )));
        }
        check_unique(&path, params.candidates.iter().map(String::as_str))?;
        check_unique(&path, params.datasets.iter().map(|d| d.name.as_str()))?;
        let datasets = params
            .datasets
            .iter()
            .map(|d| Ok((self.dataset(&d.name)?.clone(), d.role)))
            .collect::<Result<Vec<_>>>()?;
        let base = self.technique(&params.base)?.clone();
        let candidates = params
            .candidates
            .iter()
            .map(|c| Ok(self.technique(c)?.clone()))
            .collect::<Result<Vec<_>>>()?;
        let features = self
            .technique(params.features.as_deref().unwrap_or(&params.base))?
            .clone();
        let c = &params.classifier;
        if c.pca_dims == 0 || c.batch_size == 0 || c.max_epochs == 0 {
            return Err(invalid(
                "pca_dims, batch_size and max_epochs must be positive".into(),
            ));
        }
        let valid =
            (0.0..1.0).contains(&c.dropout) && c.learning_rate.is_finite() && c.learning_rate > 0.0;
        if !valid {
            return Err(invalid(
                "dropout must lie in [0, 1) and learning_rate be positive".into(),
            ));
        }
        if !["query-minus-ref", "ref-minus-query"].contains(&c.difference.as_str()) {
            return Err(invalid(format!(
                "difference `{}` is neither `query-minus-ref` nor `ref-minus-query`",
                c.difference
            )));
        }
        let split = params
            .split
            .validate()
            .map_err(|e| invalid(e.to_string()))?;
        Ok(Experiment {
            path,
            params,
            datasets,
            base,
            candidates,
            features,
            split,
        })
    }
}

fn join<'a>(names: impl Iterator<Item = &'a str>) -> String {
    names.collect::<Vec<_>>().join(", ")
}
