//! `vpr localize --db DB [QUERY…|-]`: the online path. Per query image: the base, its top-1, the
//! classifier's choice, the chosen technique only, and the fused top-K, as one JSON line on
//! stdout. With `--compare` the best static pair and brute-force fusion of every technique run
//! on the same query, and a summary of each (Recall@1 with ground truth, p50/p95 time) follows.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, bail};
use clap::Args;
use image::DynamicImage;
use serde::Serialize;
use serde_json::json;
use vpr_data::GroundTruth;
use vpr_descriptors::Technique;
use vpr_eval::report::Online;
use vpr_localize::{Database, Localization, Localizer, Summary, summarize};

use crate::cmd::evaluate::write_json;
use crate::context::Context;
use crate::pipeline::{self, Built, StageDataset};

/// Arguments of `vpr localize`.
#[derive(Debug, Args)]
pub struct LocalizeArgs {
    /// The database `vpr index build` wrote.
    #[arg(long)]
    db: PathBuf,
    /// Query images; `-` reads paths from stdin, one per line.
    queries: Vec<PathBuf>,
    /// Localise every query of the database's own dataset, with its ground truth, instead.
    #[arg(long, conflicts_with = "queries")]
    own_queries: bool,
    /// Ground truth of the given queries (VPR-Bench .npy or CSV): the i-th query given is query
    /// i.
    #[arg(long, conflicts_with = "own_queries")]
    ground_truth: Option<PathBuf>,
    /// References to report per query (at least 1).
    #[arg(long, default_value_t = std::num::NonZeroUsize::MIN.saturating_add(4))]
    top: std::num::NonZeroUsize,
    /// Also run the best static pair and brute force on every query, and summarise all three.
    #[arg(long)]
    compare: bool,
    /// Write the summary as JSON here.
    #[arg(long)]
    summary: Option<PathBuf>,
    /// Refuse a database built for another experiment.
    #[arg(long)]
    experiment: Option<String>,
}

/// Query paths, given or streamed from stdin.
type Paths = Box<dyn Iterator<Item = std::io::Result<PathBuf>>>;

/// A query's localisation by ours, and by the static pair and brute force when compared.
type Outcome = (Localization, Option<Localization>, Option<Localization>);

/// One localised query under each strategy run, and whether each top-1 is correct.
struct Run {
    ours: Localization,
    static_pair: Option<Localization>,
    brute_force: Option<Localization>,
    correct: [Option<bool>; 3],
}

/// One query's line of output.
#[derive(Serialize)]
struct Line<'a> {
    query: String,
    index: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    correct: Option<bool>,
    #[serde(flatten)]
    ours: &'a Localization,
    #[serde(skip_serializing_if = "Option::is_none")]
    static_pair: Option<&'a Localization>,
    #[serde(skip_serializing_if = "Option::is_none")]
    brute_force: Option<&'a Localization>,
}

