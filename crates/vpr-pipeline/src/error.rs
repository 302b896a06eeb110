//! The error type of `vpr-pipeline`: the lower crates' errors, and the context a stage adds (which
//! technique, which dataset, which manifest) as structured fields.

use std::path::PathBuf;

use vpr_classifier::ClassifierError;
use vpr_data::DataError;
use vpr_descriptors::DescriptorError;
use vpr_eval::EvalError;
use vpr_labels::LabelError;
use vpr_localize::LocalizeError;
use vpr_project::ProjectError;

/// Everything that can go wrong while running the stages of the pipeline.
///
/// Context variants hold the error they wrap in a field named `error`, shown in their message and
/// not returned as a source, so that a caller printing the whole chain prints each part once.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Reading data failed.
    #[error(transparent)]
    Data(#[from] DataError),
    /// A manifest, a fetch or the artifact store failed.
    #[error(transparent)]
    Project(#[from] ProjectError),
    /// A technique failed.
    #[error(transparent)]
    Descriptor(#[from] DescriptorError),
    /// The classifier failed.
    #[error(transparent)]
    Classifier(#[from] ClassifierError),
    /// Labelling failed.
    #[error(transparent)]
    Labels(#[from] LabelError),
    /// Evaluating failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// Building or reading a database failed.
    #[error(transparent)]
    Localize(#[from] LocalizeError),
    /// Something about one technique.
    #[error("technique `{technique}`: {error}")]
    Technique {
        /// The technique's manifest name.
        technique: String,
        /// What went wrong.
        error: Box<PipelineError>,
    },
    /// A technique's parameters, from its manifest entry (and `--set` overrides), are wrong.
    #[error("{}: entry `{entry}`{}: {error}", .manifest.display(), if *.overridden { " with --set" } else { "" })]
    Params {
        /// The manifest file of the entry.
        manifest: PathBuf,
        /// The entry's name.
        entry: String,
        /// Whether overrides were applied.
        overridden: bool,
        /// What is wrong.
        error: Box<PipelineError>,
    },
    /// The parameters do not deserialise into the technique's parameter type.
    #[error("technique `{technique}`: invalid parameters: {reason}")]
    InvalidParams {
        /// The technique.
        technique: String,
        /// The deserialiser's message.
        reason: String,
    },
    /// A technique was asked of a set it is not in (an experiment's techniques are its base,
    /// features and candidates).
    #[error("technique `{technique}` is not one of those built")]
    NotBuilt {
        /// The technique.
        technique: String,
    },
    /// A file a technique needs is absent.
    #[error("technique `{technique}`: {what} {} is missing: {how}", .path.display())]
    MissingFile {
        /// The technique.
        technique: String,
        /// What the file is.
        what: String,
        /// Where it must be.
        path: PathBuf,
        /// How to get it.
        how: String,
    },
    /// A VPR-Bench import was asked for what only a technique that describes images has.
    #[error(
        "technique `{technique}` is a VPR-Bench import: it holds scores of VPR-Bench's own queries and cannot describe images"
    )]
    Precomputed {
        /// The technique.
        technique: String,
    },
    /// A technique that learns has no training images.
    #[error(
        "this technique learns from training images: use it in an experiment, or with `vpr similarity --dataset DIR` (which learns from DIR's references)"
    )]
    NoTraining,
    /// A technique built from kept state only ([`crate::Training::KeptOnly`]) lacks a part.
    #[error(
        "technique `{technique}`: its {what} is not in the artifact store, and a shard never learns: fit it once before the shards (`vpr describe --fit-only`, same dataset, technique and --set), in the store the shards share"
    )]
    NotLearned {
        /// The technique.
        technique: String,
        /// The part it lacks.
        what: &'static str,
    },
    /// A shard argument is not `i/n` with `0 <= i < n`.
    #[error("shard `{text}`: {reason}")]
    BadShard {
        /// The argument as given.
        text: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A shard's record disagrees with the shards beside it (or with the run that would add
    /// to them): they were not made by one technique on one dataset side.
    #[error("{}: {what} differs from {other}: {found} against {expected}", .path.display())]
    ShardMismatch {
        /// The record that disagrees.
        path: PathBuf,
        /// What it disagrees on.
        what: String,
        /// Its value.
        found: String,
        /// The record (or run) it is compared with.
        other: String,
        /// That one's value.
        expected: String,
    },
    /// A shards folder holds no shard record.
    #[error("{}: holds no shard record (shard-IIIII-of-NNNNN.json): nothing to merge", .dir.display())]
    NoShards {
        /// The shards folder.
        dir: PathBuf,
    },
    /// A shards folder is not complete: some shards are not described (yet).
    #[error(
        "{}: shard{} {} of {count} not described (not run yet, still running, or failed)",
        .dir.display(),
        if .missing.len() == 1 { "" } else { "s" },
        .missing.iter().map(|i| i.to_string()).collect::<Vec<_>>().join(", ")
    )]
    ShardsMissing {
        /// The shards folder.
        dir: PathBuf,
        /// The indices of the shards not there.
        missing: Vec<usize>,
        /// How many shards there are.
        count: usize,
    },
    /// An experiment has no combined dataset, so nothing to learn or fit on.
    #[error("experiment `{experiment}` has no combined dataset to learn from")]
    NoCombinedDataset {
        /// The experiment.
        experiment: String,
    },
    /// An experiment's sequence method has bad parameters.
    #[error("experiment `{experiment}`: {error}")]
    Sequence {
        /// The experiment.
        experiment: String,
        /// What is wrong.
        error: vpr_sequence::SequenceError,
    },
    /// Learning a technique's state failed.
    #[error("technique `{technique}`: {what}: {error}")]
    Learning {
        /// The technique.
        technique: String,
        /// What was learned (`vocabulary`, `pca-whitening`).
        what: &'static str,
        /// What went wrong.
        error: Box<PipelineError>,
    },
    /// A manifest dataset cannot be opened.
    #[error("dataset `{dataset}` ({how}): {error}")]
    Dataset {
        /// The dataset's name.
        dataset: String,
        /// How to get it.
        how: String,
        /// What went wrong.
        error: Box<PipelineError>,
    },
    /// No model of the experiment is stored.
    #[error(
        "no trained model of experiment `{experiment}` with seed {seed} for these datasets at {} (run `vpr train --experiment {given}`, with `--seeds` as given here)",
        .path.display()
    )]
    NoModel {
        /// The experiment.
        experiment: String,
        /// The seed the model would be trained with.
        seed: u64,
        /// Where the model would be.
        path: PathBuf,
        /// The experiment as the user named it.
        given: String,
    },
    /// No predictions of the experiment on a dataset are stored.
    #[error(
        "no predictions of experiment `{experiment}` on dataset `{dataset}` (run `vpr predict --experiment {given}`)"
    )]
    NoPredictions {
        /// The experiment.
        experiment: String,
        /// The dataset.
        dataset: String,
        /// The experiment as the user named it.
        given: String,
    },
    /// A stored file's content is wrong.
    #[error("{}: {reason}", .path.display())]
    Stored {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Arrays of different widths were stacked.
    #[error("{what}: {reason}")]
    Shape {
        /// What was stacked.
        what: &'static str,
        /// The shape error.
        reason: String,
    },
    /// Writing JSON failed.
    #[error("cannot serialise {what}: {reason}")]
    Json {
        /// What was serialised.
        what: &'static str,
        /// The serialiser's message.
        reason: String,
    },
    /// A database cannot be built from this experiment.
    #[error("{reason}")]
    Database {
        /// What is wrong.
        reason: String,
    },
    /// A database needs something its manifests lack.
    #[error("database {}: needs {what}: {error}", .db.display())]
    DatabaseNeeds {
        /// The database folder.
        db: PathBuf,
        /// What it needs (`technique `x``, its experiment).
        what: String,
        /// Why it cannot have it.
        error: Box<PipelineError>,
    },
}

/// The pipeline's result type.
pub type Result<T, E = PipelineError> = std::result::Result<T, E>;

impl PipelineError {
    /// This error, about technique `technique`.
    pub fn in_technique(self, technique: &str) -> Self {
        PipelineError::Technique {
            technique: technique.to_owned(),
            error: Box::new(self),
        }
    }
}
