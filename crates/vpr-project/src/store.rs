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

use vpr_data::DataError;
use vpr_data::atomic::{sanitize, write_atomic};
use vpr_data::npy::{read_array_from_bytes, to_npy_bytes};

use crate::{ProjectError, Result};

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
        let digest = vpr_data::dataset::sha256_hex(&json);
        ArtifactKey {
            dataset: sanitize(dataset),
            technique: sanitize(technique),
            kind: sanitize(kind),
            fingerprint: digest[..16].to_owned(),
        }
    }
}

/// The record kept beside each artifact (`….json`): its key and its content's sha256 and length.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArtifactRecord {
    /// The artifact's key.
    pub key: ArtifactKey,
    /// sha256 of the data file (hex).
    pub sha256: String,
    /// Length of the data file in bytes.
    pub bytes: u64,
}

impl ArtifactRecord {
    /// The record of `data` stored under `key`.
    pub fn of(key: &ArtifactKey, data: &[u8]) -> Self {
        ArtifactRecord {
            key: key.clone(),
            sha256: vpr_data::dataset::sha256_hex(data),
            bytes: data.len() as u64,
        }
    }

    /// Parses a record file's bytes; `path` names it in errors.
    pub fn from_json(path: &Path, json: &[u8]) -> Result<Self> {
        serde_json::from_slice(json).map_err(|e| ProjectError::CorruptArtifact {
            path: path.to_owned(),
            reason: format!("unreadable record: {e}"),
        })
    }

    /// Whether this record names `key` and describes exactly `data`.
    pub fn matches(&self, key: &ArtifactKey, data: &[u8]) -> bool {
        self.key == *key
            && self.bytes == data.len() as u64
            && self.sha256 == vpr_data::dataset::sha256_hex(data)
    }
}

/// The lock file of each store folder: shared while an artifact is read, exclusive while one
/// is written, so a reader never sees a data file and a record from different writers.
const LOCK_FILE: &str = ".lock";

