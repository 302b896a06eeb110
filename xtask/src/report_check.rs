//! The end-to-end check of a reproduced report's uncertainty: `report.json` holds Table II over
//! all and over the curated test queries, every Recall@1 with an interval that contains it,
//! ours compared with every other strategy (an interval containing the difference and a
//! p-value in [0, 1]), and `report.md` says in a sentence what is significant.
//!
//! Read as untyped JSON on purpose: the check is of the file a user gets, not of the types
//! that wrote it.

use std::path::Path;

use anyhow::{Context as _, Result, bail, ensure};
use serde_json::Value;

/// The strategies ours is compared with in every row, as `report.json` names them.
const COMPARED: [&str; 4] = [
    "base",
    "best-average-pair",
    "best-dataset-pair",
    "all-fused",
];

/// `low ≤ x ≤ high` for an interval object `{low, high}`.
fn holds(interval: &Value, x: f64) -> Result<bool> {
    let end = |key: &str| {
        interval[key]
            .as_f64()
            .with_context(|| format!("interval without `{key}`: {interval}"))
    };
    Ok(end("low")? <= x && x <= end("high")?)
}

/// Checks one row: its cells' intervals and its comparisons.
fn check_row(table: &str, row: &Value) -> Result<()> {
    let name = row["name"].as_str().unwrap_or("?");
    let at = || format!("table `{table}`, row `{name}`");
    let cells = row["cells"]
        .as_array()
        .with_context(|| format!("{}: no cells", at()))?;
    for cell in cells {
        let recall = cell["recall"][0]
            .as_f64()
            .with_context(|| format!("{}: a cell without Recall@1", at()))?;
        let interval = &cell["recall_at_1_interval"];
        ensure!(
            holds(interval, recall)?,
            "{}: {}'s Recall@1 {recall} outside its interval {interval}",
            at(),
            cell["strategy"]
        );
    }
    let comparisons = row["comparisons"]
        .as_array()
        .with_context(|| format!("{}: no comparisons", at()))?;
    let against: Vec<&str> = comparisons
        .iter()
        .filter_map(|c| c["against"].as_str())
        .collect();
    ensure!(
        against == COMPARED,
        "{}: ours compared with {against:?}, not {COMPARED:?}",
        at()
    );
    for c in comparisons {
        let difference = c["difference"].as_f64().unwrap_or(f64::NAN);
        ensure!(
            holds(&c["interval"], difference)?,
            "{}: ours − {} = {difference} outside its interval {}",
            at(),
            c["against"],
            c["interval"]
        );
        let p = c["p_value"].as_f64().unwrap_or(f64::NAN);
        ensure!(
            (0.0..=1.0).contains(&p),
            "{}: p-value {p} outside [0, 1]",
            at()
        );
    }
    Ok(())
}

/// Checks `results/report.json` and `results/report.md`; returns how many intervals it checked.
pub fn check(results: &Path) -> Result<usize> {
    let path = results.join("report.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let report: Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let tables = report["table_two"]["tables"]
        .as_array()
        .with_context(|| format!("{}: no Table II tables", path.display()))?;
    let kinds: Vec<&str> = tables
        .iter()
        .filter_map(|t| t["queries"].as_str())
        .collect();
    let mut sorted = kinds.clone();
    sorted.sort_unstable();
    if sorted != ["all", "curated"] {
        bail!(
            "{}: Table II over {kinds:?}, not over all and curated test queries",
            path.display()
        );
    }
    let mut checked = 0;
    for (table, kind) in tables.iter().zip(&kinds) {
        for row in table["rows"].as_array().into_iter().flatten() {
            check_row(kind, row).with_context(|| path.display().to_string())?;
            checked += row["cells"].as_array().map_or(0, Vec::len)
                + row["comparisons"].as_array().map_or(0, Vec::len);
        }
    }
    let md_path = results.join("report.md");
    let md = std::fs::read_to_string(&md_path)
        .with_context(|| format!("cannot read {}", md_path.display()))?;
    ensure!(
        md.contains("At the 0.05 level, ours' mean Recall@1"),
        "{}: no sentence on significance under Table II",
        md_path.display()
    );
    Ok(checked)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A results folder with one row whose ours − base difference is `difference`.
    fn results(difference: f64) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let comparisons: Vec<Value> = COMPARED
            .iter()
            .map(|against| {
                serde_json::json!({
                    "against": against,
                    "difference": if *against == "base" { difference } else { 0.0 },
                    "interval": {"low": -0.1, "high": 0.1},
                    "only_a": 1, "only_b": 1, "p_value": 1.0
                })
            })
            .collect();
        let row = serde_json::json!({
            "name": "d",
            "cells": [{"strategy": "ours", "recall": [0.5, 0.6],
                       "recall_at_1_interval": {"low": 0.4, "high": 0.6}}],
            "comparisons": comparisons,
        });
        let report = serde_json::json!({"table_two": {"tables": [
            {"queries": "curated", "rows": [row.clone()]},
            {"queries": "all", "rows": [row]},
        ]}});
        std::fs::write(dir.path().join("report.json"), report.to_string()).unwrap();
        std::fs::write(
            dir.path().join("report.md"),
            "At the 0.05 level, ours' mean Recall@1 does not differ",
        )
        .unwrap();
        dir
    }

    #[test]
    fn a_report_whose_intervals_hold_passes_and_one_outside_fails() {
        assert_eq!(check(results(0.05).path()).unwrap(), 2 * (1 + 4));
        let err = check(results(0.2).path()).unwrap_err();
        assert!(
            format!("{err:#}").contains("ours − \"base\" = 0.2 outside its interval"),
            "{err:#}"
        );
    }
}
