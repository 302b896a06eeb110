//! The reference database of the online path: every technique's reference descriptors for one
//! dataset and the trained classifier, in a folder with an `index.json` that records what they
//! were built from and the sha256 of every file.
//!
//! Files are written atomically and `index.json` last, so a database whose index names files
//! that are missing or whose bytes differ is rejected rather than half-used.

use std::path::{Path, PathBuf};

use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};
use vpr_classifier::Classifier;
use vpr_data::atomic::write_atomic;
use vpr_data::npy::{read_matrix_f32, to_npy_bytes};
use vpr_data::sha256_hex;

use crate::{LocalizeError, Result};

/// The version of the folder's layout; bumped whenever it changes.
pub const FORMAT: u32 = 1;

/// The index file's name inside a database folder.
pub const INDEX: &str = "index.json";

/// The model file's name inside a database folder.
pub const MODEL: &str = "model.safetensors";

/// One technique's reference descriptors in the database.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TechniqueRecord {
    /// The technique's manifest name.
    pub name: String,
    /// What determines its descriptors; a technique given at query time must match it.
    pub fingerprint: serde_json::Value,
    /// Descriptor length.
    pub dim: usize,
    /// The `.npy` file of its references, relative to the database folder.
    pub file: String,
    /// That file's sha256.
    pub sha256: String,
}

/// What `index.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Index {
    /// [`FORMAT`] when written.
    pub format: u32,
    /// The experiment whose model and techniques these are.
    pub experiment: String,
    /// The reference dataset.
    pub dataset: String,
    /// Its content checksum.
    pub dataset_checksum: String,
    /// References in the database.
    pub n_refs: usize,
    /// The base technique.
    pub base: String,
    /// The technique whose descriptors feed the classifier (often the base).
    pub features: String,
    /// The candidates, in the classifier's column order.
    pub candidates: Vec<String>,
    /// The candidate of the best static pair (the highest Recall@1 over the experiment's
    /// combined training queries), for comparisons.
    pub static_pair: String,
    /// Every technique's references: the base, the features technique and the candidates,
    /// each once.
    pub techniques: Vec<TechniqueRecord>,
    /// The model file's sha256.
    pub model_sha256: String,
}

/// What a database is built from: the names and provenance; the references and model come as
/// arguments of [`Database::write`].
#[derive(Debug, Clone)]
pub struct Provenance {
    /// The experiment.
    pub experiment: String,
    /// The reference dataset.
    pub dataset: String,
    /// Its content checksum.
    pub dataset_checksum: String,
    /// The base technique.
    pub base: String,
    /// The features technique.
    pub features: String,
    /// The candidates in column order.
    pub candidates: Vec<String>,
    /// The candidate of the best static pair.
    pub static_pair: String,
}

/// One technique's references to write.
#[derive(Debug, Clone)]
pub struct References<'a> {
    /// The technique's name.
    pub name: &'a str,
    /// Its fingerprint.
    pub fingerprint: serde_json::Value,
    /// References × dim.
    pub descriptors: ArrayView2<'a, f32>,
}

/// A loaded database.
#[derive(Debug, Clone)]
pub struct Database {
    /// Where it was loaded from.
    pub dir: PathBuf,
    /// Its index.
    pub index: Index,
    /// The references of each technique of `index.techniques`, in that order.
    refs: Vec<Array2<f32>>,
    /// The classifier.
    pub classifier: Classifier,
}

/// The references file of a technique.
fn file_name(name: &str) -> String {
    format!("refs-{}.npy", vpr_data::atomic::sanitize(name))
}

/// The first entry of the folder `dir` that a database does not write (its index, model,
/// reference files and their temp files), if any: the folder is then not the database's to
/// replace files in. A missing or unreadable folder has none.
fn foreign_entry(dir: &Path) -> Option<String> {
    let entries = std::fs::read_dir(dir).ok()?;
    entries.flatten().find_map(|entry| {
        let name = entry.file_name().to_string_lossy().into_owned();
        let ours = name == INDEX
            || name == MODEL
            || (name.starts_with("refs-") && name.ends_with(".npy"))
            || vpr_data::atomic::is_temp_name(&name);
        (!ours).then_some(name)
    })
}