/// A folder of artifacts.
///
/// Several processes may use one store at once: writes into a folder take an exclusive lock on
/// its `.lock` file and reads a shared one, every file is replaced by rename, and a read checks
/// the bytes it got against the record, so each sees a whole artifact or none.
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

    /// Locks the folder of `data`: shared to read, exclusive to write. A folder whose lock file
    /// cannot be made (a read-only store) is read without a lock, since nobody writes there.
    fn lock(&self, data: &Path, exclusive: bool) -> Result<Option<fs::File>> {
        let dir = vpr_data::atomic::parent_dir(data);
        let lock_path = dir.join(LOCK_FILE);
        let file = if exclusive {
            fs::create_dir_all(dir).map_err(|e| self.write_error(dir, e))?;
            fs::OpenOptions::new()
                .create(true)
                .truncate(false)
                .write(true)
                .open(&lock_path)
                .map_err(|e| self.write_error(dir, e))?
        } else {
            // A store marked read-only gets no lock files, even from a superuser.
            let made = match self.check_writable() {
                Ok(()) => fs::OpenOptions::new()
                    .create(true)
                    .truncate(false)
                    .write(true)
                    .open(&lock_path),
                Err(_) => fs::File::open(&lock_path),
            };
            match made.or_else(|_| fs::File::open(&lock_path)) {
                Ok(f) => f,
                Err(_) => return Ok(None),
            }
        };
        let locked = if exclusive {
            file.lock()
        } else {
            file.lock_shared()
        };
        locked.map_err(|e| ProjectError::io(&lock_path, e))?;
        Ok(Some(file))
    }

    /// An error writing into `dir`, as a read-only store when it is one.
    fn write_error(&self, dir: &Path, e: std::io::Error) -> ProjectError {
        match e.kind() {
            std::io::ErrorKind::PermissionDenied | std::io::ErrorKind::ReadOnlyFilesystem => {
                DataError::ReadOnly {
                    path: self.root.clone(),
                    reason: format!("artifact store: cannot write {}: {e}", dir.display()),
                }
                .into()
            }
            _ if self.root.exists() && !self.root.is_dir() => DataError::NotAFolder {
                path: self.root.clone(),
                what: "artifact store",
            }
            .into(),
            _ => ProjectError::io(dir, e),
        }
    }

    /// Errors when the store's folder exists but nobody may write into it (no write permission
    /// bits): checked before every write so that even a superuser, whom permissions do not stop,
    /// leaves a store marked read-only alone.
    fn check_writable(&self) -> Result<()> {
        match fs::metadata(&self.root) {
            Ok(meta) if meta.permissions().readonly() => Err(DataError::ReadOnly {
                path: self.root.clone(),
                reason: "artifact store has no write permission".into(),
            }
            .into()),
            _ => Ok(()),
        }
    }

    /// The bytes stored at `data` if its record parses, names `key` and matches those very
    /// bytes; read under the folder's shared lock.
    fn read_valid(&self, key: &ArtifactKey, data: &Path) -> Result<Option<Vec<u8>>> {
        let _lock = self.lock(data, false)?;
        let record_path = Self::record_path(data);
        let Ok(json) = fs::read(&record_path) else {
            return Ok(None);
        };
        let record = match ArtifactRecord::from_json(&record_path, &json) {
            Ok(r) => r,
            Err(e) => {
                tracing::warn!(error = %e, "recomputing");
                return Ok(None);
            }
        };
        let bytes = match fs::read(data) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(ProjectError::io(data, e)),
        };
        if !record.matches(key, &bytes) {
            tracing::warn!(path = %data.display(), "artifact does not match its record; recomputing");
            return Ok(None);
        }
        Ok(Some(bytes))
    }

    /// Writes `bytes` at `data` and then its record, under the folder's exclusive lock.
    fn write_sealed(&self, key: &ArtifactKey, data: &Path, bytes: &[u8]) -> Result<()> {
        self.check_writable()?;
        let _lock = self.lock(data, true)?;
        write_atomic(data, |w| w.write_all(bytes))?;
        let json = serde_json::to_vec_pretty(&ArtifactRecord::of(key, bytes)).map_err(|e| {
            ProjectError::CorruptArtifact {
                path: data.to_owned(),
                reason: e.to_string(),
            }
        })?;
        Ok(write_atomic(&Self::record_path(data), |w| {
            w.write_all(&json)
        })?)
    }

    /// Loads the array for `key` if a valid one is stored.
    pub fn load_array<A, D>(&self, key: &ArtifactKey) -> Result<Option<Array<A, D>>>
    where
        A: ReadableElement,
        D: Dimension,
    {
        let path = self.path(key, "npy");
        let Some(bytes) = self.read_valid(key, &path)? else {
            return Ok(None);
        };
        match read_array_from_bytes(&path, bytes) {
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
        self.write_sealed(key, &path, &to_npy_bytes(array))?;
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
        E: From<ProjectError>,
    {
        if let Some(a) = self.load_array(key)? {
            tracing::debug!(kind = %key.kind, dataset = %key.dataset, "artifact reused");
            return Ok(a);
        }
        let a = compute()?;
        self.save_array(key, &a)?;
        Ok(a)
    }

    /// Whether the store holds an artifact for `key` with extension `ext`: its record parses,
    /// names `key` and gives the data file's length. The bytes are not read (so not checked
    /// against the record's sha256, which every load does): for deciding what to compute.
    pub fn holds(&self, key: &ArtifactKey, ext: &str) -> Result<bool> {
        let data = self.path(key, ext);
        let _lock = self.lock(&data, false)?;
        let Ok(json) = fs::read(Self::record_path(&data)) else {
            return Ok(false);
        };
        let Ok(record) = ArtifactRecord::from_json(&data, &json) else {
            return Ok(false);
        };
        let len = fs::metadata(&data).map(|m| m.len()).ok();
        Ok(record.key == *key && len == Some(record.bytes))
    }

    /// Loads the raw bytes stored for `key` with extension `ext`, if valid.
    pub fn load_bytes(&self, key: &ArtifactKey, ext: &str) -> Result<Option<Vec<u8>>> {
        self.read_valid(key, &self.path(key, ext))
    }

    /// Stores raw bytes (a model, a JSON table) under `key` with extension `ext`.
    pub fn save_bytes(&self, key: &ArtifactKey, ext: &str, bytes: &[u8]) -> Result<PathBuf> {
        let path = self.path(key, ext);
        self.write_sealed(key, &path, bytes)?;
        Ok(path)
    }

    /// Every problem in the store, one line each: temp files, data files without a valid
    /// record that matches them, records without data. Empty for a store in good order.
    pub fn audit(&self) -> Result<Vec<String>> {
        let mut problems = Vec::new();
        if !self.root.exists() {
            return Ok(problems);
        }
        for entry in walkdir::WalkDir::new(&self.root).sort_by_file_name() {
            let entry = entry.map_err(|e| {
                let path = e.path().unwrap_or(&self.root).to_owned();
                ProjectError::io(path, std::io::Error::other(e.to_string()))
            })?;
            if !entry.file_type().is_file() {
                continue;
            }
            let path = entry.path();
            let name = entry.file_name().to_string_lossy();
            if vpr_data::atomic::is_temp_name(&name) {
                problems.push(format!("{}: temp file left behind", path.display()));
                continue;
            }
            if name == LOCK_FILE {
                continue;
            }
            // `X.npy.json` is the record of `X.npy`, but `X.log.json` may be a data file of
            // its own (extension `log.json`, record `X.log.json.json`).
            if let Some(data_name) = name.strip_suffix(".json")
                && Path::new(data_name).extension().is_some()
            {
                if path.with_file_name(data_name).is_file() {
                    continue; // a record; checked with its data file
                }
                if !Self::record_path(path).is_file() {
                    problems.push(format!("{}: record without its data file", path.display()));
                    continue;
                }
            }
            let record_path = Self::record_path(path);
            let problem = match fs::read(&record_path) {
                Err(_) => Some("no record".to_owned()),
                Ok(json) => match ArtifactRecord::from_json(&record_path, &json) {
                    Err(e) => Some(e.to_string()),
                    Ok(record) => {
                        // The extension is what follows the key's own name (`log.json`).
                        let stem = format!("{}-{}.", record.key.kind, record.key.fingerprint);
                        let ext = name.strip_prefix(&stem).unwrap_or_default();
                        let bytes = fs::read(path).map_err(|e| ProjectError::io(path, e))?;
                        if ext.is_empty() || self.path(&record.key, ext) != path {
                            Some("record names another key".into())
                        } else if !record.matches(&record.key, &bytes) {
                            Some("content does not match its record".into())
                        } else {
                            None
                        }
                    }
                },
            };
            if let Some(p) = problem {
                problems.push(format!("{}: {p}", path.display()));
            }
        }
        Ok(problems)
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
            Ok::<_, ProjectError>(array![[1.0f32, 2.0], [3.0, 4.0]])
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
            }
            .into())
        });
        assert!(r.is_err());
        assert!(!store.path(&key(3), "npy").exists());
    }
}

