//! Manifests (TOML) in `data-manifests/`: datasets, techniques and experiments.
//!
//! `datasets.toml` (and `datasets-*.toml`) hold `[[dataset]]` tables, `techniques.toml` (and
//! `techniques-*.toml`) hold `[[technique]]` tables, and `experiments/NAME.toml` holds one
//! experiment each. Manifests are read unchecked ([`ExperimentParams`]) and validated once
//! against the dataset and technique lists into an [`Experiment`] that later stages trust.
//!
//! A dataset is either pinned ([`DatasetSource::Pinned`]: its content checksum is in the
//! manifest and it comes from the mirror or a URL) or supplied by the user
//! ([`DatasetSource::User`]: no mirror, no pinned checksum; `obtain` says where to get it).
//! Reading the manifests never looks at the data root or at model files: what an experiment
//! needs but lacks is listed by [`Experiment::missing`].

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::derive::Recipe;
use crate::upstream::SourceEntry;
use crate::{ProjectError, Result};
use vpr_classifier::ClassifierParams;
use vpr_data::split::{DatasetRole, SplitParams, SplitSpec};

/// Where a dataset's content comes from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetSource {
    /// The manifest pins the content by `checksum`; `vpr data fetch` copies it from the mirror
    /// or downloads `url`, and it is used only when the checksum matches.
    #[default]
    Pinned,
    /// The user obtains the dataset and puts it under the data root (`obtain` says where to get
    /// it); there is no mirror and, unless `checksum` is given, no content checksum to verify.
    User,
}

/// One dataset's entry in `datasets.toml` (or a `datasets-*.toml`).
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
    /// Whether its queries and references are each a route in the order they were taken, so
    /// that sequence matching applies (an experiment's `sequence` runs on these only).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub sequential: bool,
    /// Number of query images (required when pinned; checked when given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_queries: Option<usize>,
    /// Number of reference images (required when pinned; checked when given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_refs: Option<usize>,
    /// Where the content comes from (pinned by default).
    #[serde(default, skip_serializing_if = "is_pinned")]
    pub source: DatasetSource,
    /// sha256 over the dataset's decoded content (images and ground truth); see
    /// [`content_checksum`](vpr_data::dataset::content_checksum). Required when pinned; a
    /// user-supplied dataset may have none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checksum: Option<String>,
    /// How to get a user-supplied dataset (required with `source = "user"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obtain: Option<String>,
    /// A zip archive of the dataset folder to download when no mirror has it (pinned only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub url: Option<String>,
    /// How to derive the dataset from public sources (`[[source]]` tables) when neither the
    /// data root nor the mirror has it (pinned only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recipe: Option<Recipe>,
    /// Whether the image numbering may skip and the ground truth name references past the
    /// last one (see [`Gaps`](vpr_data::Gaps)); say why beside it.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub allow_gaps: bool,
}

impl DatasetEntry {
    /// How gaps in this dataset are treated.
    pub fn gaps(&self) -> vpr_data::Gaps {
        if self.allow_gaps {
            vpr_data::Gaps::Allow
        } else {
            vpr_data::Gaps::Refuse
        }
    }
}

fn is_pinned(source: &DatasetSource) -> bool {
    *source == DatasetSource::Pinned
}

impl DatasetEntry {
    /// Whether the user supplies it (no mirror, maybe no checksum).
    pub fn is_user_supplied(&self) -> bool {
        self.source == DatasetSource::User
    }

    /// What to do when the dataset is not under the data root, as a clause for messages.
    pub fn how_to_get(&self) -> String {
        match (&self.source, &self.obtain) {
            (DatasetSource::User, Some(obtain)) => obtain.clone(),
            _ => format!("run `vpr data fetch {}`", self.name),
        }
    }

