//! Place-recognition techniques. Each describes an image into a fixed-length f32 row and scores
//! query rows against reference rows into a query×reference similarity matrix.
//!
//! Implemented natively: SAD on patch-normalised thumbnails ([`sad`]), HOG ([`hog`]), CoHOG
//! ([`cohog`]) and DenseVLAD ([`densevlad`]: dense SIFT [`dsift`], [`kmeans`], [`vlad`]).

pub mod cohog;
pub mod densevlad;
pub mod dsift;
mod error;
pub mod hog;
pub mod kmeans;
mod lanes;
pub mod matching;
pub mod nearest;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod sad;
pub mod technique;
pub mod vlad;

pub use error::{DescriptorError, Result};
pub use technique::{Technique, check_dim, check_dims, describe_all, describe_blocks};
