//! The artifact store: computed arrays on disk, keyed by what determines them.
//!
//! An artifact lives at `ROOT/DATASET/TECHNIQUE/KIND-FINGERPRINT.EXT`, where the fingerprint is
//! a hash of everything that determines the content (parameters, input checksums, a version of
//! the code). Beside it, `….json` records the key and the content's sha256 and length. The data
//! file is written first and the record last, both atomically, so an artifact without a valid
//! record, or whose bytes no longer match it, is treated as absent and computed again.

use std::fs;
use std::path::{Path, PathBuf};

use ndarray::{Array, Dimension};
use ndarray_npy::{ReadableElement, WritableElement};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::atomic::write_atomic;
use crate::dataset::file_sha256;
use crate::npy::{read_array, write_array};
use crate::{DataError, Result};

/// What identifies one artifact.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ArtifactKey {
    /// The dataset it belongs to (or `_` for artifacts across datasets).
    pub dataset: String,
    /// The technique that made it.
    pub technique: String,
    /// What it is (`query-descriptors`, `similarity`, `labels`, `model`…).
    pub kind: String,
    /// sha256 (hex, first 16 digits) of the canonical JSON of its determinants.
    pub fingerprint: String,
}

impl ArtifactKey {
    /// A key whose fingerprint hashes `determinants`: every parameter, input checksum and code
    /// version that changes the content.
    pub fn new(dataset: &str, technique: &str, kind: &str, determinants: &impl Serialize) -> Self {
        // serde_json writes struct fields in declaration order and maps in key order for
        // BTreeMap, so the same determinants always give the same bytes.
        let json = serde_json::to_vec(determinants).unwrap_or_default();
        let digest = hex::encode(Sha256::digest(&json));
        ArtifactKey {
            dataset: sanitize(dataset),
            technique: sanitize(technique),
            kind: sanitize(kind),
            fingerprint: digest[..16].to_owned(),
        }
    }
}

/// A name kept to safe path characters (ASCII letters, digits, `-`, `_`, `.`; anything else
/// becomes `_`, and a name of only dots becomes `_`), so it cannot climb out of a folder.
pub fn sanitize(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() || s.chars().all(|c| c == '.') {
        "_".into()
    } else {
        s
    }
}

/// The record kept beside each artifact.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct Record {
    key: ArtifactKey,
    sha256: String,
    bytes: u64,
}

/// A folder of artifacts.
#[derive(Debug, Clone)]
pub struct ArtifactStore {
    root: PathBuf,
}

