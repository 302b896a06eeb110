//! `vpr recall`: Recall@1/5/10 of one similarity matrix or of several fused by multi-process
//! fusion.

use std::path::PathBuf;

use anyhow::{Context as _, Result};
use clap::Args;
use vpr_data::Dataset;

use crate::context::Context;

/// Arguments of `vpr recall`.
#[derive(Debug, Args)]
pub struct RecallArgs {
    /// The dataset folder whose ground truth scores the matrix.
    #[arg(long)]
    dataset: PathBuf,
    /// A query×reference similarity matrix (.npy); several are fused (min–max normalised sum).
    #[arg(long = "similarity", required = true)]
    similarities: Vec<PathBuf>,
    /// Print `{"recall@1": …, "recall@5": …, "recall@10": …, "queries": …}`.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    gaps: super::GapsArg,
}

/// Runs `vpr recall`.
pub fn run(_ctx: &Context, args: RecallArgs) -> Result<()> {
    let ds = Dataset::open_with(&args.dataset, args.gaps.gaps())?;
    let matrices = super::read_matrices(&ds, &args.similarities)?;
    let views: Vec<_> = matrices.iter().map(|m| m.view()).collect();
    let fused;
    let scores = if let [only] = views.as_slice() {
        *only
    } else {
        fused = vpr_fusion::fuse(&views).context("cannot fuse the similarity matrices")?;
        fused.view()
    };
    let summary = vpr_eval::summary(scores, ds.ground_truth())?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "{}: Recall@1 {:.4}, Recall@5 {:.4}, Recall@10 {:.4} over {} queries",
            ds.name(),
            summary.r1,
            summary.r5,
            summary.r10,
            summary.queries
        );
    }
    Ok(())
}
