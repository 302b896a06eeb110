//! The error type of `vpr-project`.

use std::io;
use std::path::PathBuf;

use vpr_data::DataError;

/// What can go wrong with manifests, fetching datasets and the artifact store.
#[derive(Debug, thiserror::Error)]
pub enum ProjectError {
    /// Reading a dataset, an array or a file failed (`vpr-data`'s errors, I/O among them).
    #[error(transparent)]
    Data(#[from] DataError),
    /// A dataset's recipe could not be applied to its source.
    #[error("dataset `{dataset}`: cannot derive from {path}: {reason}")]
    Derive {
        /// The dataset being derived.
        dataset: String,
        /// The source file or folder the recipe was reading.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A manifest is not valid TOML or does not have the expected fields.
    #[error("{path}: invalid manifest: {reason}")]
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A manifest names something that does not exist.
    #[error("unknown {kind} `{name}` (known: {known})")]
    Unknown {
        /// What kind of thing (dataset, technique, experiment).
        kind: &'static str,
        /// The name asked for.
        name: String,
        /// The names that exist.
        known: String,
    },
    /// A dataset's content does not match the checksum its manifest records.
    #[error(
        "dataset `{dataset}` at {path}: content checksum {actual} does not match the manifest's {expected}"
    )]
    Checksum {
        /// The dataset's name.
        dataset: String,
        /// Its folder.
        path: PathBuf,
        /// The manifest's checksum.
        expected: String,
        /// The checksum of the files on disk.
        actual: String,
    },
    /// A user-supplied dataset is not under the data root, and no mirror or URL can supply it.
    #[error(
        "dataset `{dataset}` is not at {} and has no mirror or download here: {obtain}",
        .path.display()
    )]
    NotSupplied {
        /// The dataset's name.
        dataset: String,
        /// The folder it must be in.
        path: PathBuf,
        /// Where to get it.
        obtain: String,
    },
    /// A dataset could not be fetched.
    #[error("dataset `{dataset}`: {reason}")]
    Fetch {
        /// The dataset's name.
        dataset: String,
        /// Why not.
        reason: String,
    },
    /// A stored artifact is corrupt or does not match its record.
    #[error("{path}: corrupt artifact: {reason}")]
    CorruptArtifact {
        /// The artifact file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A file could not be downloaded.
    #[error("download of {url} failed: {reason}")]
    Download {
        /// The URL asked for.
        url: String,
        /// What went wrong, with the attempts made and the bytes received where they matter.
        reason: String,
    },
    /// An archive could not be unpacked.
    #[error("archive {path} {reason}")]
    Archive {
        /// The archive file.
        path: PathBuf,
        /// What is wrong, said of the archive (`is truncated or corrupt: …`).
        reason: String,
    },
}

impl ProjectError {
    /// Wraps an I/O error with the path it happened on.
    pub fn io(path: impl Into<PathBuf>, source: io::Error) -> Self {
        ProjectError::Data(DataError::io(path, source))
    }
}

/// The result type of this crate.
pub type Result<T, E = ProjectError> = std::result::Result<T, E>;
