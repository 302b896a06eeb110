//! The error type of `vpr-train`.

use vpr_classifier::ClassifierError;
use vpr_pipeline::PipelineError;
use vpr_project::ProjectError;

/// What can go wrong while training.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The classifier's inputs or settings are unusable.
    #[error(transparent)]
    Classifier(#[from] ClassifierError),
    /// The experiment's data could not be assembled (boxed: the pipeline's errors carry much
    /// context, and training's results should stay small).
    #[error(transparent)]
    Pipeline(Box<PipelineError>),
    /// The artifact store could not be written.
    #[error(transparent)]
    Project(#[from] ProjectError),
    /// libtorch reported an error while training.
    #[error("training failed: {reason}")]
    Torch {
        /// libtorch's message.
        reason: String,
    },
}

impl From<PipelineError> for TrainError {
    fn from(e: PipelineError) -> Self {
        TrainError::Pipeline(Box::new(e))
    }
}

/// The result type of this crate.
pub type Result<T, E = TrainError> = std::result::Result<T, E>;
