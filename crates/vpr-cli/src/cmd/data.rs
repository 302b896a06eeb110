//! `vpr data check` and `vpr data fetch`.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, bail};
use clap::{Args, Subcommand};
use vpr_data::dataset::ImageStats;
use vpr_data::{Dataset, GroundTruth};
use vpr_project::fetch::{FetchOutcome, FetchPlan, From, check_checksum, fetch};
use vpr_project::{DatasetEntry, SourceEntry};

use crate::context::Context;
use crate::progress;

/// Dataset commands.
#[derive(Debug, Subcommand)]
pub enum DataCommand {
    /// Check datasets' layout, images and ground truth, and print their counts.
    Check(CheckArgs),
    /// Fill in missing datasets from the mirror, or derive them from their public sources,
    /// verifying their content checksums.
    Fetch(FetchArgs),
    /// Download and unpack public sources (`[[source]]` tables) into the cache; print where.
    Source(SourceArgs),
}

/// Arguments of `vpr data check`.
#[derive(Debug, Args)]
pub struct CheckArgs {
    /// Dataset names from the manifest, dataset folders, or ground-truth files (.npy, .csv);
    /// none: every pinned dataset in the manifest (user-supplied ones only by name).
    targets: Vec<String>,
    /// Check the datasets of this experiment (a name or a path to its TOML) instead.
    #[arg(long, conflicts_with = "targets")]
    experiment: Option<String>,
    /// For dataset folders given by path (a manifest dataset says so with `allow_gaps`).
    #[command(flatten)]
    gaps: super::GapsArg,
}

/// Arguments of `vpr data fetch`.
#[derive(Debug, Args)]
pub struct FetchArgs {
    /// Dataset names from the manifest; none: every pinned dataset in the manifest
    /// (user-supplied ones only by name).
    names: Vec<String>,
    /// Fetch the datasets of this experiment (a name or a path to its TOML) instead.
    #[arg(long, conflicts_with = "names")]
    experiment: Option<String>,
    /// A folder of datasets in VPR-Bench's layout to copy from.
    #[arg(long, env = "VPR_DATA_MIRROR")]
    mirror: Option<PathBuf>,
    /// Which way a missing dataset may come: the mirror, else its recipe, else its url (`any`);
    /// the mirror only; or its recipe from the public sources only (`upstream`).
    #[arg(long, value_enum, default_value_t = FromArg::Any)]
    from: FromArg,
}

/// `vpr data fetch --from`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum FromArg {
    /// The mirror, else the recipe, else the url.
    Any,
    /// The mirror only.
    Mirror,
    /// The recipe only, from the public sources (`VPR_UPSTREAM_MIRROR` serves their archives).
    Upstream,
}

/// Arguments of `vpr data source`.
#[derive(Debug, Args)]
pub struct SourceArgs {
    /// Source names from the manifest; none: every source.
    names: Vec<String>,
}

/// Runs a dataset command.
pub fn run(ctx: &Context, command: DataCommand) -> Result<()> {
    match command {
        DataCommand::Check(args) => check(ctx, args),
        DataCommand::Fetch(args) => fetch_all(ctx, args),
        DataCommand::Source(args) => sources(ctx, args),
    }
}

/// The pinned datasets, after saying which user-supplied ones are left out.
fn pinned_datasets<'a>(
    ctx: &Context,
    manifests: &'a vpr_project::Manifests,
) -> Vec<&'a DatasetEntry> {
    pinned_only(
        ctx,
        manifests.datasets().iter(),
        "name them, or run `vpr experiment check --experiment NAME`",
    )
}

/// The pinned ones of `datasets`, after saying which user-supplied ones are left out and what
/// to do about them (`hint`).
fn pinned_only<'a>(
    ctx: &Context,
    datasets: impl Iterator<Item = &'a DatasetEntry>,
    hint: &str,
) -> Vec<&'a DatasetEntry> {
    let (user, pinned): (Vec<&DatasetEntry>, Vec<&DatasetEntry>) =
        datasets.partition(|d| d.is_user_supplied());
    if !user.is_empty() {
        let names: Vec<&str> = user.iter().map(|d| d.name.as_str()).collect();
        ctx.say(format!(
            "not included: {} user-supplied datasets ({}); {hint}",
            names.len(),
            names.join(", ")
        ));
    }
    pinned
}

/// The names of an experiment's pinned datasets, after saying which user-supplied ones are
/// left out (`vpr experiment check` lists what they lack).
fn experiment_datasets(ctx: &Context, experiment: &str) -> Result<Vec<String>> {
    let experiment = ctx.manifests()?.experiment(experiment)?;
    let pinned = pinned_only(
        ctx,
        experiment.datasets.iter().map(|(d, _)| d),
        "`vpr experiment check` lists what they lack",
    );
    Ok(pinned.iter().map(|d| d.name.clone()).collect())
}

