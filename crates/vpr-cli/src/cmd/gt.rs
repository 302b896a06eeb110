//! `vpr gt`: ground truth made from where the images were taken, UTM coordinates in file names
//! (`from-utm`) or positions and frame numbers in CSV files (`from-csv`).

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use vpr_data::GroundTruth;
use vpr_data::dataset::{list_images, list_utm_images, query_dir, ref_dir};
use vpr_data::positions::{Positions, read_positions_csv, utm_of_files, within_radius};

use crate::context::Context;

/// Ground-truth commands.
#[derive(Debug, Subcommand)]
pub enum GtCommand {
    /// Ground truth of a dataset whose image names start `@UTM_east@UTM_north@` (the convention
    /// of VPR-methods-evaluation; `query`/`ref` or `queries`/`database` folders, each ordered
    /// by file name): each query's references within `--radius` metres.
    FromUtm(FromUtmArgs),
    /// Ground truth from CSV files of positions (`x`,`y` columns in metres) or frame numbers
    /// (a `frame` column), one file per side, row i being image i.
    FromCsv(FromCsvArgs),
}

/// Where and how the ground truth is written.
#[derive(Debug, Args)]
pub struct OutArgs {
    /// The file to write: `.npy` is VPR-Bench's pickled `ground_truth_new.npy` (what
    /// `np.load(path, allow_pickle=True)` and every command here read), `.csv` the project's CSV.
    #[arg(long)]
    out: PathBuf,
    /// Replace `--out` if it exists (by default an existing file is never replaced).
    #[arg(long)]
    force: bool,
}

/// Arguments of `vpr gt from-utm`.
#[derive(Debug, Args)]
pub struct FromUtmArgs {
    /// The dataset folder.
    #[arg(long)]
    dataset: PathBuf,
    /// Distance in metres within which a reference is a correct match (VPR-methods-evaluation's
    /// default is 25).
    #[arg(long, default_value_t = 25.0)]
    radius: f64,
    #[command(flatten)]
    out: OutArgs,
}

/// Arguments of `vpr gt from-csv`.
#[derive(Debug, Args)]
pub struct FromCsvArgs {
    /// The queries' positions or frames.
    #[arg(long)]
    queries: PathBuf,
    /// The references' positions or frames.
    #[arg(long)]
    refs: PathBuf,
    /// Metres (positions) or frames (frame numbers) within which a reference is correct.
    #[arg(long)]
    radius: f64,
    /// Check that the files have as many rows as this dataset has queries and references.
    #[arg(long)]
    dataset: Option<PathBuf>,
    #[command(flatten)]
    out: OutArgs,
}

/// Refuses a radius that is not a finite number above 0 (a frame tolerance may be 0), naming
/// the flag.
fn check_radius(radius: f64, frames: bool) -> Result<()> {
    if !(radius.is_finite() && (radius > 0.0 || frames && radius == 0.0)) {
        bail!("--radius {radius}: not a finite number above 0 (a frame tolerance may be 0)");
    }
    Ok(())
}

/// Runs a ground-truth command.
pub fn run(ctx: &Context, command: GtCommand) -> Result<()> {
    let (gt, out) = match command {
        GtCommand::FromUtm(args) => {
            check_radius(args.radius, false)?;
            let queries = list_utm_images(&query_dir(&args.dataset), "query")?;
            let refs = list_utm_images(&ref_dir(&args.dataset), "ref")?;
            let gt = within_radius(
                &args.out.out,
                &utm_of_files(&queries)?,
                &utm_of_files(&refs)?,
                args.radius,
            )?;
            (gt, args.out)
        }
        GtCommand::FromCsv(args) => {
            let queries = read_positions_csv(&args.queries)?;
            let refs = read_positions_csv(&args.refs)?;
            let frames = matches!(queries, Positions::Frames(_));
            if frames != matches!(refs, Positions::Frames(_)) {
                bail!(
                    "{} and {}: one gives positions in metres, the other frames",
                    args.queries.display(),
                    args.refs.display()
                );
            }
            check_radius(args.radius, frames)?;
            if let Some(dir) = &args.dataset {
                check_counts(
                    dir,
                    [(&args.queries, queries.len()), (&args.refs, refs.len())],
                )?;
            }
            super::refuse_input_as_output(&args.out.out, [&*args.queries, &*args.refs])?;
            let gt = within_radius(&args.out.out, &queries, &refs, args.radius)?;
            (gt, args.out)
        }
    };
    write(ctx, &gt, &out)
}

/// Checks that the two CSV files have one row per query and per reference of the dataset.
fn check_counts(dir: &Path, files: [(&PathBuf, usize); 2]) -> Result<()> {
    let sides = [
        ("query", list_images(&query_dir(dir), "query")?.len()),
        ("ref", list_images(&ref_dir(dir), "ref")?.len()),
    ];
    for ((path, rows), (side, images)) in files.into_iter().zip(sides) {
        if rows != images {
            bail!(
                "{}: {rows} positions but {} has {images} {side} images",
                path.display(),
                dir.display()
            );
        }
    }
    Ok(())
}

/// Writes the ground truth in the format its extension names, never over an existing file
/// unless forced, and says what it holds.
fn write(ctx: &Context, gt: &GroundTruth, out: &OutArgs) -> Result<()> {
    if out.out.exists() && !out.force {
        bail!(
            "{}: already exists; refusing to replace it (give --force to)",
            out.out.display()
        );
    }
    match out.out.extension().and_then(|e| e.to_str()) {
        Some("csv") => gt.write_csv(&out.out)?,
        Some("npy") => gt.write_vpr_bench(&out.out)?,
        _ => bail!(
            "{}: expected a .npy (VPR-Bench) or .csv file name",
            out.out.display()
        ),
    }
    let n = gt.n_queries();
    let matches: usize = (0..n).map(|q| gt.correct(q).len()).sum();
    ctx.say(format!(
        "wrote {}: {n} queries, {} without a correct reference, {:.1} correct references per query",
        out.out.display(),
        gt.n_without_match(),
        matches as f64 / n.max(1) as f64
    ));
    Ok(())
}
