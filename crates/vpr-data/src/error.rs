//! The error type of `vpr-data`: every variant names the file or dataset it is about.

use std::io;
use std::path::PathBuf;

/// Everything that can go wrong while reading datasets, ground truth and arrays.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file or folder could not be read or written.
    #[error("{path}: {error}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error, shown in the message (not as a source: an error chain
        /// would print its text a second time).
        error: io::Error,
    },
    /// A dataset lacks one of its folders.
    #[error(
        "{path}: missing folder `{what}` (a VPR-Bench dataset has query/, ref/ and ground_truth_new.npy)"
    )]
    MissingFolder {
        /// The dataset folder.
        path: PathBuf,
        /// The folder that is missing.
        what: &'static str,
    },
    /// A dataset lacks its ground-truth file.
    #[error("{path}: missing ground-truth file")]
    MissingGroundTruth {
        /// Where the file was looked for.
        path: PathBuf,
    },
    /// A query or reference folder holds no image.
    #[error("{path}: folder holds no image")]
    EmptyFolder {
        /// The folder.
        path: PathBuf,
    },
    /// A file in an image folder is not an image by its extension.
    #[error("{path}: not an image file (expected one of {expected})")]
    NotAnImage {
        /// The file.
        path: PathBuf,
        /// The accepted extensions.
        expected: &'static str,
    },
    /// An image's name cannot be written in another tool's format.
    #[error("{path}: the image name {reason}")]
    BadName {
        /// The image.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// An HDF5 file cannot be read or written, or does not hold what it should.
    #[error("{path}: hdf5: {reason}")]
    Hdf5 {
        /// The file.
        path: PathBuf,
        /// What libhdf5 or the check said.
        reason: String,
    },
    /// An image's file name carries no integer to order it by.
    #[error("{path}: file name has no integer index to order it by")]
    NoIndexInName {
        /// The file.
        path: PathBuf,
    },
    /// Two images share one integer index.
    #[error("{path}: index {index} is also used by {other}")]
    DuplicateIndex {
        /// The second file with the index.
        path: PathBuf,
        /// The first file with the index.
        other: PathBuf,
        /// The shared index.
        index: u64,
    },
    /// The images of a folder skip a number, which would shift every later index.
    #[error(
        "{path}: no image is numbered {missing} (the one before is {before}); a missing file \
         would shift every later index against the ground truth, so gaps are allowed only where \
         asked for (`--allow-gaps`, or `allow_gaps = true` in the dataset's manifest entry)"
    )]
    NumberingGap {
        /// The first file after the gap.
        path: PathBuf,
        /// The last file before it.
        before: PathBuf,
        /// The first number missing.
        missing: u64,
    },
    /// An image could not be decoded.
    #[error("{path}: cannot decode image: {error}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// The decoder's error, shown in the message (not as a source: its own `source()`
        /// repeats the same text, which an error chain would print twice).
        error: image::ImageError,
    },
    /// An output path names something that is not a regular file (a device, a FIFO, a folder),
    /// which a write must not replace.
    #[error("{path}: is {kind}, not a regular file: refusing to replace it")]
    NotRegularFile {
        /// The path given.
        path: PathBuf,
        /// What it is (`a character device`, `a fifo`, `a folder`…).
        kind: &'static str,
    },
    /// A path that should be a folder is something else.
    #[error("{path}: the {what} must be a folder, but this is not one")]
    NotAFolder {
        /// The path.
        path: PathBuf,
        /// What the folder is for (`artifact store`, `dataset`).
        what: &'static str,
    },
    /// A JPEG could not be decoded by libjpeg-turbo (corrupt, truncated or too large).
    #[error("{path}: cannot decode jpeg: {reason}")]
    Jpeg {
        /// The image file.
        path: PathBuf,
        /// What libjpeg-turbo (or the size check) said.
        reason: String,
    },
    /// A `.npy` file is malformed.
    #[error("{path}: not a valid .npy file: {reason}")]
    Npy {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A `.npz` archive is malformed or lacks an array.
    #[error("{path}: not a usable .npz archive: {reason}")]
    Npz {
        /// The archive, or `ARCHIVE:MEMBER`.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A `.npy` array has an element type the reader does not accept.
    #[error("{path}: array of dtype {found}, expected {expected}")]
    DType {
        /// The file.
        path: PathBuf,
        /// The dtype in the file.
        found: String,
        /// The accepted dtypes.
        expected: &'static str,
    },
    /// An array has the wrong shape.
    #[error("{path}: array of shape {found:?}, expected {expected}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// The shape in the file.
        found: Vec<usize>,
        /// The expected shape, in words.
        expected: String,
    },
    /// A value that must be finite is NaN or infinite.
    #[error("{path}: non-finite value at row {row}, column {col}")]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// Row of the value.
        row: usize,
        /// Column of the value.
        col: usize,
    },
    /// A pickle stream could not be decoded.
    #[error("{path}: cannot decode pickle: {reason}")]
    Pickle {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        reason: String,
    },
    /// A pickle breaks a bound on its nesting or on what it expands to, checked before decoding.
    #[error("{path}: pickle refused at byte {offset} of its stream: it {reason}")]
    PickleBounds {
        /// The file.
        path: PathBuf,
        /// Offset of the opcode in the pickle stream.
        offset: usize,
        /// The bound broken.
        reason: String,
    },
    /// The items of a file disagree with each other.
    #[error("{path}: items disagree: {reason}")]
    Inconsistent {
        /// The file.
        path: PathBuf,
        /// How they disagree.
        reason: String,
    },
    /// A pickle decoded to something other than the expected structure.
    #[error("{path}: expected {expected}, found {found}")]
    UnexpectedContent {
        /// The file.
        path: PathBuf,
        /// What the file should hold.
        expected: &'static str,
        /// What it holds instead.
        found: String,
    },
    /// A ground-truth row is malformed.
    #[error("{path}: ground-truth row {row}: {reason}")]
    GroundTruthRow {
        /// The ground-truth file.
        path: PathBuf,
        /// The row.
        row: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// Ground truth and dataset disagree on the number of queries.
    #[error("{path}: ground truth has {n_rows} rows but the dataset has {n_queries} queries")]
    GroundTruthQueries {
        /// The ground-truth file.
        path: PathBuf,
        /// Rows in the ground truth.
        n_rows: usize,
        /// Queries in the dataset.
        n_queries: usize,
    },
    /// A ground-truth row names only references the dataset does not have.
    #[error(
        "{path}: query {query} lists reference {ref_idx}, but the dataset has {n_refs} references"
    )]
    RefOutOfRange {
        /// The ground-truth file.
        path: PathBuf,
        /// The query.
        query: usize,
        /// The first out-of-range reference.
        ref_idx: i64,
        /// References in the dataset.
        n_refs: usize,
    },
    /// A similarity matrix does not fit the dataset.
    #[error(
        "{path}: similarity matrix is {rows}x{cols} but the dataset has {n_queries} queries and {n_refs} references"
    )]
    MatrixDoesNotFit {
        /// The matrix file.
        path: PathBuf,
        /// Rows of the matrix.
        rows: usize,
        /// Columns of the matrix.
        cols: usize,
        /// Queries in the dataset.
        n_queries: usize,
        /// References in the dataset.
        n_refs: usize,
    },
    /// A CSV or JSON ground-truth file of the project's own format is malformed.
    #[error("{path}: line {line}: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The 1-based line.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// An image's file name carries no `@UTM_east@UTM_north@` coordinates.
    #[error(
        "{path}: the file name has no coordinates, expected @UTM_east@UTM_north@… (VPR-methods-evaluation's convention)"
    )]
    NoCoordinates {
        /// The image.
        path: PathBuf,
    },
    /// A radius or frame tolerance out of range.
    #[error("{path}: radius {radius} is not a finite number above 0 (a frame tolerance may be 0)")]
    BadRadius {
        /// The ground truth being made.
        path: PathBuf,
        /// The radius given.
        radius: f64,
    },
    /// One side has no positions.
    #[error("{path}: no positions of the {side}")]
    NoPositions {
        /// The ground truth being made.
        path: PathBuf,
        /// `queries` or `references`.
        side: &'static str,
    },
    /// Queries in metres and references in frames, or the other way round.
    #[error("{path}: queries and references give positions of different kinds (metres and frames)")]
    PositionKinds {
        /// The ground truth being made.
        path: PathBuf,
    },
    /// Split fractions or counts are invalid.
    #[error("invalid split: {reason}")]
    Split {
        /// What is wrong.
        reason: String,
    },
    /// A folder the toolkit must write into cannot be written (permissions, read-only mount).
    #[error("{path}: folder is read-only, cannot write into it: {reason}")]
    ReadOnly {
        /// The folder.
        path: PathBuf,
        /// Why, as the operating system or the check put it.
        reason: String,
    },
}

impl DataError {
    /// Wraps an I/O error with the path it happened on.
    pub fn io(path: impl Into<PathBuf>, source: io::Error) -> Self {
        Self::Io {
            path: path.into(),
            error: source,
        }
    }
}

/// The result type of this crate.
pub type Result<T, E = DataError> = std::result::Result<T, E>;
