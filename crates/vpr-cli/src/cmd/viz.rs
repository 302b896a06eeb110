//! `vpr viz`: pictures of results: a gallery of each query's matches (`matches`), the
//! precision–recall curves of several techniques and fusions (`pr`), and a similarity heatmap
//! with the ground truth over it (`matrix`).

use std::path::PathBuf;

use anyhow::{Context as _, Result, bail};
use clap::{Args, Subcommand};
use ndarray::Array2;
use vpr_data::Dataset;
use vpr_eval::figures::curves::{NamedCurve, pr_curves, similarity_map};
use vpr_eval::figures::gallery::{GalleryParams, Panel, write_gallery};

use crate::context::Context;

/// Picture commands.
#[derive(Debug, Subcommand)]
pub enum VizCommand {
    /// A gallery of matches: per query a PNG page (the query, each panel's top-K references
    /// framed green when correct and red when wrong, with indices and scores, and the first
    /// correct reference) and a static `index.html` of thumbnails, opened from disk.
    Matches(MatchesArgs),
    /// The gallery of an experiment's strategies side by side on one of its datasets: the
    /// base | ours (the base fused with the technique chosen per query, named on each page) |
    /// the best average pair, over the dataset's test queries by default.
    Strategies(StrategiesArgs),
    /// Precision–recall curves (VPR-Bench's: top-1 retrievals over their scores) of several
    /// techniques and fusions on one plot, as STEM.png and STEM.svg.
    Pr(PrArgs),
    /// A similarity heatmap (rows min–max normalised) with the ground truth outlined and each
    /// query's best reference marked, as STEM.png and STEM.svg; where a route's diagonal breaks.
    Matrix(MatrixArgs),
}

/// The dataset and how it is opened.
#[derive(Debug, Args)]
pub struct DatasetArg {
    /// The dataset folder the matrices belong to.
    #[arg(long)]
    dataset: PathBuf,
    #[command(flatten)]
    gaps: super::GapsArg,
}

/// Arguments of `vpr viz matches`.
#[derive(Debug, Args)]
pub struct MatchesArgs {
    #[command(flatten)]
    dataset: DatasetArg,
    /// A similarity matrix (.npy) of the first panel; several are fused (min–max normalised sum).
    #[arg(long = "similarity")]
    similarities: Vec<PathBuf>,
    /// A further panel, `NAME=A.npy[,B.npy…]` (a fusion when several), shown below the first:
    /// strategies side by side.
    #[arg(long = "panel", value_name = "NAME=FILES")]
    panels: Vec<String>,
    #[command(flatten)]
    gallery: GalleryArgs,
}

/// What a gallery shows and where it goes.
#[derive(Debug, Args)]
pub struct GalleryArgs {
    /// The gallery's folder (new, empty, or a gallery written before).
    #[arg(long)]
    out: PathBuf,
    /// References shown per panel.
    #[arg(long, default_value_t = 5)]
    k: usize,
    /// Only the queries the first panel gets wrong at top-1.
    #[arg(long)]
    only_wrong: bool,
    /// The queries to show, e.g. `0,5,10-20` (default: all, in order).
    #[arg(long)]
    queries: Option<String>,
    /// The most pages drawn.
    #[arg(long, default_value_t = 200)]
    limit: usize,
}

/// Arguments of `vpr viz strategies`.
#[derive(Debug, Args)]
pub struct StrategiesArgs {
    #[command(flatten)]
    exp: crate::experiment::ExperimentArgs,
    /// The experiment's dataset, by name.
    #[arg(long)]
    dataset: String,
    #[command(flatten)]
    gallery: GalleryArgs,
}

/// Arguments of `vpr viz pr`.
#[derive(Debug, Args)]
pub struct PrArgs {
    #[command(flatten)]
    dataset: DatasetArg,
    /// A similarity matrix (.npy), one curve named after its file.
    #[arg(long = "similarity")]
    similarities: Vec<PathBuf>,
    /// A named curve, `NAME=A.npy[,B.npy…]` (a fusion when several).
    #[arg(long = "curve", value_name = "NAME=FILES")]
    curves: Vec<String>,
    /// Written as STEM.png and STEM.svg.
    #[arg(long)]
    out: PathBuf,
}

/// Arguments of `vpr viz matrix`.
#[derive(Debug, Args)]
pub struct MatrixArgs {
    #[command(flatten)]
    dataset: DatasetArg,
    /// A similarity matrix (.npy); several are fused (min–max normalised sum).
    #[arg(long = "similarity", required = true)]
    similarities: Vec<PathBuf>,
    /// Only these queries, `A-B` (inclusive), to look at a stretch of a long route.
    #[arg(long)]
    queries: Option<String>,
    /// Written as STEM.png and STEM.svg.
    #[arg(long)]
    out: PathBuf,
}

