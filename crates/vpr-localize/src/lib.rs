//! Online place recognition with the predicted technique: a reference database built once, then
//! per query the base technique, the classifier's choice of its complement, that one technique
//! and the fusion of the two — two techniques run instead of all of them.
//!
//! Techniques come from the caller (any [`vpr_descriptors::Technique`], ONNX networks included),
//! so this crate does no image decoding and builds no network itself.
//!
//! # Example
//!
//! A database of six synthetic references for two SAD variants and a small classifier, then a
//! query that is one of the references: ours finds it, and the fused score is 1 + 1.
//!
//! ```
//! use image::{DynamicImage, GrayImage, Luma};
//! use ndarray::{Array1, Array2};
//! use vpr_classifier::{Classifier, Difference, Layer, ModelConfig, Pca};
//! use vpr_descriptors::Technique;
//! use vpr_descriptors::sad::SadParams;
//! use vpr_localize::{Database, Localizer, Provenance, References};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let place = |seed: u32| {
//!     DynamicImage::ImageLuma8(GrayImage::from_fn(64, 32, |x, y| {
//!         Luma([if (x + seed * 5) % 11 < 3 { 250 } else { ((x * 7 + y * 3 + seed * 37) % 97) as u8 }])
//!     }))
//! };
//! let refs: Vec<DynamicImage> = (0..6).map(place).collect();
//! let base = SadParams { patch: 8, ..SadParams::default() }.validate()?;
//! let other = SadParams { patch: 4, ..SadParams::default() }.validate()?;
//! let describe = |t: &dyn Technique| -> Result<Array2<f32>, Box<dyn std::error::Error>> {
//!     let rows = refs.iter().map(|i| t.describe(i)).collect::<Result<Vec<_>, _>>()?;
//!     Ok(Array2::from_shape_vec((rows.len(), t.dim()), rows.concat())?)
//! };
//! let (base_refs, other_refs) = (describe(&base)?, describe(&other)?);
//!
//! // A classifier on 4 PCA components of the base's descriptors that always picks `other`.
//! let config = ModelConfig {
//!     base: "base".into(),
//!     candidates: vec!["other".into()],
//!     none_class: false,
//!     hidden: vec![2],
//!     dropout: 0.0,
//!     difference: Difference::QueryMinusRef,
//! };
//! let layers = vec![
//!     Layer { weight: Array2::zeros((2, 4)), bias: Array1::zeros(2) },
//!     Layer { weight: Array2::zeros((1, 2)), bias: Array1::ones(1) },
//! ];
//! let model = Classifier::new(config, Pca::fit(base_refs.view(), 4, 0)?, layers)?.to_bytes()?;
//!
//! let dir = tempfile::tempdir()?;
//! let provenance = Provenance {
//!     experiment: "example".into(),
//!     dataset: "bars".into(),
//!     dataset_checksum: "0".into(),
//!     base: "base".into(),
//!     features: "base".into(),
//!     candidates: vec!["other".into()],
//!     static_pair: "other".into(),
//! };
//! let records = [
//!     References { name: "base", fingerprint: base.fingerprint(), descriptors: base_refs.view() },
//!     References { name: "other", fingerprint: other.fingerprint(), descriptors: other_refs.view() },
//! ];
//! Database::write(dir.path(), provenance, &records, &model)?;
//!
//! let db = Database::open(dir.path())?;
//! let (b, o): (&dyn Technique, &dyn Technique) = (&base, &other);
//! let localizer = Localizer::new(&db, |name| match name {
//!     "base" => Some(b),
//!     "other" => Some(o),
//!     _ => None,
//! })?;
//! let found = localizer.localize(&refs[4], 1)?;
//! assert_eq!(found.chosen.as_deref(), Some("other"));
//! assert_eq!((found.top[0].ref_idx, found.top[0].score), (4, 2.0));
//! # Ok(())
//! # }
//! ```

pub mod database;
pub mod localizer;
pub mod summary;

pub use database::{Database, Index, Provenance, References};
pub use localizer::{Localization, Localizer, Match, StepTimes, index_fingerprint};
pub use summary::{Summary, summarize};

use std::path::PathBuf;

/// What can go wrong while building a database or localising.
#[derive(Debug, thiserror::Error)]
pub enum LocalizeError {
    /// The database folder or one of its files is unusable.
    #[error("database {path}: {reason}")]
    Database {
        /// The folder or file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A technique does not fit the database.
    #[error("technique `{technique}` {reason}")]
    Technique {
        /// The technique.
        technique: String,
        /// What is wrong.
        reason: String,
    },
    /// A static pair names a candidate that does not exist.
    #[error("candidate {index} but the database has {n_candidates} candidates")]
    Candidate {
        /// The requested candidate.
        index: usize,
        /// Candidates there are.
        n_candidates: usize,
    },
    /// A similarity vector held a NaN or an infinity.
    #[error("technique {technique} gave a non-finite similarity")]
    NonFinite {
        /// Index of the technique among those fused.
        technique: usize,
    },
    /// The database has no references.
    #[error("the database has no references")]
    Empty,
    /// An index of other references than the database's base references.
    #[error("{}: holds {} references of {} values, but the database's base has {} of {}", .path.display(), .found[0], .found[1], .expected[0], .expected[1])]
    IndexShape {
        /// The index file.
        path: std::path::PathBuf,
        /// Its references and their length.
        found: [usize; 2],
        /// The database's.
        expected: [usize; 2],
    },
    /// An index given without shortlist fusion, which is what reads it.
    #[error("{}: an index shortlists the base's references; it needs shortlist fusion (`shortlist:K`)", .path.display())]
    IndexWithoutShortlist {
        /// The index file.
        path: std::path::PathBuf,
    },
    /// The index failed, or was built for another technique.
    #[error(transparent)]
    Index(#[from] vpr_index::IndexError),
    /// Reading or writing a file failed.
    #[error(transparent)]
    Data(#[from] vpr_data::DataError),
    /// Describing failed.
    #[error(transparent)]
    Descriptor(#[from] vpr_descriptors::DescriptorError),
    /// The classifier failed.
    #[error(transparent)]
    Classifier(#[from] vpr_classifier::ClassifierError),
}

/// A result with [`LocalizeError`].
pub type Result<T, E = LocalizeError> = std::result::Result<T, E>;
