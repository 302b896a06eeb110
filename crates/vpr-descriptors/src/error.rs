//! The error type of `vpr-descriptors`.

/// What can go wrong while describing images or scoring them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DescriptorError {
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
}

/// The result type of this crate.
pub type Result<T, E = DescriptorError> = std::result::Result<T, E>;
