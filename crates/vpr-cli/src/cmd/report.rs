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
    figures(ctx, dir, &report)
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
