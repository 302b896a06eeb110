//! Datasets in VPR-Bench's layout, their ground truth and splits, `.npy` arrays and crash-safe
//! writes: the floor every other crate of the toolkit stands on.
//!
//! Images are listed (and decoded lazily) by [`Dataset`], correct matches come from
//! [`GroundTruth`], VPR-Bench's stored technique outputs from [`read_precomputed`], arrays are
//! `.npy` files ([`npy`]) and every file is written by [`atomic::write_atomic`]. Nothing here
//! reaches the network or reads a manifest: those, and the artifact store, are `vpr-project`'s.
//!
//! # Example
//!
//! A two-place dataset in VPR-Bench's layout with the project's CSV ground truth, opened, and
//! an array written as `.npy` and read back:
//!
//! ```
//! use ndarray::array;
//! use vpr_data::{Dataset, GroundTruth};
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
//! let scores = array![[1.0f32, 0.5], [0.25, 2.0]];
//! let path = dir.path().join("scores.npy");
//! vpr_data::npy::write_array(&path, &scores)?;
//! assert_eq!(vpr_data::npy::read_matrix_f32(&path)?, scores);
//! # Ok(())
//! # }
//! ```

pub mod atomic;
pub mod dataset;
mod error;
pub mod ground_truth;
pub mod hloc;
pub mod jpeg;
pub mod npy;
#[cfg(feature = "npz")]
pub mod npz;
mod pickle;
mod pickle_bounds;
pub mod positions;
pub mod split;
pub mod testing;
pub mod vpr_bench;

pub use dataset::{Dataset, Gaps, ImageStats, content_checksum, sha256_hex};
pub use error::{DataError, Result};
pub use ground_truth::{BindReport, GroundTruth};
pub use split::{DatasetRole, SplitParams, SplitSpec, Splits};
pub use vpr_bench::{Precomputed, precomputed_from_bytes, read_precomputed};
