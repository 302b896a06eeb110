//! `vpr report --results DIR`: renders `DIR/report.json` (with `costs.json` and, when
//! `cargo xtask reproduce` wrote it, `stage-times.json`) as `report.md`, CSV tables and figures.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result};
use clap::Args;
use serde::de::DeserializeOwned;
use vpr_data::atomic::write_atomic;
use vpr_eval::report::{self, Costs, Report, StageTime};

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
    let stages: Vec<StageTime> = read_json(&dir.join("stage-times.json"))?.unwrap_or_default();
    let files = [
        (
            "report.md",
            report::markdown(&report, costs.as_ref(), &stages),
        ),
        ("table1.csv", report::table_one_csv(&report)),
        ("table2.csv", report::table_two_csv(&report.table_two)),
        ("selection.csv", report::selection_csv(&report)),
    ];
    for (name, text) in files {
        let path = dir.join(name);
        write_atomic(&path, |w| w.write_all(text.as_bytes()))?;
        ctx.say(format!("wrote {}", path.display()));
    }
    Ok(())
}
