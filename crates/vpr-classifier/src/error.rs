//! The error type of `vpr-classifier`.

use std::path::PathBuf;

/// What can go wrong while fitting, training, saving or loading the classifier.
#[derive(Debug, thiserror::Error)]
pub enum ClassifierError {
    /// Feature and label counts differ.
    #[error("{features} feature rows but {labels} label rows")]
    Counts {
        /// Rows of features.
        features: usize,
        /// Rows of labels.
        labels: usize,
    },
    /// Too few samples or dimensions for the request.
    #[error("cannot fit {what}: {reason}")]
    TooSmall {
        /// What was being fitted.
        what: &'static str,
        /// Why not.
        reason: String,
    },
    /// A feature is NaN or infinite.
    #[error("non-finite feature at row {row}, column {col}")]
    NonFinite {
        /// Row of the value.
        row: usize,
        /// Column of the value.
        col: usize,
    },
    /// The labels hold no positive entry, so there is nothing to learn.
    #[error("the label matrix has no positive entry")]
    NoPositive,
    /// A configuration value is out of range.
    #[error("invalid classifier setting `{param}`: {reason}")]
    Config {
        /// The setting.
        param: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A model file is unreadable or malformed.
    #[error("{path}: not a valid model file: {reason}")]
    Model {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A model was trained for other techniques than asked for.
    #[error(
        "{path}: model was trained for base `{found_base}` with candidates {found:?}, not base `{base}` with {expected:?}"
    )]
    TechniqueSet {
        /// The file.
        path: PathBuf,
        /// The base asked for.
        base: String,
        /// The candidates asked for.
        expected: Vec<String>,
        /// The model's base.
        found_base: String,
        /// The model's candidates.
        found: Vec<String>,
    },
    /// Input of the wrong length.
    #[error("expected {expected} values, got {found}")]
    Dim {
        /// The length expected.
        expected: usize,
        /// The length given.
        found: usize,
    },
}

/// The result type of this crate.
pub type Result<T, E = ClassifierError> = std::result::Result<T, E>;
