//! Online place recognition with the predicted technique: a reference database built once, then
//! per query the base technique, the classifier's choice of its complement, that one technique
//! and the fusion of the two — two techniques run instead of all of them.
//!
//! Techniques come from the caller (any [`vpr_descriptors::Technique`], ONNX networks included),
//! so this crate does no image decoding and builds no network itself.

pub mod database;
pub mod localizer;
pub mod summary;

pub use database::{Database, Index, Provenance, References};
pub use localizer::{Localization, Localizer, Match, StepTimes};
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