impl Database {
    /// Writes a database into `dir`: every technique's references, the model bytes, then the
    /// index. The base, the features technique and every candidate must be among `refs`, all
    /// with the same number of references.
    pub fn write(
        dir: &Path,
        provenance: Provenance,
        refs: &[References<'_>],
        model: &[u8],
    ) -> Result<Index> {
        let bad = |reason: String| LocalizeError::Database {
            path: dir.to_owned(),
            reason,
        };
        if !provenance.candidates.contains(&provenance.static_pair) {
            return Err(bad(format!(
                "the static pair `{}` is not a candidate",
                provenance.static_pair
            )));
        }
        let mut needed = vec![&provenance.base, &provenance.features];
        needed.extend(&provenance.candidates);
        for name in needed {
            if !refs.iter().any(|r| r.name == name) {
                return Err(bad(format!("no references of technique `{name}`")));
            }
        }
        let n_refs = refs.first().map_or(0, |r| r.descriptors.nrows());
        if let Some(r) = refs.iter().find(|r| r.descriptors.nrows() != n_refs) {
            return Err(bad(format!(
                "technique `{}` has {} references, `{}` has {n_refs}",
                r.name,
                r.descriptors.nrows(),
                refs[0].name
            )));
        }
        let files: Vec<(String, Vec<u8>)> = refs
            .iter()
            .map(|r| (file_name(r.name), to_npy_bytes(&r.descriptors)))
            .collect();
        let techniques = refs
            .iter()
            .zip(&files)
            .map(|(r, (file, bytes))| TechniqueRecord {
                name: r.name.to_owned(),
                fingerprint: r.fingerprint.clone(),
                dim: r.descriptors.ncols(),
                file: file.clone(),
                sha256: sha256_hex(bytes),
            })
            .collect();
        let index = Index {
            format: FORMAT,
            experiment: provenance.experiment,
            dataset: provenance.dataset,
            dataset_checksum: provenance.dataset_checksum,
            n_refs,
            base: provenance.base,
            features: provenance.features,
            candidates: provenance.candidates,
            static_pair: provenance.static_pair,
            techniques,
            model_sha256: sha256_hex(model),
        };
        // An unchanged database is left as it is, so that what depends on it stays fresh.
        if Self::open(dir).is_ok_and(|db| db.index == index) {
            return Ok(index);
        }
        if let Some(name) = foreign_entry(dir) {
            return Err(bad(format!(
                "the folder holds `{name}`, which is not part of a database: a database is \
                 written into a new or empty folder, or over a database"
            )));
        }
        std::fs::create_dir_all(dir).map_err(|e| bad(format!("cannot create: {e}")))?;
        // The index goes last and names every file's checksum: a database interrupted while
        // being written is rejected by `open` rather than half-used.
        let _ = std::fs::remove_file(dir.join(INDEX));
        for (file, bytes) in &files {
            write_atomic(&dir.join(file), |w| w.write_all(bytes))?;
        }
        write_atomic(&dir.join(MODEL), |w| w.write_all(model))?;
        let mut json = serde_json::to_vec_pretty(&index).map_err(|e| bad(e.to_string()))?;
        json.push(b'\n');
        write_atomic(&dir.join(INDEX), |w| w.write_all(&json))?;
        Ok(index)
    }

    /// Reads only the index of the database in `dir`.
    pub fn read_index(dir: &Path) -> Result<Index> {
        let path = dir.join(INDEX);
        let bytes = std::fs::read(&path).map_err(|e| LocalizeError::Database {
            path: path.clone(),
            reason: if e.kind() == std::io::ErrorKind::NotFound {
                "missing: not a database folder (build one with `vpr index build`)".into()
            } else {
                format!("cannot read: {e}")
            },
        })?;
        let index: Index = serde_json::from_slice(&bytes).map_err(|e| LocalizeError::Database {
            path: path.clone(),
            reason: format!("not a database index: {e}"),
        })?;
        if index.format != FORMAT {
            return Err(LocalizeError::Database {
                path,
                reason: format!(
                    "format {} but this build reads format {FORMAT}: rebuild the database",
                    index.format
                ),
            });
        }
        Ok(index)
    }

    /// Loads the database in `dir`, checking every file against the index.
    pub fn open(dir: &Path) -> Result<Database> {
        let index = Self::read_index(dir)?;
        let checked = |file: &str, expected: &str| -> Result<(PathBuf, Vec<u8>)> {
            let path = dir.join(file);
            let bytes = std::fs::read(&path).map_err(|e| LocalizeError::Database {
                path: path.clone(),
                reason: format!("cannot read: {e}"),
            })?;
            let found = sha256_hex(&bytes);
            if found != expected {
                return Err(LocalizeError::Database {
                    path,
                    reason: format!(
                        "sha256 {found} but the index records {expected}: the database is incomplete or changed, rebuild it"
                    ),
                });
            }
            Ok((path, bytes))
        };
        let mut refs = Vec::new();
        for t in &index.techniques {
            let (path, _) = checked(&t.file, &t.sha256)?;
            let m = read_matrix_f32(&path)?;
            if m.dim() != (index.n_refs, t.dim) {
                return Err(LocalizeError::Database {
                    path,
                    reason: format!(
                        "{}x{} references but the index records {}x{}",
                        m.nrows(),
                        m.ncols(),
                        index.n_refs,
                        t.dim
                    ),
                });
            }
            refs.push(m);
        }
        let (model_path, model) = checked(MODEL, &index.model_sha256)?;
        let classifier = Classifier::from_bytes(&model_path, &model)?;
        classifier.check_techniques(&model_path, &index.base, &index.candidates)?;
        Ok(Database {
            dir: dir.to_owned(),
            index,
            refs,
            classifier,
        })
    }

    /// The reference descriptors of technique `name`.
    pub fn refs(&self, name: &str) -> Option<ArrayView2<'_, f32>> {
        self.index
            .techniques
            .iter()
            .position(|t| t.name == name)
            .map(|i| self.refs[i].view())
    }

    /// The record of technique `name`.
    pub fn record(&self, name: &str) -> Option<&TechniqueRecord> {
        self.index.techniques.iter().find(|t| t.name == name)
    }
}
