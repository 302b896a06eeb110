//! `vpr similarity`: a technique's query×reference similarity matrix on a dataset, reusing
//! cached descriptors.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use vpr_data::npy;
use vpr_pipeline::Training;

use crate::context::Context;

/// Arguments of `vpr similarity`.
#[derive(Debug, Args)]
pub struct SimilarityArgs {
    /// The dataset folder.
    #[arg(long)]
    dataset: PathBuf,
    /// The technique's name in the manifests (`sad`, `hog`, `cohog`, `resnet-s2`…).
    #[arg(long)]
    technique: String,
    /// Override a parameter of the technique: `--set size=128`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Where to write the matrix (.npy, f32).
    #[arg(long)]
    out: PathBuf,
    /// VPR-Bench's files, for techniques of kind `vpr-bench-precomputed` (default: VPR-Bench's
    /// archive unpacked in the cache by `vpr data source vpr-bench`).
    #[arg(long = "vpr-bench-dir", env = "VPR_BENCH_DIR")]
    vpr_bench: Option<PathBuf>,
    #[command(flatten)]
    gaps: super::GapsArg,
}

/// Runs `vpr similarity`.
pub fn run(ctx: &Context, args: SimilarityArgs) -> Result<()> {
    let manifests = ctx.manifests()?;
    let entry = manifests.technique(&args.technique)?;
    let overrides = super::parse_overrides(&args.sets)?;
    let pipeline = ctx.pipeline(args.vpr_bench.as_deref());
    let sd = pipeline.open_dataset_dir(&args.dataset, args.gaps.gaps())?;
    let ground_truth = sd.ds.ground_truth().path().to_owned();
    let images = sd.ds.queries().iter().chain(sd.ds.refs());
    super::refuse_input_as_output(
        &args.out,
        images.map(|p| p.as_path()).chain([ground_truth.as_path()]),
    )?;
    // Outside an experiment a learned technique learns from the dataset's references.
    let built = pipeline.build(entry, &overrides, &Training::Dataset(&sd))?;
    // Overridden parameters change the fingerprint, so they get artifacts of their own.
    let m = pipeline.similarity(&sd, &entry.name, &built)?;
    npy::write_array(&args.out, &m)?;
    ctx.say(format!(
        "wrote the {}x{} {} similarity matrix of {} to {}",
        m.nrows(),
        m.ncols(),
        entry.name,
        sd.ds.name(),
        args.out.display()
    ));
    Ok(())
}
