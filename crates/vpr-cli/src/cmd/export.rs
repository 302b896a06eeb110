//! `vpr export hloc`: a technique's descriptors of a dataset as an hloc global-features file,
//! so that hloc's `pairs_from_retrieval` can retrieve with the toolkit's techniques.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
#[cfg(feature = "hdf5")]
use ndarray::{Array2, Axis, concatenate};
#[cfg(feature = "hdf5")]
use vpr_pipeline::{Side, Training};

use crate::context::Context;

/// Export commands.
#[derive(Debug, Subcommand)]
pub enum ExportCommand {
    /// A technique's descriptors of a dataset's queries and references as hloc's
    /// `global-feats-*.h5` (images named relative to the dataset's folder), L2-normalised so
    /// that hloc's dot product is the technique's cosine similarity.
    Hloc(HlocArgs),
}

/// Arguments of `vpr export hloc`.
#[derive(Debug, Args)]
pub struct HlocArgs {
    /// The dataset folder.
    #[arg(long)]
    dataset: PathBuf,
    /// The technique's name in the manifests; it must score by the cosine of its descriptors
    /// (not CoHOG or SAD, which match in their own ways).
    #[arg(long)]
    technique: String,
    /// Override a parameter of the technique: `--set size=128`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Where to write the features (.h5).
    #[arg(long)]
    out: PathBuf,
    /// Store float16, as hloc's `--as_half`.
    #[arg(long)]
    half: bool,
    #[command(flatten)]
    gaps: super::GapsArg,
}

/// The largest difference between hloc's dot product of the exported rows and the technique's
/// own similarity that still counts as the same ranking (cosines lie in [-1, 1]; the two are
/// summed in different orders).
#[cfg(feature = "hdf5")]
const TOLERANCE: f32 = 1e-4;

/// Runs an export command, in a `vpr` built without HDF5.
#[cfg(not(feature = "hdf5"))]
pub fn run(_ctx: &Context, _command: ExportCommand) -> Result<()> {
    bail!("this vpr was built without the hdf5 feature, which hloc's files need")
}

/// Runs an export command.
#[cfg(feature = "hdf5")]
pub fn run(ctx: &Context, command: ExportCommand) -> Result<()> {
    let ExportCommand::Hloc(args) = command;
    let manifests = ctx.manifests()?;
    let entry = manifests.technique(&args.technique)?;
    let overrides = super::parse_overrides(&args.sets)?;
    let pipeline = ctx.pipeline(None);
    let sd = pipeline.open_dataset_dir(&args.dataset, args.gaps.gaps())?;
    let images = sd.ds.queries().iter().chain(sd.ds.refs());
    super::refuse_input_as_output(&args.out, images.map(|p| p.as_path()))?;
    let (query_names, ref_names) = vpr_data::hloc::image_names(&sd.ds)?;
    let built = pipeline.build(entry, &overrides, &Training::Dataset(&sd))?;
    let queries = normalised(pipeline.descriptors(&sd, &entry.name, &built, Side::Query)?);
    let refs = normalised(pipeline.descriptors(&sd, &entry.name, &built, Side::Ref)?);
    // hloc ranks by the dot product; refuse a technique whose own similarity is something else.
    let own = pipeline.similarity(&sd, &entry.name, &built)?;
    let dot = vpr_descriptors::matching::similarity_dot("hloc", queries.view(), refs.view())?;
    // A NaN difference must count as the worst, which `f32::max` would pass over.
    let worst =
        (&own - &dot).iter().fold(
            0.0f32,
            |m, d| if d.is_nan() { f32::NAN } else { m.max(d.abs()) },
        );
    if worst.is_nan() || worst > TOLERANCE {
        bail!(
            "{}: does not score by the cosine of its descriptors (its similarity differs from their \
             dot product by up to {worst}), so hloc would rank differently; use `vpr similarity` \
             for its matrix",
            entry.name
        );
    }
    let names: Vec<String> = query_names.into_iter().chain(ref_names).collect();
    let rows = concatenate(Axis(0), &[queries.view(), refs.view()])?;
    vpr_data::hloc::write_global_features(&args.out, &names, rows.view(), args.half)?;
    ctx.say(format!(
        "wrote {} {}-value {} descriptors of {} to {}",
        names.len(),
        rows.ncols(),
        entry.name,
        sd.ds.name(),
        args.out.display()
    ));
    Ok(())
}

/// Each row divided by its L2 norm (a zero row stays zero).
#[cfg(feature = "hdf5")]
fn normalised(mut rows: Array2<f32>) -> Array2<f32> {
    for mut row in rows.rows_mut() {
        let norm = row.dot(&row).sqrt();
        if norm > 0.0 {
            row /= norm;
        }
    }
    rows
}
