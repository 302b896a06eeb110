//! `vpr import vpr-bench`: VPR-Bench's precomputed matches as a similarity matrix.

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
    let ImportCommand::VprBench(args) = command;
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
