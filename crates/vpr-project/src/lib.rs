//! A place recognition project's declared inputs and stored outputs: the manifests
//! (`datasets.toml`, `techniques.toml`, `experiments/`), where each dataset comes from (a
//! mirror, a public archive and the recipe that derives the dataset from it, a download) and
//! the artifact store that keeps what was computed, keyed by what determines it.
//!
//! It stands on `vpr-data` (and on `vpr-classifier`, whose `ClassifierParams` an experiment's
//! `[classifier]` table is) and holds everything of the toolkit that reaches the network or
//! unpacks archives, so that crates which only read datasets (`vpr-labels`, `vpr-localize`) do
//! not pull in an HTTP client.
//!
//! # Example
//!
//! An array computed once into the store, then read instead of computed:
//!
//! ```
//! use ndarray::array;
//! use vpr_project::{ArtifactKey, ArtifactStore};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let dir = tempfile::tempdir()?;
//! let store = ArtifactStore::new(dir.path().join("store"));
//! let key = ArtifactKey::new("corridor", "example", "scores", &"what determines it");
//! let computed = store.get_or_compute(&key, || Ok::<_, vpr_project::ProjectError>(array![1.0f32, 2.0]))?;
//! let stored: ndarray::Array1<f32> = store
//!     .load_array(&key)?
//!     .expect("stored by get_or_compute");
//! assert_eq!(computed, stored);
//! # Ok(())
//! # }
//! ```

pub mod archive;
pub mod derive;
pub mod download;
mod error;
pub mod fetch;
pub mod manifest;
pub mod store;
pub mod upstream;

pub use derive::{Recipe, SourcePath};
pub use error::{ProjectError, Result};
pub use manifest::{
    DatasetEntry, DatasetSource, Experiment, ExperimentParams, Manifests, Missing, NeededFile,
    Protocol, TechniqueEntry, TechniqueKind,
};
pub use store::{ArtifactKey, ArtifactRecord, ArtifactStore};
pub use upstream::{SourceEntry, Upstream};
