//! The toolkit's pipeline as a library: techniques built from their manifest entries (learned
//! state included), descriptors and similarity matrices kept in the artifact store, and an
//! experiment's stages — labels, the classifier's data, predictions, Table II, costs and the
//! reference database of the online path.
//!
//! A [`Pipeline`] knows where the data, the store and VPR-Bench's files are; an
//! [`ExperimentRun`] opens an experiment's datasets and builds its techniques once, and every
//! stage asks it for what it needs. Each stage reads what the store holds and computes only what
//! it lacks, so a rerun computes nothing again. The `vpr` binary parses arguments and prints;
//! everything it computes is here, except training, which links libtorch and so lives in
//! `vpr-train`.
//!
//! # Example
//!
//! A similarity matrix of SAD on a three-place dataset, computed once and then found in the
//! store:
//!
//! ```
//! use vpr_data::GroundTruth;
//! use vpr_project::{ArtifactStore, TechniqueEntry, TechniqueKind};
//! use vpr_pipeline::{Pipeline, StageDataset, Training};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let dir = tempfile::tempdir()?;
//! let data = dir.path().join("places");
//! for side in ["query", "ref"] {
//!     std::fs::create_dir_all(data.join(side))?;
//!     for i in 0..3u8 {
//!         let image = image::GrayImage::from_fn(64, 48, |x, y| {
//!             image::Luma([((x * 7 + y * 3) as u8).wrapping_mul(i + 1)])
//!         });
//!         image.save(data.join(side).join(format!("{i}.png")))?;
//!     }
//! }
//! GroundTruth::from_rows("gt", vec![vec![0], vec![1], vec![2]])
//!     .write_csv(&data.join("ground_truth.csv"))?;
//!
//! let pipeline = Pipeline::new(dir.path(), ArtifactStore::new(dir.path().join("store")), "vpr-bench");
//! let sad = TechniqueEntry {
//!     name: "sad".into(),
//!     kind: TechniqueKind::Sad,
//!     description: String::new(),
//!     obtain: None,
//!     params: toml::toml! { width = 32
//!                           height = 24 },
//!     manifest: "techniques.toml".into(),
//! };
//! let places = StageDataset::open(&data, vpr_data::Gaps::Refuse)?;
//! let built = pipeline.build(&sad, &toml::Table::new(), &Training::None)?;
//! let m = pipeline.similarity(&places, "sad", &built)?;
//! assert_eq!(m.dim(), (3, 3));
//! // Every query is most similar to its own place.
//! for q in 0..3 {
//!     let best = (0..3).max_by(|&a, &b| m[[q, a]].total_cmp(&m[[q, b]])).unwrap();
//!     assert_eq!(best, q);
//! }
//! // The second time the matrix comes from the store.
//! assert_eq!(pipeline.similarity(&places, "sad", &built)?, m);
//! # Ok(())
//! # }
//! ```

mod cost;
mod database;
mod error;
mod evaluation;
mod examples;
mod experiment;
mod labels;
mod learned;
mod observer;
pub mod shard;
mod stage;
mod technique;

use std::path::{Path, PathBuf};

use vpr_project::ArtifactStore;

pub use cost::classifier_ms;
pub use error::{PipelineError, Result};
pub use evaluation::{Choices, Model, best_average_pair, choose};
pub use examples::{EXAMPLES_PER_DATASET, StrategyScores};
pub use experiment::{DatasetData, ExperimentRun, OpenDataset, best_correct, pca_rows};
pub use learned::Training;
pub use observer::{Observer, Progress, Silent};
pub use stage::{Side, StageDataset};
pub use technique::{Built, Techniques, build_alone, entry_spec, name_onnx_runtime, needed_files};

/// Where the pipeline reads and writes, and whom it tells what it does.
pub struct Pipeline {
    data_root: PathBuf,
    store: ArtifactStore,
    vpr_bench_dir: PathBuf,
    observer: Box<dyn Observer>,
}

impl Pipeline {
    /// A pipeline on the datasets under `data_root` (where manifest datasets' folders lie), the
    /// artifact `store`, and VPR-Bench's files in `vpr_bench_dir` (for techniques of kind
    /// `vpr-bench-precomputed`); it reports to [`Silent`] until [`Pipeline::with_observer`].
    pub fn new(
        data_root: impl Into<PathBuf>,
        store: ArtifactStore,
        vpr_bench_dir: impl Into<PathBuf>,
    ) -> Self {
        Pipeline {
            data_root: data_root.into(),
            store,
            vpr_bench_dir: vpr_bench_dir.into(),
            observer: Box::new(Silent),
        }
    }

    /// This pipeline, reporting progress and summary lines to `observer`.
    pub fn with_observer(mut self, observer: impl Observer + 'static) -> Self {
        self.observer = Box::new(observer);
        self
    }

    /// The folder under which manifest datasets lie.
    pub fn data_root(&self) -> &Path {
        &self.data_root
    }

    /// The artifact store.
    pub fn store(&self) -> &ArtifactStore {
        &self.store
    }

    /// VPR-Bench's files.
    pub fn vpr_bench_dir(&self) -> &Path {
        &self.vpr_bench_dir
    }

    /// Whom the pipeline reports to.
    pub fn observer(&self) -> &dyn Observer {
        self.observer.as_ref()
    }

    /// Tells the observer a summary line.
    pub(crate) fn say(&self, line: String) {
        self.observer.say(&line);
    }
}
