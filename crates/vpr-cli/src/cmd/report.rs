//! `vpr report --results DIR`: renders `DIR/report.json` (with `costs.json` and, when
//! `cargo xtask reproduce` wrote them, `online.json` and `stage-times.json`) as `report.md`, CSV tables and figures.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result};
use clap::Args;
use serde::de::DeserializeOwned;
use vpr_data::atomic::write_atomic;
use vpr_eval::DatasetSpan;
use vpr_eval::report::{self, Costs, Online, Report, StageTime};

use crate::context::Context;

/// Arguments of `vpr report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The results folder `vpr evaluate` wrote.
    #[arg(long)]
    results: PathBuf,
}

/// Reads a JSON file of the results folder; `None` when it does not exist.
fn read_json<T: DeserializeOwned>(path: &Path) -> Result<Option<T>> {
    let bytes = match std::fs::read(path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    serde_json::from_slice(&bytes)
        .map(Some)
        .with_context(|| format!("{}: not what `vpr evaluate` writes", path.display()))
}

/// Runs `vpr report`.
pub fn run(ctx: &Context, args: ReportArgs) -> Result<()> {
    let dir = &args.results;
    let report_path = dir.join("report.json");
    let report: Report = read_json(&report_path)?.with_context(|| {
        format!(
            "{} is missing (run `vpr evaluate --experiment NAME --out {}`)",
            report_path.display(),
            dir.display()
        )
    })?;
    let costs: Option<Costs> = read_json(&dir.join("costs.json"))?;
    let online: Option<Online> = read_json(&dir.join("online.json"))?;
    let stages: Vec<StageTime> = read_json(&dir.join("stage-times.json"))?.unwrap_or_default();
    let files = [
        (
            "report.md",
            report::markdown(&report, costs.as_ref(), online.as_ref(), &stages),
        ),
        ("table1.csv", report::table_one_csv(&report)),
        ("table2.csv", report::table_two_csv(&report.table_two)),
        (
            "comparisons.csv",
            report::comparisons_csv(&report.table_two),
        ),
        ("selection.csv", report::selection_csv(&report)),
    ];
    for (name, text) in files {
        let path = dir.join(name);
        write_atomic(&path, |w| w.write_all(text.as_bytes()))?;
        ctx.say(format!("wrote {}", path.display()));
    }
    figures(ctx, dir, &report)?;
    match_panels(ctx, dir, &report)
}

/// The match panels of `report.json`'s example queries, drawn from the datasets' images under
/// the data root; when a dataset is not there the table in report.md still names every match,
/// and this says why the picture is missing.
fn match_panels(ctx: &Context, dir: &Path, report: &Report) -> Result<()> {
    use vpr_eval::figures::gallery::{ExampleRow, ExampleTile, example_panels};
    if report.examples.is_empty() {
        return Ok(());
    }
    let manifests = ctx.manifests()?;
    let root = ctx.pipeline(None).data_root().to_owned();
    let mut datasets: Vec<(String, vpr_data::Dataset)> = Vec::new();
    for name in report.examples.iter().map(|e| &e.dataset) {
        if datasets.iter().any(|(n, _)| n == name) {
            continue;
        }
        let opened = manifests
            .dataset(name)
            .map_err(anyhow::Error::from)
            .and_then(|entry| {
                Ok(vpr_data::Dataset::open_with(
                    &root.join(&entry.folder),
                    entry.gaps(),
                )?)
            });
        match opened {
            Ok(ds) => datasets.push((name.clone(), ds)),
            Err(e) => {
                ctx.say(format!(
                    "match panels not drawn: dataset {name} cannot be opened under {} ({e:#})",
                    root.display()
                ));
                return Ok(());
            }
        }
    }
    let mut rows = Vec::new();
    for e in &report.examples {
        let Some((_, ds)) = datasets.iter().find(|(n, _)| *n == e.dataset) else {
            continue;
        };
        let stale = |what: &str, i: usize, n: usize| {
            anyhow::anyhow!(
                "{}: example of {} names {what} {i}, but the dataset has {n}; run `vpr evaluate` again",
                dir.join("report.json").display(),
                e.dataset
            )
        };
        fn pick(paths: &[PathBuf], i: usize) -> Option<&Path> {
            paths.get(i).map(PathBuf::as_path)
        }
        let reference = |r: usize, ok: bool, who: &str| -> Result<ExampleTile<'_>> {
            Ok(ExampleTile {
                image: Some(pick(ds.refs(), r).ok_or_else(|| stale("reference", r, ds.n_refs()))?),
                caption: [
                    format!("{who}: ref {r}"),
                    if ok { "correct" } else { "wrong" }.into(),
                ],
                correct: Some(ok),
            })
        };
        let mut tiles = vec![
            ExampleTile {
                image: Some(
                    pick(ds.queries(), e.query)
                        .ok_or_else(|| stale("query", e.query, ds.n_queries()))?,
                ),
                caption: [format!("query {}", e.query), String::new()],
                correct: None,
            },
            reference(e.base_top1, e.base_correct, &report.base)?,
            reference(e.ours_top1, e.ours_correct, "ours")?,
        ];
        tiles.push(match e.correct {
            Some(r) => reference(r, true, "correct")?,
            None => ExampleTile {
                image: None,
                caption: ["no correct reference".into(), String::new()],
                correct: Some(false),
            },
        });
        rows.push(ExampleRow {
            label: format!("{}\nours chose {}", e.dataset, e.chosen),
            tiles,
        });
    }
    let path = dir.join(format!("{}.png", report::EXAMPLES_FIGURE));
    let title = format!(
        "What matched: query | {}'s match | ours' match | correct",
        report.base
    );
    example_panels(&path, &title, &rows)?;
    ctx.say(format!("wrote {}", path.display()));
    Ok(())
}

/// Figs. 2–4 over every dataset's test split, in the experiment's order.
fn figures(ctx: &Context, dir: &Path, report: &Report) -> Result<()> {
    let traces = &report.table_two.traces;
    let spans: Vec<DatasetSpan<'_>> = traces
        .iter()
        .filter(|t| !t.queries.is_empty())
        .map(|t| DatasetSpan {
            name: &t.dataset,
            queries: t.queries.len(),
        })
        .collect();
    let chosen: Vec<usize> = traces
        .iter()
        .flat_map(|t| t.chosen.iter().copied())
        .collect();
    let candidates: Vec<&str> = report.candidates.iter().map(String::as_str).collect();
    let [(fig2, _), (fig3, _), (fig4, _)] = report::FIGURES;
    let average = format!("best average pair ({})", report.table_two.best_average_pair);
    let success = [
        traces.iter().flat_map(|t| t.ours.iter().copied()).collect(),
        traces
            .iter()
            .flat_map(|t| t.best_average_pair.iter().copied())
            .collect(),
    ];
    vpr_eval::success_strips(&dir.join(fig2), &spans, &["ours", &average], &success)?;
    vpr_eval::choice_per_query(&dir.join(fig3), &spans, &candidates, &chosen)?;
    vpr_eval::selection_share(&dir.join(fig4), &spans, &candidates, &chosen)?;
    ctx.say(format!(
        "wrote {fig2}, {fig3} and {fig4} (.svg, .png) in {}",
        dir.display()
    ));
    Ok(())
}