/// Runs `vpr localize`.
pub fn run(ctx: &Context, args: LocalizeArgs) -> Result<()> {
    let index = Database::read_index(&args.db)?;
    if let Some(expected) = &args.experiment
        && *expected != index.experiment
    {
        bail!(
            "database {} was built for experiment `{}`, not `{expected}`",
            args.db.display(),
            index.experiment
        );
    }
    let db = Database::open(&args.db)?;
    let manifests = ctx.manifests()?;
    // Learned techniques find in the store (or learn) what the database's experiment learned;
    // the experiment is read only when one of them needs it.
    let learned = db.index.techniques.iter().any(|t| {
        manifests
            .technique(&t.name)
            .is_ok_and(|e| e.kind == "densevlad")
    });
    let experiment = if learned {
        Some(
            manifests
                .experiment(&db.index.experiment)
                .with_context(|| {
                    format!(
                        "database {} has learned techniques: their experiment is needed",
                        args.db.display()
                    )
                })?,
        )
    } else {
        None
    };
    let training = match &experiment {
        Some(e) => pipeline::Training::Experiment(e),
        None => pipeline::Training::None,
    };
    let mut built: BTreeMap<String, Built> = BTreeMap::new();
    for t in &db.index.techniques {
        let entry = manifests.technique(&t.name).with_context(|| {
            format!(
                "database {} needs technique `{}`",
                args.db.display(),
                t.name
            )
        })?;
        built.insert(
            t.name.clone(),
            pipeline::build(ctx, entry, &toml::Table::new(), &training)?,
        );
    }
    let mut techniques: BTreeMap<&str, &dyn Technique> = BTreeMap::new();
    for (name, b) in &built {
        techniques.insert(name, b.technique(name)?);
    }
    let localizer = Localizer::new(&db, |name| techniques.get(name).copied())?;
    let static_pair = db
        .index
        .candidates
        .iter()
        .position(|c| *c == db.index.static_pair)
        .context("the database's static pair is not one of its candidates")?;

    let (paths, ground_truth) = queries(ctx, &args, &db)?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut runs: Vec<Run> = Vec::new();
    let (mut n, mut failed) = (0usize, 0usize);
    let mut emit = |i: usize, path: &Path, outcome: Result<Outcome, String>| -> Result<()> {
        n += 1;
        if let Some(gt) = &ground_truth
            && i >= gt.n_queries()
        {
            bail!(
                "query {i} ({}) has no row in the ground truth {} ({} rows)",
                path.display(),
                gt.path().display(),
                gt.n_queries()
            );
        }
        match outcome {
            Ok((ours, pair, brute)) => {
                let judge = |l: &Localization| {
                    ground_truth
                        .as_ref()
                        .map(|gt| l.top.first().is_some_and(|m| gt.is_correct(i, m.ref_idx)))
                };
                let correct = [
                    judge(&ours),
                    pair.as_ref().and_then(judge),
                    brute.as_ref().and_then(judge),
                ];
                let line = Line {
                    query: path.display().to_string(),
                    index: i,
                    correct: correct[0],
                    ours: &ours,
                    static_pair: pair.as_ref(),
                    brute_force: brute.as_ref(),
                };
                writeln!(out, "{}", serde_json::to_string(&line)?)?;
                runs.push(Run {
                    ours,
                    static_pair: pair,
                    brute_force: brute,
                    correct,
                });
            }
            Err(error) => {
                failed += 1;
                let line =
                    json!({ "query": path.display().to_string(), "index": i, "error": error });
                writeln!(out, "{line}")?;
            }
        }
        out.flush()?;
        Ok(())
    };
    let k = args.top.get();
    if args.compare {
        // Every strategy runs as its own pass over the decoded queries, so that the threads of
        // one strategy winding down do not slow the next one's timed steps.
        let decoded = paths
            .map(|path| {
                let path = path.context("cannot read query paths from stdin")?;
                let image = vpr_data::dataset::load_image(&path).map_err(|e| format!("{e:#}"));
                Ok((path, image))
            })
            .collect::<Result<Vec<_>>>()?;
        let pass = |f: &dyn Fn(&DynamicImage) -> Result<Localization>| -> Vec<Result<Localization, String>> {
            decoded
                .iter()
                .map(|(_, image)| {
                    let image = image.as_ref().map_err(Clone::clone)?;
                    f(image).map_err(|e| format!("{e:#}"))
                })
                .collect()
        };
        let ours = pass(&|image| Ok(localizer.localize(image, k)?));
        let pairs = pass(&|image| Ok(localizer.static_pair(image, static_pair, k)?));
        let brute = pass(&|image| Ok(localizer.brute_force(image, k)?));
        for (i, (((path, _), ours), (pair, brute))) in decoded
            .iter()
            .zip(ours)
            .zip(pairs.into_iter().zip(brute))
            .enumerate()
        {
            let outcome = ours.and_then(|o| Ok((o, Some(pair?), Some(brute?))));
            emit(i, path, outcome)?;
        }
    } else {
        for (i, path) in paths.enumerate() {
            let path = path.context("cannot read query paths from stdin")?;
            let outcome = vpr_data::dataset::load_image(&path)
                .map_err(anyhow::Error::from)
                .and_then(|image| Ok(localizer.localize(&image, k)?))
                .map(|ours| (ours, None, None))
                .map_err(|e| format!("{e:#}"));
            emit(i, &path, outcome)?;
        }
    }
    if n == 0 {
        bail!("no queries: give image paths, `-` to read them from stdin, or --own-queries");
    }
    let mut summaries: Vec<Summary> = vec![summarize(
        "ours",
        &runs
            .iter()
            .map(|r| (&r.ours, r.correct[0]))
            .collect::<Vec<_>>(),
    )];
    if args.compare {
        let of = |pick: fn(&Run) -> Option<&Localization>, k: usize| -> Vec<_> {
            runs.iter()
                .filter_map(|r| pick(r).map(|l| (l, r.correct[k])))
                .collect()
        };
        summaries.push(summarize("static-pair", &of(|r| r.static_pair.as_ref(), 1)));
        summaries.push(summarize("brute-force", &of(|r| r.brute_force.as_ref(), 2)));
    }
    for s in &summaries {
        ctx.say(format!(
            "{:<12} {} queries, Recall@1 {}, per query p50 {:.2} ms, p95 {:.2} ms",
            s.strategy,
            s.queries,
            s.recall_at_1
                .map_or_else(|| "-".to_owned(), |r| format!("{r:.4}")),
            s.p50_ms,
            s.p95_ms
        ));
    }
    if let Some(path) = &args.summary {
        let summary = Online {
            experiment: db.index.experiment.clone(),
            dataset: db.index.dataset.clone(),
            static_pair: db.index.static_pair.clone(),
            queries: n,
            failed,
            strategies: summaries,
        };
        write_json(ctx, path, &summary)?;
    }
    if failed > 0 {
        bail!("{failed} of {n} queries failed (see their lines on stdout)");
    }
    Ok(())
}