#[cfg(test)]
mod reliability_tests {
    use super::*;
    use ndarray::{Array2, array};

    #[test]
    fn audit_finds_temp_files_orphans_and_mismatches() {
        let dir = tempfile::tempdir().unwrap();
        let store = ArtifactStore::new(dir.path());
        let key = ArtifactKey::new("d", "t", "similarity", &1);
        let path = store.save_array(&key, &array![[1.0f32, 2.0]]).unwrap();
        store.save_bytes(&key, "json", b"{}").unwrap();
        // A data file whose extension itself ends in `.json` is not taken for a record.
        store.save_bytes(&key, "log.json", b"[]").unwrap();
        assert_eq!(store.audit().unwrap(), Vec::<String>::new());
        let folder = path.parent().unwrap();
        fs::write(folder.join(".tmp-x1y2z3.part"), b"half").unwrap();
        fs::write(folder.join("labels-0123456789abcdef.npy"), b"orphan").unwrap();
        let mut bytes = fs::read(&path).unwrap();
        *bytes.last_mut().unwrap() ^= 1;
        fs::write(&path, bytes).unwrap();
        let problems = store.audit().unwrap();
        assert_eq!(
            problems,
            [
                format!(
                    "{}: temp file left behind",
                    folder.join(".tmp-x1y2z3.part").display()
                ),
                format!(
                    "{}: no record",
                    folder.join("labels-0123456789abcdef.npy").display()
                ),
                format!("{}: content does not match its record", path.display()),
            ]
        );
    }

    #[cfg(unix)]
    #[test]
    fn read_only_store_is_an_error_naming_it_and_still_readable() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("artifacts");
        let store = ArtifactStore::new(&root);
        let key = ArtifactKey::new("d", "t", "k", &1);
        store.save_array(&key, &array![[3.0f32]]).unwrap();
        fs::set_permissions(&root, fs::Permissions::from_mode(0o555)).unwrap();
        let other = ArtifactKey::new("d", "t", "k", &2);
        let msg = store
            .save_array(&other, &array![[1.0f32]])
            .unwrap_err()
            .to_string();
        fs::set_permissions(&root, fs::Permissions::from_mode(0o755)).unwrap();
        assert_eq!(
            msg,
            format!(
                "{}: folder is read-only, cannot write into it: artifact store has no write permission",
                root.display()
            )
        );
        let a: Array2<f32> = store.load_array(&key).unwrap().unwrap();
        assert_eq!(a, array![[3.0f32]]);
    }

    #[test]
    fn records_parse_and_match_only_their_bytes() {
        let key = ArtifactKey::new("d", "t", "k", &1);
        let record = ArtifactRecord::of(&key, b"abc");
        let json = serde_json::to_vec(&record).unwrap();
        let back = ArtifactRecord::from_json(Path::new("r.json"), &json).unwrap();
        assert!(back.matches(&key, b"abc"));
        assert!(!back.matches(&key, b"abd"));
        let msg = ArtifactRecord::from_json(Path::new("r.json"), b"{\"key\": 1}")
            .unwrap_err()
            .to_string();
        assert!(
            msg.starts_with("r.json: corrupt artifact: unreadable record"),
            "{msg}"
        );
    }
}
