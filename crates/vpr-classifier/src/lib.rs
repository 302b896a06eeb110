//! The complementarity classifier of Malone et al.: from the base technique's descriptors of a
//! query and of its top-1 reference, predict which candidate technique to fuse with the base.
//!
//! Features are the PCA-projected difference of the two base descriptors ([`pca`],
//! [`Classifier::features`]); the network is a small multi-label MLP. Training uses libtorch
//! through `tch` behind the `train` feature; prediction ([`Classifier`]) is pure Rust and
//! loads the exported safetensors model without libtorch.

mod error;
pub mod features;
pub mod model;
pub mod pca;
#[cfg(feature = "train")]
pub mod train;

pub use error::{ClassifierError, Result};
pub use model::{Classifier, Difference, Layer, ModelConfig};
pub use pca::Pca;
