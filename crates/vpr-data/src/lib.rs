//! Datasets in VPR-Bench's layout, their ground truth, manifests, splits and the artifact store.
//!
//! Everything the pipeline reads from disk or writes to it goes through this crate: images are
//! listed (and decoded lazily) by [`Dataset`], correct matches come from [`GroundTruth`],
//! VPR-Bench's stored technique outputs from [`read_precomputed`], arrays are `.npy` files
//! ([`npy`]), and every computed array is kept in the [`ArtifactStore`].
//!
//! # Example
//!
//! A two-place dataset in VPR-Bench's layout with the project's CSV ground truth, opened, and
//! an array computed once into the store:
//!
//! ```
//! use ndarray::array;
//! use vpr_data::{ArtifactKey, ArtifactStore, Dataset, GroundTruth};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let dir = tempfile::tempdir()?;
//! for side in ["query", "ref"] {
//!     std::fs::create_dir_all(dir.path().join(side))?;
//!     for i in 0..2u8 {
//!         image::GrayImage::from_pixel(8, 6, image::Luma([100 * i]))
//!             .save(dir.path().join(side).join(format!("{i}.png")))?;
//!     }
//! }
//! GroundTruth::from_rows("gt", vec![vec![0], vec![1]]).write_csv(&dir.path().join("ground_truth.csv"))?;
//! let ds = Dataset::open(dir.path())?;
//! assert_eq!((ds.n_queries(), ds.n_refs()), (2, 2));
//! assert!(ds.ground_truth().is_correct(1, 1) && !ds.ground_truth().is_correct(1, 0));
//!
//! let store = ArtifactStore::new(dir.path().join("store"));
//! let key = ArtifactKey::new(ds.name(), "example", "scores", &"what determines it");
//! let computed = store.get_or_compute(&key, || Ok::<_, vpr_data::DataError>(array![1.0f32, 2.0]))?;
//! // It is kept: a later run reads it instead of computing it.
//! let stored: ndarray::Array1<f32> = store
//!     .load_array(&key)?
//!     .expect("stored by get_or_compute");
//! assert_eq!(computed, stored);
//! # Ok(())
//! # }
//! ```

pub mod archive;
pub mod atomic;
pub mod dataset;
pub mod derive;
pub mod download;
mod error;
pub mod fetch;
pub mod ground_truth;
pub mod jpeg;
pub mod manifest;
pub mod npy;
mod pickle;
mod pickle_bounds;
pub mod split;
pub mod store;
pub mod testing;
pub mod upstream;
pub mod vpr_bench;

pub use dataset::{Dataset, Gaps, ImageStats, content_checksum, sha256_hex};
pub use derive::{Recipe, SourcePath};
pub use error::{DataError, Result};
pub use ground_truth::{BindReport, GroundTruth};
pub use manifest::{
    DatasetEntry, DatasetSource, DifferenceSign, Experiment, ExperimentParams, Manifests, Missing,
    NeededFile, TechniqueEntry, TechniqueKind,
};
pub use split::{DatasetRole, SplitParams, SplitSpec, Splits};
pub use store::{ArtifactKey, ArtifactRecord, ArtifactStore};
pub use upstream::{SourceEntry, Upstream};
pub use vpr_bench::{Precomputed, precomputed_from_bytes, read_precomputed};