    /// Checks the entry's own consistency; `Err` holds the reason.
    fn check(&self) -> std::result::Result<(), String> {
        let name = &self.name;
        if let Some(c) = &self.checksum
            && !(c.len() == 64 && c.bytes().all(|b| b.is_ascii_hexdigit()))
        {
            return Err(format!("dataset `{name}`: checksum is not 64 hex digits"));
        }
        if let Some(recipe) = &self.recipe {
            recipe
                .check()
                .map_err(|r| format!("dataset `{name}`: {r}"))?;
        }
        match self.source {
            DatasetSource::Pinned => {
                if self.checksum.is_none() {
                    return Err(format!(
                        "dataset `{name}`: no checksum (a dataset without one must say `source = \"user\"` and how to `obtain` it)"
                    ));
                }
                if self.n_queries.is_none() || self.n_refs.is_none() {
                    return Err(format!(
                        "dataset `{name}`: a pinned dataset needs n_queries and n_refs"
                    ));
                }
            }
            DatasetSource::User => {
                if self.obtain.as_deref().is_none_or(|o| o.trim().is_empty()) {
                    return Err(format!(
                        "dataset `{name}`: a user-supplied dataset needs `obtain` (where to get it)"
                    ));
                }
                if self.url.is_some() || self.recipe.is_some() {
                    return Err(format!(
                        "dataset `{name}`: a user-supplied dataset has no url or recipe (pin it with a checksum instead)"
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Which implementation runs a technique.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum TechniqueKind {
    /// Sum of absolute differences of patch-normalised thumbnails.
    #[serde(rename = "sad")]
    Sad,
    /// OpenCV's HOG descriptor.
    #[serde(rename = "hog")]
    Hog,
    /// CoHOG: HOG over entropy-selected regions.
    #[serde(rename = "cohog")]
    CoHog,
    /// DenseVLAD: dense RootSIFT with a learned vocabulary.
    #[serde(rename = "densevlad")]
    DenseVlad,
    /// A network run with ONNX Runtime.
    #[serde(rename = "onnx")]
    Onnx,
    /// A similarity matrix VPR-Bench stored.
    #[serde(rename = "vpr-bench-precomputed")]
    VprBenchPrecomputed,
}

impl TechniqueKind {
    /// The kind as manifests write it.
    pub fn as_str(self) -> &'static str {
        match self {
            TechniqueKind::Sad => "sad",
            TechniqueKind::Hog => "hog",
            TechniqueKind::CoHog => "cohog",
            TechniqueKind::DenseVlad => "densevlad",
            TechniqueKind::Onnx => "onnx",
            TechniqueKind::VprBenchPrecomputed => "vpr-bench-precomputed",
        }
    }
}

impl std::fmt::Display for TechniqueKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One technique's entry in `techniques.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TechniqueEntry {
    /// The name experiments and the CLI refer to it by.
    pub name: String,
    /// Which implementation runs it.
    pub kind: TechniqueKind,
    /// What it is, in a sentence.
    #[serde(default)]
    pub description: String,
    /// How to get the files it needs (a model) when they are absent; shown when they are.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obtain: Option<String>,
    /// The implementation's parameters, checked by the implementation.
    #[serde(default)]
    pub params: toml::Table,
    /// The manifest file the entry was read from, for messages about its parameters.
    #[serde(skip)]
    pub manifest: PathBuf,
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

/// Whose protocol an experiment follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Protocol {
    /// The toolkit's: splits by the experiment's fractions.
    #[default]
    Toolkit,
    /// The paper's exactly: Table I's split counts (`vpr_data::Splits::table_one`).
    Paper,
}

impl Protocol {
    /// Whether this is the toolkit's protocol (the default, left out when written).
    pub fn is_toolkit(&self) -> bool {
        *self == Protocol::Toolkit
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
    /// Whose protocol the experiment follows: the toolkit's, or the paper's exactly.
    #[serde(default, skip_serializing_if = "Protocol::is_toolkit")]
    pub protocol: Protocol,
    /// Split fractions of combined datasets (the toolkit's protocol only: the paper's uses
    /// Table I's counts).
    #[serde(default)]
    pub split: SplitParams,
    /// Classifier settings.
    #[serde(default)]
    pub classifier: ClassifierParams,
    /// Sequence matching on top of the base, the best average pair, ours and MPF of all, on
    /// the experiment's sequential datasets (`sequence = { method = "seqslam", frames = 11 }`);
    /// none when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<vpr_sequence::SequenceParams>,
    /// How Table II's strategies fuse the base with other techniques: `"mpf"` over every
    /// reference (the default), or `"shortlist:K"` over the base's K best references (see
    /// `vpr_fusion::shortlist`). Labels and the classifier do not depend on it: they are MPF's.
    #[serde(default, skip_serializing_if = "vpr_fusion::shortlist::Fusion::is_mpf")]
    pub fusion: vpr_fusion::shortlist::Fusion,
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

/// A file a technique needs: what it is, where it must be, and how to get it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NeededFile {
    /// What the file is (`model file`, `precomputed matrix`).
    pub what: String,
    /// Where it must be.
    pub path: PathBuf,
    /// How to get it, as a clause (`export … and put it there`).
    pub how: String,
}

/// Something an experiment needs that is not in place; its `Display` is one line naming it,
/// where it goes and how to get it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Missing {
    /// A dataset folder, or a part of it, is absent from the data root.
    Dataset {
        /// The dataset's name.
        name: String,
        /// The folder (or its part) that is absent.
        path: PathBuf,
        /// How to get it.
        how: String,
    },
    /// A file a technique needs is absent.
    File {
        /// The technique's name.
        technique: String,
        /// The file.
        file: NeededFile,
    },
    /// Where a technique's files are cannot be worked out (an unset variable, bad parameters).
    Unresolved {
        /// The technique's name.
        technique: String,
        /// Why.
        reason: String,
    },
}

impl std::fmt::Display for Missing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Missing::Dataset { name, path, how } => {
                write!(f, "dataset `{name}`: {} is missing: {how}", path.display())
            }
            Missing::File { technique, file } => write!(
                f,
                "technique `{technique}`: {} {} is missing: {}",
                file.what,
                file.path.display(),
                file.how
            ),
            Missing::Unresolved { technique, reason } => {
                write!(f, "technique `{technique}`: {reason}")
            }
        }
    }
}

impl Experiment {
    /// Every technique the experiment runs, each once: the base, the feature technique, then
    /// the candidates.
    pub fn techniques(&self) -> Vec<&TechniqueEntry> {
        let mut out: Vec<&TechniqueEntry> = Vec::new();
        let all = [&self.base, &self.features]
            .into_iter()
            .chain(self.candidates.iter());
        for t in all {
            if !out.iter().any(|o| o.name == t.name) {
                out.push(t);
            }
        }
        out
    }

    /// The datasets (or their query/, ref/ or ground truth) absent from `data_root`, in the
    /// experiment's order. Only presence is checked; `vpr data check` verifies content.
    pub fn missing_datasets(&self, data_root: &Path) -> Vec<Missing> {
        let mut out = Vec::new();
        for (entry, _) in &self.datasets {
            let dir = data_root.join(&entry.folder);
            let missing = |path: PathBuf, how: String| Missing::Dataset {
                name: entry.name.clone(),
                path,
                how,
            };
            if !dir.is_dir() {
                out.push(missing(dir, entry.how_to_get()));
                continue;
            }
            let layout =
                "a dataset folder holds query/, ref/ and ground_truth_new.npy (VPR-Bench's layout)";
            for sub in ["query", "ref"] {
                if !dir.join(sub).is_dir() {
                    out.push(missing(dir.join(sub), layout.into()));
                }
            }
            let gt = vpr_data::dataset::GROUND_TRUTH_FILES;
            if !gt.iter().any(|g| dir.join(g).is_file()) {
                out.push(missing(
                    dir.join(gt[0]),
                    format!("{layout}, or ground_truth.csv"),
                ));
            }
        }
        out
    }

    /// Everything the experiment needs but lacks: absent datasets under `data_root`, then, per
    /// technique, the files `needs` names that do not exist. `needs` says which files a
    /// technique needs (`Err`: they cannot be located); the caller knows the implementations.
    pub fn missing(
        &self,
        data_root: &Path,
        needs: impl Fn(&TechniqueEntry) -> std::result::Result<Vec<NeededFile>, String>,
    ) -> Vec<Missing> {
        let mut out = self.missing_datasets(data_root);
        for t in self.techniques() {
            match needs(t) {
                Ok(files) => {
                    out.extend(files.into_iter().filter(|f| !f.path.is_file()).map(|file| {
                        Missing::File {
                            technique: t.name.clone(),
                            file,
                        }
                    }))
                }
                Err(reason) => out.push(Missing::Unresolved {
                    technique: t.name.clone(),
                    reason,
                }),
            }
        }
        out
    }
}

/// All manifests of a `data-manifests/` folder.
#[derive(Debug, Clone)]
pub struct Manifests {
    dir: PathBuf,
    sources: Vec<SourceEntry>,
    datasets: Vec<DatasetEntry>,
    techniques: Vec<TechniqueEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DatasetsFile {
    #[serde(default)]
    source: Vec<SourceEntry>,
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
    let text = fs::read_to_string(path).map_err(|e| ProjectError::io(path, e))?;
    parse_toml(path, &text)
}

/// Parses TOML text; `path` names the file in errors.
fn parse_toml<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T> {
    toml::from_str(text).map_err(|e| ProjectError::Manifest {
        path: path.to_owned(),
        reason: e.message().to_owned()
            + &e.span()
                .map_or(String::new(), |s| format!(" (at byte {})", s.start)),
    })
}

/// Parses a `datasets.toml`-style file's text (`[[dataset]]` tables), checking each entry;
/// `path` names the file in errors.
pub fn parse_datasets(path: &Path, text: &str) -> Result<Vec<DatasetEntry>> {
    Ok(parse_datasets_file(path, text)?.1)
}

/// Parses a `datasets.toml`-style file's text into its `[[source]]` and `[[dataset]]` tables,
/// checking each entry; `path` names the file in errors.
pub fn parse_datasets_file(
    path: &Path,
    text: &str,
) -> Result<(Vec<SourceEntry>, Vec<DatasetEntry>)> {
    let file = parse_toml::<DatasetsFile>(path, text)?;
    let invalid = |reason| ProjectError::Manifest {
        path: path.to_owned(),
        reason,
    };
    for s in &file.source {
        s.check().map_err(invalid)?;
    }
    for d in &file.dataset {
        d.check().map_err(invalid)?;
    }
    check_unique(path, file.source.iter().map(|s| s.name.as_str()))?;
    check_unique(path, file.dataset.iter().map(|d| d.name.as_str()))?;
    Ok((file.source, file.dataset))
}

/// Parses a `techniques.toml`-style file's text (`[[technique]]` tables); `path` names the
/// file in errors.
pub fn parse_techniques(path: &Path, text: &str) -> Result<Vec<TechniqueEntry>> {
    let mut file = parse_toml::<TechniquesFile>(path, text)?.technique;
    check_unique(path, file.iter().map(|t| t.name.as_str()))?;
    for entry in &mut file {
        entry.manifest = path.to_owned();
    }
    Ok(file)
}

impl ExperimentParams {
    /// Parses an experiment manifest's text, unchecked (see [`Manifests::validate`]); `path`
    /// names the file in errors.
    pub fn from_toml(path: &Path, text: &str) -> Result<Self> {
        parse_toml(path, text)
    }
}

/// Errors if a recipe of a file read so far names a source no file has defined (sources come
/// before the datasets that use them, in the same file or an earlier one).
fn check_recipes(path: &Path, sources: &[SourceEntry], datasets: &[DatasetEntry]) -> Result<()> {
    for d in datasets {
        for name in d.recipe.iter().flat_map(Recipe::sources) {
            if !sources.iter().any(|s| s.name == name) {
                return Err(ProjectError::Manifest {
                    path: path.to_owned(),
                    reason: format!("dataset `{}`: recipe names unknown source `{name}`", d.name),
                });
            }
        }
    }
    Ok(())
}

/// Errors if two entries share a name.
fn check_unique<'a>(path: &Path, names: impl Iterator<Item = &'a str>) -> Result<()> {
    let mut seen = BTreeMap::new();
    for name in names {
        if seen.insert(name, ()).is_some() {
            return Err(ProjectError::Manifest {
                path: path.to_owned(),
                reason: format!("`{name}` is defined twice"),
            });
        }
    }
    Ok(())
}

impl Manifests {
    /// Reads `datasets.toml`, `datasets-*.toml`, `techniques.toml` and `techniques-*.toml` from
    /// `dir` (the families in name order).
    pub fn read(dir: &Path) -> Result<Self> {
        let (mut sources, mut datasets) = (Vec::new(), Vec::new());
        for path in &family_files(dir, "datasets")? {
            let text = fs::read_to_string(path).map_err(|e| ProjectError::io(path, e))?;
            let (s, d) = parse_datasets_file(path, &text)?;
            sources.extend(s);
            datasets.extend(d);
            check_unique(path, sources.iter().map(|s| s.name.as_str()))?;
            check_unique(path, datasets.iter().map(|d| d.name.as_str()))?;
            check_recipes(path, &sources, &datasets)?;
        }
        let mut techniques = Vec::new();
        for path in &family_files(dir, "techniques")? {
            let text = fs::read_to_string(path).map_err(|e| ProjectError::io(path, e))?;
            techniques.extend(parse_techniques(path, &text)?);
            check_unique(path, techniques.iter().map(|t| t.name.as_str()))?;
        }
        Ok(Manifests {
            dir: dir.to_owned(),
            sources,
            datasets,
            techniques,
        })
    }

    /// Manifests from entries already parsed (see [`parse_datasets`], [`parse_techniques`]),
    /// as if read from `dir`; names must be unique.
    pub fn from_entries(
        dir: &Path,
        datasets: Vec<DatasetEntry>,
        techniques: Vec<TechniqueEntry>,
    ) -> Result<Self> {
        check_unique(dir, datasets.iter().map(|d| d.name.as_str()))?;
        check_unique(dir, techniques.iter().map(|t| t.name.as_str()))?;
        Ok(Manifests {
            dir: dir.to_owned(),
            sources: Vec::new(),
            datasets,
            techniques,
        })
    }

    /// Every public source (`[[source]]` tables).
    pub fn sources(&self) -> &[SourceEntry] {
        &self.sources
    }

    /// The source called `name`.
    pub fn source(&self, name: &str) -> Result<&SourceEntry> {
        self.sources
            .iter()
            .find(|s| s.name == name)
            .ok_or_else(|| ProjectError::Unknown {
                kind: "source",
                name: name.to_owned(),
                known: join(self.sources.iter().map(|s| s.name.as_str())),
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
            .ok_or_else(|| ProjectError::Unknown {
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
            .ok_or_else(|| ProjectError::Unknown {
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
        let invalid = |reason: String| ProjectError::Manifest {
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
        // An unknown dataset or technique is an error in this experiment file: name it.
        let in_file = |e: ProjectError| match e {
            ProjectError::Unknown { .. } => invalid(e.to_string()),
            other => other,
        };
        let datasets = params
            .datasets
            .iter()
            .map(|d| Ok((self.dataset(&d.name).map_err(in_file)?.clone(), d.role)))
            .collect::<Result<Vec<_>>>()?;
        let base = self.technique(&params.base).map_err(in_file)?.clone();
        let candidates = params
            .candidates
            .iter()
            .map(|c| Ok(self.technique(c).map_err(in_file)?.clone()))
            .collect::<Result<Vec<_>>>()?;
        let features = self
            .technique(params.features.as_deref().unwrap_or(&params.base))
            .map_err(in_file)?
            .clone();
        // The classifier's settings are checked against the ranges training can take.
        params
            .classifier
            .validate()
            .map_err(|e| invalid(e.to_string()))?;
        // The sequence method's parameters are checked here, so that a run fails before it
        // computes anything.
        if let Some(sequence) = &params.sequence {
            sequence.validate().map_err(|e| invalid(e.to_string()))?;
        }
        let split = match params.protocol {
            Protocol::Toolkit => params
                .split
                .validate()
                .map_err(|e| invalid(e.to_string()))?,
            Protocol::Paper if params.split != SplitParams::default() => {
                return Err(invalid(
                    "protocol `paper` splits by Table I's counts: remove the experiment's `split`"
                        .into(),
                ));
            }
            Protocol::Paper => SplitSpec::table_one(),
        };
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

/// `STEM.toml`, then `STEM-*.toml` in name order.
fn family_files(dir: &Path, stem: &str) -> Result<Vec<PathBuf>> {
    let mut families: Vec<PathBuf> = fs::read_dir(dir)
        .map_err(|e| ProjectError::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(&format!("{stem}-")) && n.ends_with(".toml"))
        })
        .collect();
    families.sort();
    let mut files = vec![dir.join(format!("{stem}.toml"))];
    files.extend(families);
    Ok(files)
}

fn join<'a>(names: impl Iterator<Item = &'a str>) -> String {
    names.collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo() -> Manifests {
        Manifests::read(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data-manifests"))
            .unwrap()
    }

    /// A manifests folder holding `datasets` as datasets.toml and no technique.
    fn read_datasets(datasets: &str) -> Result<Manifests> {
        let tmp = tempfile::tempdir().unwrap();
        fs::write(tmp.path().join("datasets.toml"), datasets).unwrap();
        fs::write(tmp.path().join("techniques.toml"), "").unwrap();
        Manifests::read(tmp.path())
    }

    const USER: &str = "[[dataset]]\nname = 'u'\nfolder = 'U'\ndescription = ''\nprovenance = ''\nlicence = ''\ncondition = ''\n";

    #[test]
    fn checksum_is_optional_only_for_user_supplied_datasets() {
        let m = read_datasets(&format!("{USER}source = 'user'\nobtain = 'ask Ann'\n")).unwrap();
        let d = m.dataset("u").unwrap();
        assert_eq!(
            (d.source, d.checksum.as_deref(), d.n_queries),
            (DatasetSource::User, None, None)
        );
        assert_eq!(d.how_to_get(), "ask Ann");

        let msg = read_datasets(USER).unwrap_err().to_string();
        assert!(
            msg.ends_with("dataset `u`: no checksum (a dataset without one must say `source = \"user\"` and how to `obtain` it)"),
            "{msg}"
        );
        let msg = read_datasets(&format!("{USER}source = 'user'\n"))
            .unwrap_err()
            .to_string();
        assert!(
            msg.ends_with("dataset `u`: a user-supplied dataset needs `obtain` (where to get it)"),
            "{msg}"
        );
        let pinned = format!("{USER}checksum = '{}'\n", "a".repeat(64));
        let msg = read_datasets(&pinned).unwrap_err().to_string();
        assert!(
            msg.ends_with("dataset `u`: a pinned dataset needs n_queries and n_refs"),
            "{msg}"
        );
        let m = read_datasets(&format!("{pinned}n_queries = 2\nn_refs = 3\n")).unwrap();
        let d = m.dataset("u").unwrap();
        assert_eq!((d.n_queries, d.n_refs), (Some(2), Some(3)));
        assert_eq!(d.how_to_get(), "run `vpr data fetch u`");
        // A user-supplied dataset may still be pinned; a bad checksum is an error either way.
        let msg = read_datasets(&format!(
            "{USER}source = 'user'\nobtain = 'x'\nchecksum = 'zz'\n"
        ))
        .unwrap_err()
        .to_string();
        assert!(
            msg.ends_with("dataset `u`: checksum is not 64 hex digits"),
            "{msg}"
        );
    }

    #[test]
    fn an_experiments_sequence_method_is_checked_with_it() {
        let m = repo();
        let default = m.experiment("default").unwrap();
        assert_eq!(
            default.params.sequence.as_ref().map(|s| s.method()),
            Some("seqslam")
        );
        let sequential: Vec<&str> = default
            .datasets
            .iter()
            .filter(|(d, _)| d.sequential)
            .map(|(d, _)| d.name.as_str())
            .collect();
        assert_eq!(
            sequential,
            ["corridor", "gardens-point-thumbs", "nordland-trimmed"]
        );
        let mut params = default.params.clone();
        params.sequence = Some(vpr_sequence::SequenceParams::Seqslam(
            vpr_sequence::seqslam::SeqSlamParams {
                frames: 4,
                ..Default::default()
            },
        ));
        let msg = m
            .validate(PathBuf::from("x.toml"), params)
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("x.toml") && msg.contains("`frames` is 4, not an odd number"),
            "{msg}"
        );
    }

    #[test]
    fn paper_datasets_parse_with_vpr_bench_counts() {
        let m = repo();
        let user: Vec<(&str, &str, Option<usize>, Option<usize>)> = m
            .datasets()
            .iter()
            .filter(|d| d.is_user_supplied())
            .map(|d| (d.name.as_str(), d.folder.as_str(), d.n_queries, d.n_refs))
            .collect();
        assert_eq!(
            user,
            [
                (
                    "gardens-point-walking",
                    "GardensPointWalking",
                    Some(200),
                    Some(200)
                ),
                ("nordland", "Nordland", Some(2760), Some(27592)),
                ("pittsburgh", "Pittsburgh", Some(1000), Some(23000)),
                ("sfu-mountain", "sfu-mountain", None, None),
                ("robotcar-night", "robotcar-night", None, None),
                ("inria-holidays", "inria_holidays", Some(300), None),
            ]
        );
        assert!(
            m.datasets()
                .iter()
                .filter(|d| d.is_user_supplied())
                .all(|d| {
                    d.checksum.is_none()
                        && d.url.is_none()
                        && d.obtain.as_ref().is_some_and(|o| o.contains("put"))
                })
        );
        // The pinned datasets keep their checksums.
        assert_eq!(
            m.dataset("corridor").unwrap().checksum.as_deref(),
            Some("b0fe2fb160a93552ef1808782222e454eccdf66cbb2664f3955cfb4e5d8036fd")
        );
    }

    #[test]
    fn every_pinned_dataset_has_a_recipe_from_the_three_sources() {
        let m = repo();
        let sources: Vec<&str> = m.sources().iter().map(|s| s.name.as_str()).collect();
        assert_eq!(sources, ["vpr-bench", "cohog-results", "seqslam"]);
        assert_eq!(
            m.source("seqslam").unwrap().archive_name(),
            "seqslam-38311ace3bec3f4acec10c684fd81e28d02143fd.tar.gz"
        );
        let pinned: Vec<(&str, Vec<&str>)> = m
            .datasets()
            .iter()
            .filter(|d| !d.is_user_supplied())
            .map(|d| (d.name.as_str(), d.recipe.as_ref().unwrap().sources()))
            .collect();
        assert_eq!(
            pinned,
            [
                ("corridor", vec!["vpr-bench"]),
                ("gardens-point-thumbs", vec!["cohog-results", "vpr-bench"]),
                ("sped-thumbs", vec!["cohog-results", "vpr-bench"]),
                ("essex3in1-thumbs", vec!["cohog-results", "vpr-bench"]),
                ("nordland-trimmed", vec!["seqslam"]),
                ("nordland-trimmed-all", vec!["seqslam"]),
            ]
        );
        let all = m.dataset("nordland-trimmed-all").unwrap();
        assert_eq!(
            all.recipe,
            Some(Recipe::PairedFrames {
                queries: crate::derive::SourcePath {
                    source: "seqslam".into(),
                    path: "datasets/nordland_trimmed/winter".into()
                },
                refs: crate::derive::SourcePath {
                    source: "seqslam".into(),
                    path: "datasets/nordland_trimmed/summer".into()
                },
                every: 1,
                tolerance: 3,
            })
        );
    }

    #[test]
    fn recipes_and_sources_are_checked() {
        let path = Path::new("datasets.toml");
        let source = r#"
[[source]]
name = "s"
repository = "o/r"
commit = "38311ace3bec3f4acec10c684fd81e28d02143fd"
url = "https://example.invalid/r.tar.gz"
licence = "MIT"
paths = ["a/**"]
"#;
        let dataset = |recipe: &str| {
            format!(
                "{source}\n[[dataset]]\nname = \"d\"\nfolder = \"d\"\ndescription = \"\"\nprovenance = \"\"\nlicence = \"\"\ncondition = \"\"\nn_queries = 1\nn_refs = 1\nchecksum = \"{}\"\n[dataset.recipe]\n{recipe}\n",
                "0".repeat(64)
            )
        };
        let ok = dataset("kind = \"copy\"\nfrom = { source = \"s\", path = \"a\" }");
        let (sources, datasets) = parse_datasets_file(path, &ok).unwrap();
        assert_eq!(
            sources[0].prefix(),
            "r-38311ace3bec3f4acec10c684fd81e28d02143fd"
        );
        assert!(check_recipes(path, &sources, &datasets).is_ok());
        assert!(
            check_recipes(path, &[], &datasets)
                .unwrap_err()
                .to_string()
                .contains("recipe names unknown source `s`")
        );
        let err = |text: &str| parse_datasets_file(path, text).unwrap_err().to_string();
        assert!(err(&dataset("kind = \"bake\"")).contains("unknown variant `bake`"));
        let zero = "kind = \"paired-frames\"\nqueries = { source = \"s\", path = \"q\" }\nrefs = { source = \"s\", path = \"r\" }\nevery = 0\ntolerance = 1";
        assert!(err(&dataset(zero)).contains("`every` must be at least 1"));
        let bad_commit = ok.replace("38311ace", "zz");
        assert!(err(&bad_commit).contains("commit is not 40 hex digits"));
    }

    #[test]
    fn paper_experiment_resolves_to_its_techniques() {
        let m = repo();
        let e = m.experiment("paper").unwrap();
        assert_eq!(e.params.protocol, Protocol::Paper);
        assert_eq!(e.split, SplitSpec::table_one());
        assert!(
            m.experiment("default")
                .unwrap()
                .params
                .protocol
                .is_toolkit()
        );
        let names: Vec<&str> = e.techniques().iter().map(|t| t.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "netvlad",
                "regionvlad-conv3",
                "cohog",
                "hog",
                "alexnet-conv3",
                "amosnet-conv5",
                "hybridnet-conv5",
                "calc",
                "ap-gem-r101",
                "densevlad"
            ]
        );
        assert_eq!(e.features.name, "netvlad");
        let kinds: Vec<TechniqueKind> = e.techniques().iter().map(|t| t.kind).collect();
        assert_eq!(
            kinds.iter().filter(|k| **k == TechniqueKind::Onnx).count(),
            7
        );
        for t in e
            .techniques()
            .iter()
            .filter(|t| t.kind == TechniqueKind::Onnx)
        {
            assert!(!t.params.contains_key("sha256"), "{}", t.name);
            let model = t.params["model"].as_str().unwrap();
            assert!(
                model.starts_with("${VPR_PAPER_MODELS:-models/paper}/"),
                "{model}"
            );
            assert!(t.obtain.as_ref().unwrap().contains("VPR_PAPER_MODELS"));
        }
        let roles: Vec<(&str, DatasetRole)> = e
            .datasets
            .iter()
            .map(|(d, r)| (d.name.as_str(), *r))
            .collect();
        use DatasetRole::{Combined, Unseen};
        assert_eq!(
            roles,
            [
                ("gardens-point-walking", Combined),
                ("nordland", Combined),
                ("pittsburgh", Combined),
                ("sfu-mountain", Combined),
                ("robotcar-night", Unseen),
                ("inria-holidays", Unseen),
            ]
        );
        assert_eq!(e.params.classifier, ClassifierParams::default());

        // Nothing under an empty data root; one file per onnx technique, none exists.
        let tmp = tempfile::tempdir().unwrap();
        let missing = e.missing(tmp.path(), |t| {
            Ok(if t.kind == TechniqueKind::Onnx {
                vec![NeededFile {
                    what: "model file".into(),
                    path: tmp.path().join(format!("{}.onnx", t.name)),
                    how: "make it".into(),
                }]
            } else {
                Vec::new()
            })
        });
        assert_eq!(missing.len(), 6 + 7);
        assert_eq!(
            missing[1].to_string(),
            format!(
                "dataset `nordland`: {} is missing: {}",
                tmp.path().join("Nordland").display(),
                m.dataset("nordland").unwrap().obtain.as_deref().unwrap()
            )
        );
        assert_eq!(
            missing[6].to_string(),
            format!(
                "technique `netvlad`: model file {} is missing: make it",
                tmp.path().join("netvlad.onnx").display()
            )
        );
        // A present folder without its ground truth names the file that is absent.
        fs::create_dir_all(tmp.path().join("Nordland/query")).unwrap();
        fs::create_dir_all(tmp.path().join("Nordland/ref")).unwrap();
        let missing = e.missing_datasets(tmp.path());
        assert_eq!(missing.len(), 6);
        assert!(
            matches!(&missing[1], Missing::Dataset { path, .. } if path.ends_with("Nordland/ground_truth_new.npy"))
        );
    }
}
