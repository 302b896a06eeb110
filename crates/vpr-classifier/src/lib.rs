//! The complementarity classifier of Malone et al.: from the base technique's descriptors of a
//! query and of its top-1 reference, predict which candidate technique to fuse with the base.
//!
//! Features are the PCA-projected difference of the two base descriptors ([`pca`],
//! [`Classifier::features`]); the network is a small multi-label MLP. Training with libtorch lives
//! in `vpr-train`, so that nothing else links it; prediction ([`Classifier`]) is pure Rust and
//! loads the exported safetensors model.
//!
//! # Example
//!
//! PCA fitted to rows that vary along one direction keeps that direction: two descriptors
//! that differ along it give a difference feature of that length in the first component.
//!
//! ```
//! use ndarray::{Array2, array};
//! use vpr_classifier::Pca;
//!
//! // Twenty rows along (3, 4)/5 with a little noise across it.
//! let rows = Array2::from_shape_fn((20, 2), |(i, j)| {
//!     let t = i as f32 - 9.5;
//!     let noise = if i % 2 == 0 { 0.01 } else { -0.01 };
//!     if j == 0 { 0.6 * t - 0.8 * noise } else { 0.8 * t + 0.6 * noise }
//! });
//! let pca = Pca::fit(rows.view(), 1, 7)?;
//! let (a, b) = (pca.transform(array![0.6f32, 0.8].view()), pca.transform(array![0.0f32, 0.0].view()));
//! assert!(((a[0] - b[0]).abs() - 1.0).abs() < 1e-3);
//! # Ok::<(), vpr_classifier::ClassifierError>(())
//! ```

mod error;
pub mod features;
pub mod model;
pub mod params;
pub mod pca;

pub use error::{ClassifierError, Result};
pub use model::{Classifier, Difference, Layer, ModelConfig};
pub use params::{ClassifierParams, TrainReference};
pub use pca::Pca;
