//! `vpr localize --db DB [QUERY…|-]`: the online path. Per query image: the base, its top-1, the
//! classifier's choice, the chosen technique only, and the fused top-K, as one JSON line on
//! stdout. With `--compare` the best static pair and brute-force fusion of every technique run
//! on the same query, and a summary of each (Recall@1 with ground truth, p50/p95 time) follows.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, bail};
use clap::Args;
use image::DynamicImage;
use serde::Serialize;
use serde_json::json;
use vpr_data::GroundTruth;
use vpr_descriptors::Technique;
use vpr_eval::report::{Online, OnlineStrategy};
use vpr_localize::{Database, Localization, Localizer, Summary, summarize};

use vpr_pipeline::Pipeline;

use crate::cmd::write_json;
use crate::context::Context;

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
    /// With `--ground-truth`: drop its references past the database's last one instead of
    /// refusing the file.
    #[command(flatten)]
    gaps: super::GapsArg,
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
    /// `mpf` (over every reference) or `shortlist:K`: MPF over the base's K best references,
    /// the other techniques scoring only those and an even sample of 64 (no more than K
    /// reported); each line then says whether the certificate proves its top-1 is MPF's over
    /// every reference.
    #[arg(long, default_value = "mpf")]
    fusion: vpr_fusion::shortlist::Fusion,
    /// With `--fusion shortlist:K`: the base's K from this index (`vpr index ann`), scored
    /// again by the base, instead of the base scoring every reference. Refused if built for
    /// another technique (fingerprint) or for other references.
    #[arg(long)]
    ann: Option<PathBuf>,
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
    if let Some(summary) = &args.summary {
        refuse_summary_over_inputs(summary, &args)?;
    }
    let db = open_database(&args)?;
    let pipeline = ctx.pipeline(None);
    let built = pipeline.database_techniques(&db, &ctx.manifests()?)?;
    let mut techniques: BTreeMap<&str, &dyn Technique> = BTreeMap::new();
    for (name, b) in built.iter() {
        techniques.insert(name, b.technique(name)?);
    }
    let ann = args.ann.as_deref().map(open_ann).transpose()?;
    let localizer =
        Localizer::new(&db, |name| techniques.get(name).copied())?.with_fusion(args.fusion);
    let localizer = match (&ann, &args.ann) {
        (Some(index), Some(path)) => localizer.with_index(index.as_ref(), path)?,
        _ => localizer,
    };
    let static_pair = db
        .index
        .candidates
        .iter()
        .position(|c| *c == db.index.static_pair)
        .context("the database's static pair is not one of its candidates")?;
    let (paths, ground_truth) = queries(&pipeline, ctx, &args, &db)?;
    let mut printer = Printer {
        out: std::io::stdout().lock(),
        ground_truth,
        runs: Vec::new(),
        n: 0,
        failed: 0,
    };
    let k = args.top.get();
    if args.compare {
        compare(&localizer, static_pair, k, paths, &mut printer)?;
    } else {
        for (i, path) in paths.enumerate() {
            let path = path.context("cannot read query paths from stdin")?;
            let outcome = vpr_data::dataset::load_image(&path)
                .map_err(anyhow::Error::from)
                .and_then(|image| Ok(localizer.localize(&image, k)?))
                .map(|ours| (ours, None, None))
                .map_err(|e| format!("{e:#}"));
            printer.emit(i, &path, outcome)?;
        }
    }
    finish(ctx, &args, &db, &printer)
}

/// After the last query: the summaries, said and written with `--summary`; an error when no
/// query was given or some failed.
fn finish<W: Write>(
    ctx: &Context,
    args: &LocalizeArgs,
    db: &Database,
    printer: &Printer<W>,
) -> Result<()> {
    let (n, failed) = (printer.n, printer.failed);
    if n == 0 {
        bail!("no queries: give image paths, `-` to read them from stdin, or --own-queries");
    }
    let summaries = summaries(&printer.runs, args.compare);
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
            strategies: summaries.into_iter().map(online_strategy).collect(),
        };
        write_json(ctx, path, &summary)?;
    }
    if failed > 0 {
        bail!("{failed} of {n} queries failed (see their lines on stdout)");
    }
    Ok(())
}