/// The queries to localise and their ground truth, if known.
fn queries(
    ctx: &Context,
    args: &LocalizeArgs,
    db: &Database,
) -> Result<(Paths, Option<GroundTruth>)> {
    if args.own_queries {
        let entry = ctx.manifests()?.dataset(&db.index.dataset)?.clone();
        let sd = StageDataset::open_entry(ctx, &entry)?;
        if sd.checksum != db.index.dataset_checksum {
            bail!(
                "dataset `{}` changed since the database {} was built: rebuild it",
                entry.name,
                db.dir.display()
            );
        }
        let paths: Vec<PathBuf> = sd.ds.queries().to_vec();
        let gt = sd.ds.ground_truth().clone();
        return Ok((Box::new(paths.into_iter().map(Ok)), Some(gt)));
    }
    let from_stdin = args.queries.iter().any(|p| p == Path::new("-"));
    // Fitted to the queries given (paths streamed on stdin are not counted in advance: a query
    // past the file's last row is an error when it comes) and to the database's references, so
    // that a file for another dataset fails here instead of scoring every query as wrong.
    let gt = match args.ground_truth.as_deref() {
        Some(path) => {
            let gt = GroundTruth::read(path)?;
            let n_queries = if from_stdin {
                gt.n_queries()
            } else {
                args.queries.len()
            };
            let (gt, _) = gt.bind(n_queries, db.index.n_refs).with_context(|| {
                format!(
                    "--ground-truth does not fit {n_queries} queries against {} references",
                    db.index.n_refs
                )
            })?;
            Some(gt)
        }
        None => None,
    };
    if from_stdin {
        if args.queries.len() > 1 {
            bail!("`-` (read paths from stdin) cannot be mixed with query paths");
        }
        // Lazily, so that a robot can stream paths and get each line back as it goes.
        let lines = std::io::stdin()
            .lines()
            .filter(|l| l.as_ref().map_or(true, |l| !l.trim().is_empty()))
            .map(|l| l.map(|l| PathBuf::from(l.trim())));
        return Ok((Box::new(lines), gt));
    }
    Ok((Box::new(args.queries.clone().into_iter().map(Ok)), gt))
}