impl ArtifactStore {
    /// A store rooted at `root` (created on first write).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        ArtifactStore { root: root.into() }
    }

    /// The store's folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Where the artifact for `key` lives, with extension `ext`.
    pub fn path(&self, key: &ArtifactKey, ext: &str) -> PathBuf {
        self.root
            .join(&key.dataset)
            .join(&key.technique)
            .join(format!("{}-{}.{ext}", key.kind, key.fingerprint))
    }

    fn record_path(data: &Path) -> PathBuf {
        let mut p = data.as_os_str().to_owned();
        p.push(".json");
        PathBuf::from(p)
    }

    /// Whether a valid artifact exists: its record parses, names this key, and its content's
    /// length and sha256 match.
    fn validate(&self, key: &ArtifactKey, data: &Path) -> Result<bool> {
        let record_path = Self::record_path(data);
        let Ok(text) = fs::read(&record_path) else {
            return Ok(false);
        };
        let Ok(record) = serde_json::from_slice::<Record>(&text) else {
            tracing::warn!(path = %record_path.display(), "unreadable artifact record; recomputing");
            return Ok(false);
        };
        let Ok(meta) = fs::metadata(data) else {
            return Ok(false);
        };
        if record.key != *key || record.bytes != meta.len() || record.sha256 != file_sha256(data)? {
            tracing::warn!(path = %data.display(), "artifact does not match its record; recomputing");
            return Ok(false);
        }
        Ok(true)
    }

    /// Writes the record of a freshly written data file, atomically.
    fn seal(&self, key: &ArtifactKey, data: &Path) -> Result<()> {
        let meta = fs::metadata(data).map_err(|e| DataError::io(data, e))?;
        let record = Record {
            key: key.clone(),
            sha256: file_sha256(data)?,
            bytes: meta.len(),
        };
        let json = serde_json::to_vec_pretty(&record).map_err(|e| DataError::CorruptArtifact {
            path: data.to_owned(),
            reason: e.to_string(),
        })?;
        write_atomic(&Self::record_path(data), |w| w.write_all(&json))
    }

    /// Loads the array for `key` if a valid one is stored.
    pub fn load_array<A, D>(&self, key: &ArtifactKey) -> Result<Option<Array<A, D>>>
    where
        A: ReadableElement,
        D: Dimension,
    {
        let path = self.path(key, "npy");
        if !self.validate(key, &path)? {
            return Ok(None);
        }
        match read_array(&path) {
            Ok(a) => Ok(Some(a)),
            Err(e) => {
                tracing::warn!(error = %e, "stored artifact unreadable; recomputing");
                Ok(None)
            }
        }
    }

    /// Stores `array` under `key` and returns its path.
    pub fn save_array<A, D>(&self, key: &ArtifactKey, array: &Array<A, D>) -> Result<PathBuf>
    where
        A: WritableElement,
        D: Dimension,
    {
        let path = self.path(key, "npy");
        write_array(&path, array)?;
        self.seal(key, &path)?;
        Ok(path)
    }

    /// Returns the stored array for `key`, or computes, stores and returns it.
    pub fn get_or_compute<A, D, E>(
        &self,
        key: &ArtifactKey,
        compute: impl FnOnce() -> std::result::Result<Array<A, D>, E>,
    ) -> std::result::Result<Array<A, D>, E>
    where
        A: ReadableElement + WritableElement,
        D: Dimension,
        E: From<DataError>,
    {
        if let Some(a) = self.load_array(key)? {
            tracing::debug!(kind = %key.kind, dataset = %key.dataset, "artifact reused");
            return Ok(a);
        }
        let a = compute()?;
        self.save_array(key, &a)?;
        Ok(a)
    }

    /// Loads the raw bytes stored for `key` with extension `ext`, if valid.
    pub fn load_bytes(&self, key: &ArtifactKey, ext: &str) -> Result<Option<Vec<u8>>> {
        let path = self.path(key, ext);
        if !self.validate(key, &path)? {
            return Ok(None);
        }
        fs::read(&path)
            .map(Some)
            .map_err(|e| DataError::io(&path, e))
    }

    /// Stores raw bytes (a model, a JSON table) under `key` with extension `ext`.
    pub fn save_bytes(&self, key: &ArtifactKey, ext: &str, bytes: &[u8]) -> Result<PathBuf> {
        let path = self.path(key, ext);
        write_atomic(&path, |w| w.write_all(bytes))?;
        self.seal(key, &path)?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array2, array};
    use std::cell::Cell;

    fn key(seed: u32) -> ArtifactKey {
        ArtifactKey::new("corridor", "hog", "similarity", &("v1", seed))
    }

    #[test]
    fn reuses_valid_artifacts_and_recomputes_corrupt_ones() {
        let dir = tempfile::tempdir().unwrap();
        let store = ArtifactStore::new(dir.path());
        let calls = Cell::new(0);
        let compute = || {
            calls.set(calls.get() + 1);
            Ok::<_, DataError>(array![[1.0f32, 2.0], [3.0, 4.0]])
        };
        let a: Array2<f32> = store.get_or_compute(&key(1), compute).unwrap();
        let b: Array2<f32> = store.get_or_compute(&key(1), compute).unwrap();
        assert_eq!((a.clone(), calls.get()), (b, 1));

        // Truncate the data file: the record no longer matches, so it is computed again.
        let path = store.path(&key(1), "npy");
        let bytes = fs::read(&path).unwrap();
        fs::write(&path, &bytes[..bytes.len() - 4]).unwrap();
        let c: Array2<f32> = store.get_or_compute(&key(1), compute).unwrap();
        assert_eq!((c, calls.get()), (a.clone(), 2));

        // Same length, one flipped byte: caught by the sha256.
        let mut bytes = fs::read(&path).unwrap();
        *bytes.last_mut().unwrap() ^= 1;
        fs::write(&path, &bytes).unwrap();
        let _: Array2<f32> = store.get_or_compute(&key(1), compute).unwrap();
        assert_eq!(calls.get(), 3);

        // A data file without its record (a crash between the two writes) is not trusted.
        fs::remove_file(ArtifactStore::record_path(&path)).unwrap();
        assert!(
            store
                .load_array::<f32, ndarray::Ix2>(&key(1))
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn determinants_change_the_path_and_names_cannot_escape() {
        let store = ArtifactStore::new("/store");
        assert_ne!(store.path(&key(1), "npy"), store.path(&key(2), "npy"));
        let k = ArtifactKey::new("../../etc", "a/b", "", &1);
        let p = store.path(&k, "npy");
        assert!(p.starts_with("/store/.._.._etc/a_b/"), "{}", p.display());
        assert_eq!(ArtifactKey::new("d", "t", "k", &1).fingerprint.len(), 16);
    }

    #[test]
    fn failed_computation_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let store = ArtifactStore::new(dir.path());
        let r: Result<Array2<f32>> = store.get_or_compute(&key(3), || {
            Err(DataError::Split {
                reason: "boom".into(),
            })
        });
        assert!(r.is_err());
        assert!(!store.path(&key(3), "npy").exists());
    }
}
