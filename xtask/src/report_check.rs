//! The end-to-end check of a reproduced report's uncertainty: `report.json` holds Table II over
//! all and over the curated test queries, every Recall@1 with an interval that contains it,
//! ours compared with every other strategy (an interval containing the difference and a
//! p-value in [0, 1]), ours over several seeds (a mean within their range), the gated
//! selector's column and abstention, and `report.md` says in a sentence what is significant.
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
    let seeds: Vec<f64> = row["ours_seeds"]["recall_at_1"]
        .as_array()
        .with_context(|| format!("{}: no seeds of ours", at()))?
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    let mean = row["ours_seeds"]["mean"].as_f64().unwrap_or(f64::NAN);
    let (low, high) = seeds
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &x| {
            (l.min(x), h.max(x))
        });
    ensure!(
        seeds.len() >= 2 && low <= mean && mean <= high,
        "{}: ours over seeds {seeds:?} with mean {mean}",
        at()
    );
    let abstention = row["abstention"].as_f64().unwrap_or(f64::NAN);
    ensure!(
        (0.0..=1.0).contains(&abstention),
        "{}: the gate's abstention {abstention} outside [0, 1]",
        at()
    );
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
    ensure!(
        report["table_two"]["strategies"]
            .as_array()
            .is_some_and(|s| s.iter().any(|s| s == "ours-gated"))
            && report["table_two"]["gate"]["threshold"].is_number(),
        "{}: no gated selector",
        path.display()
    );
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
    let level = report["table_two"]["bootstrap"]["level"]
        .as_f64()
        .with_context(|| format!("{}: no bootstrap level", path.display()))?;
    let sentence = format!("At the {:.2} level, ours' mean Recall@1", 1.0 - level);
    ensure!(
        md.contains(&sentence),
        "{}: no sentence on significance under Table II (`{sentence}`)",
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
            "ours_seeds": {"recall_at_1": [0.5, 0.45, 0.55], "mean": 0.5, "sd": 0.05},
            "abstention": 0.25,
        });
        let report = serde_json::json!({"table_two": {
            "bootstrap": {"level": 0.95},
            "strategies": ["ours", "ours-gated"],
            "gate": {"threshold": 0.5},
            "tables": [
                {"queries": "curated", "rows": [row.clone()]},
                {"queries": "all", "rows": [row]},
            ],
        }});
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