/// Runs a picture command.
pub fn run(ctx: &Context, command: VizCommand) -> Result<()> {
    match command {
        VizCommand::Matches(args) => matches(ctx, args),
        VizCommand::Strategies(args) => strategies(ctx, args),
        VizCommand::Pr(args) => pr(ctx, args),
        VizCommand::Matrix(args) => matrix(ctx, args),
    }
}

/// A named ranking: one matrix, or the fusion of several.
struct Named {
    name: String,
    scores: Array2<f32>,
}

/// The file's stem, for a curve or panel named after it.
fn stem(path: &std::path::Path) -> String {
    path.file_stem().map_or_else(
        || path.display().to_string(),
        |s| s.to_string_lossy().into_owned(),
    )
}

/// The name of a fusion of files: their stems joined by `+`.
fn joined_stems(paths: &[PathBuf]) -> String {
    paths.iter().map(|p| stem(p)).collect::<Vec<_>>().join("+")
}

/// The matrices at `paths` (checked against `ds`), fused when there are several.
fn ranking(ds: &Dataset, name: String, paths: &[PathBuf]) -> Result<Named> {
    let mut matrices = super::read_matrices(ds, paths)?;
    let scores = if matrices.len() == 1 {
        matrices.remove(0)
    } else {
        let views: Vec<_> = matrices.iter().map(|m| m.view()).collect();
        vpr_fusion::fuse(&views).context("cannot fuse the similarity matrices")?
    };
    Ok(Named { name, scores })
}

/// `NAME=A.npy[,B.npy…]` as a ranking.
fn named(ds: &Dataset, spec: &str) -> Result<Named> {
    let Some((name, files)) = spec.split_once('=') else {
        bail!("`{spec}`: expected NAME=A.npy[,B.npy…]");
    };
    let paths: Vec<PathBuf> = files.split(',').map(PathBuf::from).collect();
    if name.trim().is_empty() || files.is_empty() {
        bail!("`{spec}`: expected NAME=A.npy[,B.npy…]");
    }
    ranking(ds, name.trim().to_owned(), &paths)
}

/// Parses `0,5,10-20` into query indices below `n_queries`, in the order given; an index or
/// range end past the last query is refused before anything is listed.
fn parse_queries(spec: &str, n_queries: usize) -> Result<Vec<usize>> {
    let mut out = Vec::new();
    for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let number = |s: &str| -> Result<usize> {
            let q = s
                .trim()
                .parse::<usize>()
                .with_context(|| format!("--queries `{spec}`: `{s}` is not a query index"))?;
            if q >= n_queries {
                bail!("--queries `{spec}`: query {q} is out of range (there are {n_queries})");
            }
            Ok(q)
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (number(a)?, number(b)?);
                if a > b {
                    bail!("--queries `{spec}`: range {a}-{b} runs backwards");
                }
                out.extend(a..=b);
            }
            None => out.push(number(part)?),
        }
    }
    if out.is_empty() {
        bail!("--queries `{spec}`: no query given");
    }
    Ok(out)
}

/// `vpr viz matches`.
fn matches(ctx: &Context, args: MatchesArgs) -> Result<()> {
    let ds = Dataset::open_with(&args.dataset.dataset, args.dataset.gaps.gaps())?;
    let mut rankings = Vec::new();
    if !args.similarities.is_empty() {
        let name = joined_stems(&args.similarities);
        rankings.push(ranking(&ds, name, &args.similarities)?);
    }
    for spec in &args.panels {
        rankings.push(named(&ds, spec)?);
    }
    if rankings.is_empty() {
        bail!("give --similarity or --panel");
    }
    let panels: Vec<Panel<'_>> = rankings
        .iter()
        .map(|r| Panel {
            name: &r.name,
            scores: r.scores.view(),
            note: None,
        })
        .collect();
    gallery(ctx, &ds, &panels, &args.gallery, None)
}

