//! Place-recognition techniques. Each describes an image into a fixed-length f32 row and scores
//! query rows against reference rows into a query×reference similarity matrix.
//!
//! Implemented natively: SAD on patch-normalised thumbnails ([`sad`]). HOG and CoHOG follow.

pub mod cohog;
mod error;
pub mod hog;
pub mod matching;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod sad;
pub mod technique;

pub use error::{DescriptorError, Result};
pub use technique::{Technique, check_dim, check_dims, describe_all};
