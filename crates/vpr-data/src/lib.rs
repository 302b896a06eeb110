//! Datasets in VPR-Bench's layout, their ground truth, manifests, splits and the artifact store.
//!
//! Everything the pipeline reads from disk or writes to it goes through this crate: images are
//! listed (and decoded lazily) by [`Dataset`], correct matches come from [`GroundTruth`],
//! VPR-Bench's stored technique outputs from [`read_precomputed`], arrays are `.npy` files
//! ([`npy`]), and every computed array is kept in the [`ArtifactStore`].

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
pub mod split;
pub mod store;
pub mod testing;
pub mod upstream;
pub mod vpr_bench;

pub use dataset::{Dataset, ImageStats, content_checksum};
pub use derive::{Recipe, SourcePath};
pub use error::{DataError, Result};
pub use ground_truth::{BindReport, GroundTruth};
pub use manifest::{
    DatasetEntry, DatasetSource, Experiment, ExperimentParams, Manifests, Missing, NeededFile,
    TechniqueEntry,
};
pub use split::{DatasetRole, SplitParams, SplitSpec, Splits};
pub use store::{ArtifactKey, ArtifactRecord, ArtifactStore};
pub use upstream::{SourceEntry, Upstream};
pub use vpr_bench::{Precomputed, precomputed_from_bytes, read_precomputed};
