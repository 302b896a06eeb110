//! `vpr import`: other tools' outputs as similarity matrices: VPR-Bench's precomputed matches
//! and hloc's global descriptors.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};
use vpr_data::{Dataset, npy, read_precomputed};

use crate::context::Context;

/// Import commands.
#[derive(Debug, Subcommand)]
pub enum ImportCommand {
    /// The similarity matrix of a VPR-Bench `precomputed_data_corrected.npy`, as f32 .npy.
    VprBench(VprBenchArgs),
    /// A dataset's similarity matrix from an hloc global-features file (`global-feats-*.h5`,
    /// images named relative to the dataset's folder): the dot product of query and reference
    /// descriptors, as hloc's `pairs_from_retrieval` ranks them.
    Hloc(HlocArgs),
}

/// Arguments of `vpr import hloc`.
#[derive(Debug, Args)]
pub struct HlocArgs {
    /// The features file.
    input: PathBuf,
    /// The dataset whose queries and references the file describes.
    #[arg(long)]
    dataset: PathBuf,
    /// Where to write the query×reference matrix (.npy, f32).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    gaps: super::GapsArg,
}

/// Arguments of `vpr import vpr-bench`.
#[derive(Debug, Args)]
pub struct VprBenchArgs {
    /// The precomputed file.
    input: PathBuf,
    /// Where to write the query×reference matrix.
    #[arg(long)]
    out: PathBuf,
    /// Check that the matrix fits this dataset's query and reference counts.
    #[arg(long)]
    dataset: Option<PathBuf>,
    #[command(flatten)]
    gaps: super::GapsArg,
}

/// Runs an import command.
pub fn run(ctx: &Context, command: ImportCommand) -> Result<()> {
    match command {
        ImportCommand::VprBench(args) => vpr_bench(ctx, args),
        ImportCommand::Hloc(args) => hloc(ctx, args),
    }
}

/// `vpr import hloc`, in a `vpr` built without HDF5.
#[cfg(not(feature = "hdf5"))]
fn hloc(_ctx: &Context, _args: HlocArgs) -> Result<()> {
    anyhow::bail!("this vpr was built without the hdf5 feature, which hloc's files need")
}

/// `vpr import hloc`.
#[cfg(feature = "hdf5")]
fn hloc(ctx: &Context, args: HlocArgs) -> Result<()> {
    super::refuse_input_as_output(&args.out, [args.input.as_path()])?;
    let ds = Dataset::open_with(&args.dataset, args.gaps.gaps())?;
    let features = vpr_data::hloc::read_global_features(&args.input)?;
    let (query_names, ref_names) = vpr_data::hloc::image_names(&ds)?;
    let queries = features.rows_of(&args.input, &query_names)?;
    let refs = features.rows_of(&args.input, &ref_names)?;
    let m = vpr_descriptors::matching::similarity_dot("hloc", queries.view(), refs.view())?;
    npy::write_array(&args.out, &m)?;
    ctx.say(format!(
        "wrote the {}x{} similarity matrix of {}'s {}-value descriptors to {}",
        m.nrows(),
        m.ncols(),
        args.input.display(),
        features.descriptors.ncols(),
        args.out.display()
    ));
    Ok(())
}

/// `vpr import vpr-bench`.
fn vpr_bench(ctx: &Context, args: VprBenchArgs) -> Result<()> {
    super::refuse_input_as_output(&args.out, [args.input.as_path()])?;
    let pre = read_precomputed(&args.input)?;
    let (rows, cols) = pre.similarity.dim();
    if let Some(dir) = &args.dataset {
        Dataset::open_with(dir, args.gaps.gaps())?.check_matrix(&args.input, rows, cols)?;
    }
    npy::write_array(&args.out, &pre.similarity)?;
    ctx.say(format!(
        "wrote the {rows}x{cols} similarity matrix of {} to {}",
        args.input.display(),
        args.out.display()
    ));
    Ok(())
}
