//! The error type of `vpr-descriptors`.

/// What can go wrong while describing images or scoring them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DescriptorError {
    /// The caller's loading of image `index` failed; [`describe_all`](crate::describe_all) and
    /// [`describe_blocks`](crate::describe_blocks) return the caller's own error in its place.
    #[error("image {index} could not be loaded")]
    Load {
        /// The image's index among those being described.
        index: usize,
    },
    /// A technique parameter is out of range or unknown.
    #[error("technique `{technique}`: parameter `{param}`: {reason}")]
    Param {
        /// The technique.
        technique: &'static str,
        /// The parameter.
        param: String,
        /// What is wrong with its value.
        reason: String,
    },
    /// An image the technique cannot describe (for example of zero size).
    #[error("technique `{technique}`: cannot describe a {width}x{height} image: {reason}")]
    Image {
        /// The technique.
        technique: &'static str,
        /// The image's width.
        width: u32,
        /// The image's height.
        height: u32,
        /// Why not.
        reason: String,
    },
    /// A matrix too large to allocate.
    #[error("technique `{technique}`: a {rows}x{cols} matrix of f32 is too large to allocate")]
    TooLarge {
        /// The technique.
        technique: &'static str,
        /// Rows asked for.
        rows: usize,
        /// Columns asked for.
        cols: usize,
    },
    /// Descriptor rows of the wrong length for this technique.
    #[error("technique `{technique}`: descriptors have {found} values, expected {expected}")]
    Dim {
        /// The technique.
        technique: &'static str,
        /// The length found.
        found: usize,
        /// The length the technique produces.
        expected: usize,
    },
    /// An ONNX model that cannot be used: missing, unreadable, corrupt or refused by ONNX
    /// Runtime.
    #[error("onnx model {}: {reason}", .path.display())]
    OnnxModel {
        /// The model file.
        path: std::path::PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// An ONNX model whose sha256 differs from the one its parameters name.
    #[error("onnx model {}: sha256 is {found}, expected {expected}", .path.display())]
    OnnxChecksum {
        /// The model file.
        path: std::path::PathBuf,
        /// The sha256 the parameters name.
        expected: String,
        /// The file's sha256.
        found: String,
    },
    /// A tensor name that is not in the ONNX model's graph.
    #[error(
        "onnx model {}: no {what} named `{name}`; nearest: {}",
        .path.display(),
        .nearest.join(", ")
    )]
    OnnxTensorNotFound {
        /// The model file.
        path: std::path::PathBuf,
        /// What was looked for (`input`, `tensor`).
        what: &'static str,
        /// The name asked for.
        name: String,
        /// The model's names closest to it (by edit distance), best first.
        nearest: Vec<String>,
    },
    /// An input tensor whose shape does not fit the parameters.
    #[error(
        "onnx model {}: input `{name}` has shape {model:?} (-1 = any), the parameters give {configured:?}",
        .path.display()
    )]
    OnnxInputShape {
        /// The model file.
        path: std::path::PathBuf,
        /// The input's name.
        name: String,
        /// The input's shape as the model declares it.
        model: Vec<i64>,
        /// The shape the parameters produce.
        configured: Vec<i64>,
    },
    /// ONNX Runtime failed while running a model.
    #[error("onnx model {}: inference failed: {reason}", .path.display())]
    OnnxInference {
        /// The model file.
        path: std::path::PathBuf,
        /// ONNX Runtime's message.
        reason: String,
    },
    /// Learned state (a vocabulary, a PCA) that cannot be learned or used.
    #[error("{what}: {reason}")]
    Training {
        /// What was being learned or used (`k-means`, `vocabulary`, `pca-whitening`…).
        what: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The ONNX Runtime library cannot be found or loaded.
    #[error("onnx runtime: {reason}")]
    OnnxRuntime {
        /// Why, and what to do about it.
        reason: String,
    },
}

/// The result type of this crate.
pub type Result<T, E = DescriptorError> = std::result::Result<T, E>;
