//! Place-recognition techniques. Each describes an image into a fixed-length f32 row and scores
//! query rows against reference rows into a query×reference similarity matrix.
//!
//! Implemented natively: SAD on patch-normalised thumbnails ([`sad`]), HOG ([`hog`]), CoHOG
//! ([`cohog`]) and DenseVLAD ([`densevlad`]: dense SIFT [`dsift`], [`kmeans`], [`vlad`]).
//!
//! # Example
//!
//! HOG at VPR-Bench's settings, on two reference places and a query that is the second place
//! brighter: the query's row is most similar to the second reference.
//!
//! ```
//! use image::{DynamicImage, GrayImage, Luma};
//! use ndarray::Array2;
//! use vpr_descriptors::Technique;
//! use vpr_descriptors::hog::HogParams;
//!
//! let hog = HogParams::default().validate()?;
//! let place = |f: fn(u32, u32) -> u8| DynamicImage::ImageLuma8(GrayImage::from_fn(96, 64, |x, y| Luma([f(x, y)])));
//! let stripes = place(|x, _| if x % 16 < 8 { 30 } else { 200 });
//! let rings = place(|x, y| (((x as i32 - 48).pow(2) + (y as i32 - 32).pow(2)) / 40 % 2 * 150) as u8);
//! let query = place(|x, y| (((x as i32 - 48).pow(2) + (y as i32 - 32).pow(2)) / 40 % 2 * 150 + 60) as u8);
//! let rows = |images: &[&DynamicImage]| -> vpr_descriptors::Result<Array2<f32>> {
//!     let rows = images.iter().map(|i| hog.describe(i)).collect::<Result<Vec<_>, _>>()?;
//!     Ok(Array2::from_shape_vec((rows.len(), hog.dim()), rows.concat()).expect("rows of dim"))
//! };
//! let m = hog.similarity(rows(&[&query])?.view(), rows(&[&stripes, &rings])?.view())?;
//! assert!(m[[0, 1]] > m[[0, 0]]);
//! # Ok::<(), vpr_descriptors::DescriptorError>(())
//! ```

pub mod cohog;
pub mod densevlad;
pub mod dsift;
mod error;
pub mod hog;
pub mod kmeans;
mod lanes;
pub mod learn;
pub mod matching;
pub mod nearest;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod sad;
mod simd;
pub mod spec;
pub mod technique;
pub mod vlad;

pub use error::{DescriptorError, Result};
pub use technique::{
    LoadImage, MAX_SIDE, MAX_TRAINING_ROWS, Technique, check_dim, check_dims, count_passes,
    describe_all, describe_all_together, describe_blocks, describe_together, share_a_pass,
};
