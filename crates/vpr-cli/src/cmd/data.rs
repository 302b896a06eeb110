//! `vpr data check` and `vpr data fetch`.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, bail};
use clap::{Args, Subcommand};
use vpr_data::fetch::{FetchOutcome, fetch, verify};
use vpr_data::{Dataset, DatasetEntry, GroundTruth};

use crate::context::Context;
use crate::progress;

/// Dataset commands.
#[derive(Debug, Subcommand)]
pub enum DataCommand {
    /// Check datasets' layout, images and ground truth, and print their counts.
    Check(CheckArgs),
    /// Fill in missing datasets from the mirror or the manifest's URL, verifying checksums.
    Fetch(FetchArgs),
}

/// Arguments of `vpr data check`.
#[derive(Debug, Args)]
pub struct CheckArgs {
    /// Dataset names from the manifest, dataset folders, or ground-truth files (.npy, .csv);
    /// none: every pinned dataset in the manifest (user-supplied ones only by name).
    targets: Vec<String>,
}

/// Arguments of `vpr data fetch`.
#[derive(Debug, Args)]
pub struct FetchArgs {
    /// Dataset names from the manifest; none: every pinned dataset in the manifest
    /// (user-supplied ones only by name).
    names: Vec<String>,
    /// A folder of datasets in VPR-Bench's layout to copy from.
    #[arg(long, env = "VPR_DATA_MIRROR")]
    mirror: Option<PathBuf>,
}

/// Runs a dataset command.
pub fn run(ctx: &Context, command: DataCommand) -> Result<()> {
    match command {
        DataCommand::Check(args) => check(ctx, args),
        DataCommand::Fetch(args) => fetch_all(ctx, args),
    }
}

/// The pinned datasets, after saying which user-supplied ones are left out.
fn pinned_datasets<'a>(ctx: &Context, manifests: &'a vpr_data::Manifests) -> Vec<&'a DatasetEntry> {
    let (user, pinned): (Vec<&DatasetEntry>, Vec<&DatasetEntry>) = manifests
        .datasets()
        .iter()
        .partition(|d| d.is_user_supplied());
    if !user.is_empty() {
        let names: Vec<&str> = user.iter().map(|d| d.name.as_str()).collect();
        ctx.say(format!(
            "not included: {} user-supplied datasets ({}); name them, or run `vpr experiment check --experiment NAME`",
            names.len(),
            names.join(", ")
        ));
    }
    pinned
}

fn check(ctx: &Context, args: CheckArgs) -> Result<()> {
    let targets = if args.targets.is_empty() {
        let manifests = ctx.manifests()?;
        pinned_datasets(ctx, &manifests)
            .iter()
            .map(|d| d.name.clone())
            .collect()
    } else {
        args.targets
    };
    let mut failed = 0;
    for target in &targets {
        match check_one(ctx, target) {
            Ok(line) => println!("{line}"),
            Err(e) => {
                failed += 1;
                eprintln!("error: {e:#}");
            }
        }
    }
    if failed > 0 {
        bail!("{failed} of {} checks failed", targets.len());
    }
    Ok(())
}

/// Checks one target and returns its summary line.
fn check_one(ctx: &Context, target: &str) -> Result<String> {
    let path = Path::new(target);
    if path.is_file() {
        let gt = GroundTruth::read(path)?;
        return Ok(format!(
            "{}: ground truth of {} queries, {} without a true match, highest reference {}",
            path.display(),
            gt.n_queries(),
            gt.n_without_match(),
            gt.max_ref().map_or("none".into(), |r| r.to_string())
        ));
    }
    if path.is_dir() {
        return check_dataset(ctx, path, None);
    }
    let manifests = ctx.manifests()?;
    let entry = manifests.dataset(target).with_context(|| {
        format!("`{target}` is neither a file, a folder nor a dataset in the manifest")
    })?;
    let dir = ctx.data_root.join(&entry.folder);
    if !dir.is_dir() {
        if entry.is_user_supplied() {
            bail!(
                "dataset `{}` is not at {}: {}",
                entry.name,
                dir.display(),
                entry.how_to_get()
            );
        }
        bail!(
            "dataset `{}` is not at {} (run `vpr data fetch {}`)",
            entry.name,
            dir.display(),
            entry.name
        );
    }
    check_dataset(ctx, &dir, Some(entry))
}

fn check_dataset(ctx: &Context, dir: &Path, entry: Option<&DatasetEntry>) -> Result<String> {
    let verified = match entry {
        Some(entry) => Some(verify(entry, dir)?),
        None => None,
    };
    let ds = Dataset::open(dir)?;
    if let Some(e) = entry {
        let count = |found: usize, recorded: Option<usize>| recorded.is_none_or(|r| r == found);
        if !count(ds.n_queries(), e.n_queries) || !count(ds.n_refs(), e.n_refs) {
            let shown = |n: Option<usize>| n.map_or("any".to_owned(), |n| n.to_string());
            bail!(
                "{}: {} queries and {} references, but the manifest records {} and {}",
                dir.display(),
                ds.n_queries(),
                ds.n_refs(),
                shown(e.n_queries),
                shown(e.n_refs)
            );
        }
    }
    let bar = progress::bar((ds.n_queries() + ds.n_refs()) as u64, ds.name(), ctx.quiet);
    let stats = ds.verify_images(&|| bar.inc(1))?;
    bar.finish_and_clear();
    let size = if stats.min == stats.max {
        format!("{}x{}", stats.min.0, stats.min.1)
    } else {
        format!(
            "{}x{} to {}x{}",
            stats.min.0, stats.min.1, stats.max.0, stats.max.1
        )
    };
    let report = ds.bind_report();
    let clipped = if report.rows_clipped > 0 {
        format!(
            "; {} reference indices past the last reference ignored in {} rows",
            report.dropped_refs, report.rows_clipped
        )
    } else {
        String::new()
    };
    Ok(format!(
        "{}: {} queries, {} references, images {size}, ground truth ok ({} without a true match{clipped}){}",
        ds.name(),
        ds.n_queries(),
        ds.n_refs(),
        ds.ground_truth().n_without_match(),
        match verified {
            Some(true) => ", checksum ok",
            Some(false) => ", no pinned checksum (user-supplied)",
            None => "",
        }
    ))
}

fn fetch_all(ctx: &Context, args: FetchArgs) -> Result<()> {
    let manifests = ctx.manifests()?;
    let entries: Vec<&DatasetEntry> = if args.names.is_empty() {
        pinned_datasets(ctx, &manifests)
    } else {
        args.names
            .iter()
            .map(|n| manifests.dataset(n))
            .collect::<Result<_, _>>()?
    };
    for entry in entries {
        let outcome = fetch(entry, &ctx.data_root, args.mirror.as_deref())?;
        let how = match outcome {
            FetchOutcome::Present => "present and verified".to_owned(),
            FetchOutcome::PresentUnpinned => {
                "present (user-supplied, no pinned checksum to verify)".to_owned()
            }
            FetchOutcome::FromMirror(p) if entry.checksum.is_none() => {
                format!("copied from {} (no pinned checksum to verify)", p.display())
            }
            FetchOutcome::FromMirror(p) => format!("copied from {} and verified", p.display()),
            FetchOutcome::Downloaded(url) => format!("downloaded from {url} and verified"),
        };
        println!("{}: {how}", entry.name);
    }
    Ok(())
}