/// Writes a gallery of `panels` with the options given, over `default_queries` when no
/// `--queries` is given (all queries when `None`).
fn gallery(
    ctx: &Context,
    ds: &Dataset,
    panels: &[Panel<'_>],
    args: &GalleryArgs,
    default_queries: Option<Vec<usize>>,
) -> Result<()> {
    let params = GalleryParams {
        k: args.k,
        only_wrong: args.only_wrong,
        queries: match args.queries.as_deref() {
            Some(spec) => Some(parse_queries(spec, ds.n_queries())?),
            None => default_queries,
        },
        limit: args.limit,
    };
    let summary = write_gallery(&args.out, ds, panels, &params)?;
    ctx.say(format!(
        "wrote {} pages and {}{}",
        summary.pages.len(),
        summary.index.display(),
        if summary.left_out > 0 {
            format!(
                " ({} more selected queries left out by --limit)",
                summary.left_out
            )
        } else {
            String::new()
        }
    ));
    Ok(())
}

/// `vpr viz strategies`.
fn strategies(ctx: &Context, args: StrategiesArgs) -> Result<()> {
    let pipeline = args.exp.pipeline(ctx);
    let run = vpr_pipeline::ExperimentRun::open(&pipeline, args.exp.read(ctx)?)?;
    let data = run.load()?;
    let Some(index) = data.iter().position(|d| d.name == args.dataset) else {
        let names: Vec<&str> = data.iter().map(|d| d.name.as_str()).collect();
        bail!(
            "experiment {} has no dataset {} (it has {})",
            args.exp.experiment,
            args.dataset,
            names.join(", ")
        );
    };
    let model = run.model(&args.exp.experiment)?;
    let choices = run.load_predictions(&model, &data, &args.exp.experiment)?;
    let scores = run.strategy_scores(&data, &choices, index)?;
    let notes: Vec<String> = scores.chosen.iter().map(|c| format!("chose {c}")).collect();
    let best = format!("best pair ({})", scores.best_pair_name);
    let panels = [
        Panel {
            name: &run.experiment().base.name,
            scores: scores.base.view(),
            note: None,
        },
        Panel {
            name: "ours",
            scores: scores.ours.view(),
            note: Some(&notes),
        },
        Panel {
            name: &best,
            scores: scores.best_pair.view(),
            note: None,
        },
    ];
    let test = data[index].splits.test.clone().collect();
    gallery(ctx, &data[index].sd.ds, &panels, &args.gallery, Some(test))
}

/// `vpr viz pr`.
fn pr(ctx: &Context, args: PrArgs) -> Result<()> {
    let ds = Dataset::open_with(&args.dataset.dataset, args.dataset.gaps.gaps())?;
    let mut rankings = Vec::new();
    for path in &args.similarities {
        rankings.push(ranking(&ds, stem(path), std::slice::from_ref(path))?);
    }
    for spec in &args.curves {
        rankings.push(named(&ds, spec)?);
    }
    if rankings.is_empty() {
        bail!("give --similarity or --curve");
    }
    let curves = rankings
        .iter()
        .map(|r| {
            vpr_eval::metrics::top1_curve(r.scores.view(), ds.ground_truth())
                .with_context(|| format!("{}: no precision-recall curve", r.name))
        })
        .collect::<Result<Vec<_>>>()?;
    let named: Vec<NamedCurve<'_>> = rankings
        .iter()
        .zip(&curves)
        .map(|(r, curve)| NamedCurve {
            name: &r.name,
            curve,
        })
        .collect();
    let title = format!(
        "Precision-recall on {} ({} queries)",
        ds.name(),
        ds.n_queries()
    );
    pr_curves(&args.out, &title, &named)?;
    ctx.say(format!("wrote {}.png and .svg", args.out.display()));
    Ok(())
}

/// `vpr viz matrix`.
fn matrix(ctx: &Context, args: MatrixArgs) -> Result<()> {
    let ds = Dataset::open_with(&args.dataset.dataset, args.dataset.gaps.gaps())?;
    let all = ranking(&ds, joined_stems(&args.similarities), &args.similarities)?;
    let (range, gt) = match args.queries.as_deref() {
        None => (0..ds.n_queries(), ds.ground_truth().clone()),
        Some(spec) => {
            let qs = parse_queries(spec, ds.n_queries())?;
            let (a, b) = (qs[0], qs[qs.len() - 1] + 1);
            if qs.windows(2).any(|w| w[1] != w[0] + 1) {
                bail!(
                    "--queries `{spec}`: expected one range A-B within the {} queries",
                    ds.n_queries()
                );
            }
            let rows = (a..b)
                .map(|q| ds.ground_truth().correct(q).to_vec())
                .collect();
            (
                a..b,
                vpr_data::GroundTruth::from_rows(ds.ground_truth().path(), rows),
            )
        }
    };
    let view = all.scores.slice(ndarray::s![range.clone(), ..]);
    let title = format!(
        "{} on {}, queries {}-{}",
        all.name,
        ds.name(),
        range.start,
        range.end - 1
    );
    similarity_map(&args.out, &title, view, Some(&gt))?;
    ctx.say(format!("wrote {}.png and .svg", args.out.display()));
    Ok(())
}
