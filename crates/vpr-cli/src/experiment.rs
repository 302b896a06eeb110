//! The arguments every experiment command takes, and opening the experiment they name.

use std::path::PathBuf;

use anyhow::Result;
use vpr_pipeline::Pipeline;
use vpr_project::Experiment;

use crate::context::Context;

/// The arguments every experiment command takes.
#[derive(Debug, clap::Args)]
pub struct ExperimentArgs {
    /// The experiment: a name under data-manifests/experiments/ or a path to its TOML.
    #[arg(long)]
    pub experiment: String,
    /// VPR-Bench's files, for techniques of kind `vpr-bench-precomputed` (default: VPR-Bench's
    /// archive unpacked in the cache by `vpr data source vpr-bench`).
    #[arg(long = "vpr-bench-dir", env = "VPR_BENCH_DIR")]
    pub vpr_bench: Option<PathBuf>,
}

/// How many classifiers `vpr train` trains and `vpr evaluate` reports, as both take it.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct SeedsArgs {
    /// Classifiers trained with this many consecutive seeds from the experiment's own: the
    /// first is the deployed model (`ours`), all of them give ours' mean ± sd. `vpr train` and
    /// `vpr evaluate` must be given the same number.
    #[arg(long, value_name = "K", default_value_t = 5, value_parser = clap::value_parser!(u16).range(1..=100))]
    pub seeds: u16,
}

impl ExperimentArgs {
    /// The folder of VPR-Bench's files.
    pub fn vpr_bench_dir(&self, ctx: &Context) -> PathBuf {
        ctx.vpr_bench_dir(self.vpr_bench.as_deref())
    }

    /// The pipeline these arguments run on.
    pub fn pipeline(&self, ctx: &Context) -> Pipeline {
        ctx.pipeline(self.vpr_bench.as_deref())
    }

    /// Reads and validates the experiment, its classifier settings included.
    pub fn read(&self, ctx: &Context) -> Result<Experiment> {
        Ok(ctx.manifests()?.experiment(&self.experiment)?)
    }
}