fn check(ctx: &Context, args: CheckArgs) -> Result<()> {
    let targets = if let Some(experiment) = &args.experiment {
        experiment_datasets(ctx, experiment)?
    } else if args.targets.is_empty() {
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
        match check_one(ctx, target, args.gaps.gaps()) {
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
fn check_one(ctx: &Context, target: &str, gaps: vpr_data::Gaps) -> Result<String> {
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
        return check_dataset(ctx, path, None, gaps);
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
    check_dataset(ctx, &dir, Some(entry), entry.gaps())
}

fn check_dataset(
    ctx: &Context,
    dir: &Path,
    entry: Option<&DatasetEntry>,
    gaps: vpr_data::Gaps,
) -> Result<String> {
    let ds = Dataset::open_with(dir, gaps)?;
    let bar = progress::bar((ds.n_queries() + ds.n_refs()) as u64, ds.name(), ctx.quiet);
    let tick = || bar.inc(1);
    // A pinned checksum is computed in the same pass that decodes every image for the check,
    // and a mismatch is said before the counts (which it explains); without one, the counts
    // are checked before anything is decoded.
    let (verified, stats) = match entry {
        Some(entry) if entry.checksum.is_some() => {
            let (actual, stats) = ds.checksum_and_stats(&tick)?;
            check_checksum(entry, dir, actual)?;
            check_counts(dir, &ds, Some(entry))?;
            (Some(true), stats)
        }
        _ => {
            check_counts(dir, &ds, entry)?;
            (entry.map(|_| false), ds.verify_images(&tick)?)
        }
    };
    bar.finish_and_clear();
    Ok(checked_line(&ds, &stats, verified))
}

/// Refuses a dataset whose query or reference count differs from what its manifest entry
/// records (when it records one).
fn check_counts(dir: &Path, ds: &Dataset, entry: Option<&DatasetEntry>) -> Result<()> {
    let Some(e) = entry else { return Ok(()) };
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
    Ok(())
}

/// The line `data check` prints for a dataset that passed: its counts, image sizes, ground
/// truth and, when `verified` says, its checksum.
fn checked_line(ds: &Dataset, stats: &ImageStats, verified: Option<bool>) -> String {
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
    format!(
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
    )
}

fn fetch_all(ctx: &Context, args: FetchArgs) -> Result<()> {
    let manifests = ctx.manifests()?;
    let names = match &args.experiment {
        Some(experiment) => experiment_datasets(ctx, experiment)?,
        None => args.names.clone(),
    };
    let entries: Vec<&DatasetEntry> = if names.is_empty() {
        pinned_datasets(ctx, &manifests)
    } else {
        names
            .iter()
            .map(|n| manifests.dataset(n))
            .collect::<Result<_, _>>()?
    };
    let upstream = ctx.upstream();
    let bars = progress::Downloads::new(ctx.quiet);
    let plan = FetchPlan {
        manifests: &manifests,
        mirror: args.mirror.as_deref(),
        upstream: upstream.as_ref(),
        from: match args.from {
            FromArg::Any => From::Any,
            FromArg::Mirror => From::Mirror,
            FromArg::Upstream => From::Upstream,
        },
        progress: &|file, p| bars.update(file, p),
    };
    for entry in entries {
        let outcome = fetch(entry, &ctx.data_root, &plan)?;
        bars.finish();
        let how = match outcome {
            FetchOutcome::Present => "present and verified".to_owned(),
            FetchOutcome::PresentUnpinned => {
                "present (user-supplied, no pinned checksum to verify)".to_owned()
            }
            FetchOutcome::FromMirror(p) if entry.checksum.is_none() => {
                format!("copied from {} (no pinned checksum to verify)", p.display())
            }
            FetchOutcome::FromMirror(p) => format!("copied from {} and verified", p.display()),
            FetchOutcome::Derived(sources) => {
                format!("derived from {} and verified", sources.join(" and "))
            }
            FetchOutcome::Downloaded(url) => format!("downloaded from {url} and verified"),
        };
        println!("{}: {how}", entry.name);
    }
    Ok(())
}

/// `vpr data source`: unpacks the named sources (all without names) and prints their folders.
fn sources(ctx: &Context, args: SourceArgs) -> Result<()> {
    let manifests = ctx.manifests()?;
    let upstream = ctx
        .upstream()
        .context("no cache folder for the public sources (set VPR_CACHE)")?;
    let chosen: Vec<&SourceEntry> = if args.names.is_empty() {
        manifests.sources().iter().collect()
    } else {
        args.names
            .iter()
            .map(|n| manifests.source(n))
            .collect::<Result<_, _>>()?
    };
    let bars = progress::Downloads::new(ctx.quiet);
    for source in chosen {
        let file = source.archive_name();
        let dir = upstream.ensure(source, &|p| bars.update(&file, p))?;
        bars.finish();
        println!("{}: {}", source.name, dir.display());
    }
    Ok(())
}