/// Refuses a summary path that is one of the command's inputs: the database's own files are
/// inputs too, and a summary over one would break it.
fn refuse_summary_over_inputs(summary: &Path, args: &LocalizeArgs) -> Result<()> {
    let db_files: Vec<PathBuf> = std::fs::read_dir(&args.db)
        .map(|dir| dir.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    let ann_record = args.ann.as_deref().map(vpr_index::record_path);
    let inputs = args
        .queries
        .iter()
        .chain(&args.ground_truth)
        .chain(&args.ann)
        .chain(&ann_record)
        .chain(&db_files);
    super::refuse_input_as_output(summary, inputs.map(|p| p.as_path()))
}

/// The approximate index of `--ann`, memory-mapped.
#[cfg(feature = "usearch")]
fn open_ann(path: &Path) -> Result<Box<dyn vpr_index::RefIndex>> {
    use vpr_index::usearch::{Open, UsearchIndex};
    Ok(Box::new(UsearchIndex::open(path, Open::View)?))
}

#[cfg(not(feature = "usearch"))]
fn open_ann(path: &Path) -> Result<Box<dyn vpr_index::RefIndex>> {
    bail!(
        "{}: this vpr was built without feature `usearch`, which reads it",
        path.display()
    )
}

/// The database, refused when it was built for another experiment than `--experiment`.
fn open_database(args: &LocalizeArgs) -> Result<Database> {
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
    Ok(Database::open(&args.db)?)
}

/// Prints each query's line as it is localised and keeps what the summary needs.
struct Printer<W: Write> {
    out: W,
    ground_truth: Option<GroundTruth>,
    runs: Vec<Run>,
    n: usize,
    failed: usize,
}

impl<W: Write> Printer<W> {
    /// Prints query `i`'s line: its localisations, judged when the ground truth is known, or
    /// its error.
    fn emit(&mut self, i: usize, path: &Path, outcome: Result<Outcome, String>) -> Result<()> {
        self.n += 1;
        if let Some(gt) = &self.ground_truth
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
                    self.ground_truth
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
                writeln!(self.out, "{}", serde_json::to_string(&line)?)?;
                self.runs.push(Run {
                    ours,
                    static_pair: pair,
                    brute_force: brute,
                    correct,
                });
            }
            Err(error) => {
                self.failed += 1;
                let line =
                    json!({ "query": path.display().to_string(), "index": i, "error": error });
                writeln!(self.out, "{line}")?;
            }
        }
        self.out.flush()?;
        Ok(())
    }
}

/// Queries decoded and localised together under `--compare`: memory stays bounded however many
/// queries stream in.
const COMPARE_CHUNK: usize = 64;

/// Ours, the static pair and brute force on every query, [`COMPARE_CHUNK`] queries at a time.
/// Within a chunk every strategy runs as its own pass over the decoded queries, so that the
/// threads of one strategy winding down do not slow the next one's timed steps.
fn compare<W: Write>(
    localizer: &Localizer<'_>,
    static_pair: usize,
    k: usize,
    mut paths: Paths,
    printer: &mut Printer<W>,
) -> Result<()> {
    let mut i = 0;
    loop {
        let decoded = paths
            .by_ref()
            .take(COMPARE_CHUNK)
            .map(|path| {
                let path = path.context("cannot read query paths from stdin")?;
                let image = vpr_data::dataset::load_image(&path).map_err(|e| format!("{e:#}"));
                Ok((path, image))
            })
            .collect::<Result<Vec<_>>>()?;
        if decoded.is_empty() {
            return Ok(());
        }
        let pass = |f: &dyn Fn(&DynamicImage) -> Result<Localization>| {
            decoded
                .iter()
                .map(|(_, image)| {
                    let image = image.as_ref().map_err(Clone::clone)?;
                    f(image).map_err(|e| format!("{e:#}"))
                })
                .collect::<Vec<Result<Localization, String>>>()
        };
        let ours = pass(&|image| Ok(localizer.localize(image, k)?));
        let pairs = pass(&|image| Ok(localizer.static_pair(image, static_pair, k)?));
        let brute = pass(&|image| Ok(localizer.brute_force(image, k)?));
        let outcomes = ours.into_iter().zip(pairs.into_iter().zip(brute));
        for ((path, _), (ours, (pair, brute))) in decoded.iter().zip(outcomes) {
            let outcome = ours.and_then(|o| Ok((o, Some(pair?), Some(brute?))));
            printer.emit(i, path, outcome)?;
            i += 1;
        }
    }
}

/// A strategy's summary as `online.json` holds it.
fn online_strategy(s: Summary) -> OnlineStrategy {
    OnlineStrategy {
        strategy: s.strategy,
        queries: s.queries,
        recall_at_1: s.recall_at_1,
        p50_ms: s.p50_ms,
        p95_ms: s.p95_ms,
        mean_ms: s.mean_ms,
    }
}

/// The summary of ours, and with `compare` of the static pair and brute force.
fn summaries(runs: &[Run], compare: bool) -> Vec<Summary> {
    let of = |pick: fn(&Run) -> Option<&Localization>, k: usize| -> Vec<_> {
        runs.iter()
            .filter_map(|r| pick(r).map(|l| (l, r.correct[k])))
            .collect()
    };
    let mut summaries = vec![summarize("ours", &of(|r| Some(&r.ours), 0))];
    if compare {
        summaries.push(summarize("static-pair", &of(|r| r.static_pair.as_ref(), 1)));
        summaries.push(summarize("brute-force", &of(|r| r.brute_force.as_ref(), 2)));
    }
    summaries
}

/// The queries to localise and their ground truth, if known.
fn queries(
    pipeline: &Pipeline,
    ctx: &Context,
    args: &LocalizeArgs,
    db: &Database,
) -> Result<(Paths, Option<GroundTruth>)> {
    if args.own_queries {
        let entry = ctx.manifests()?.dataset(&db.index.dataset)?.clone();
        let sd = pipeline.open_dataset(&entry)?;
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
            let (gt, _) = gt
                .bind(n_queries, db.index.n_refs, args.gaps.gaps())
                .with_context(|| {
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
