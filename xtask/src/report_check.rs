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

/// The strategies ours is compared with in the sequence rows (no dataset-specific pair).
const SEQUENCE_COMPARED: [&str; 3] = ["base", "best-average-pair", "all-fused"];

/// Checks a row's cells (each Recall@1 inside its interval) and its comparisons of ours (with
/// `compared`, in order, each difference inside its interval, a p-value in [0, 1]).
fn check_intervals(table: &str, row: &Value, compared: &[&str]) -> Result<()> {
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
        against == compared,
        "{}: ours compared with {against:?}, not {compared:?}",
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

/// Checks one row of Table II: its cells' intervals and comparisons, ours' seeds and the gate.
fn check_row(table: &str, row: &Value) -> Result<()> {
    check_intervals(table, row, &COMPARED)?;
    let name = row["name"].as_str().unwrap_or("?");
    let at = || format!("table `{table}`, row `{name}`");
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
    // Sequence rows, when the experiment asks for them, hold their estimates the same way.
    if let Some(sequence) = report["table_two"].get("sequence") {
        let rows = sequence["rows"].as_array().map_or(&[][..], Vec::as_slice);
        ensure!(
            rows.iter().any(|r| r["name"] == "mean") && rows.len() > 1,
            "{}: sequence rows without a dataset or the mean row",
            path.display()
        );
        for row in rows {
            check_intervals("sequence", row, &SEQUENCE_COMPARED)
                .with_context(|| path.display().to_string())?;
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

/// Checks `results/costs.json` for techniques that read one network: every dataset lists at
/// least `min_passes` shared passes of two or more techniques, each technique of a pass names
/// the others in `shares_pass_with`, and fusing everything costs that pass once (so less than
/// every technique's own describing and matching summed). Returns the passes checked.
pub fn check_costs(results: &Path, min_passes: usize) -> Result<usize> {
    let path = results.join("costs.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let costs: Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let mut checked = 0;
    for d in costs["datasets"].as_array().into_iter().flatten() {
        let at = || format!("{}: dataset {}", path.display(), d["dataset"]);
        let passes = d["shared_passes"].as_array().cloned().unwrap_or_default();
        ensure!(
            passes.len() >= min_passes,
            "{}: {} shared passes, expected at least {min_passes}",
            at(),
            passes.len()
        );
        let techniques = d["techniques"].as_array().cloned().unwrap_or_default();
        let total = |t: &Value| {
            t["describe_ms"].as_f64().unwrap_or(0.0) + t["match_ms"].as_f64().unwrap_or(0.0)
        };
        let mut saved = 0.0;
        for pass in &passes {
            let names: Vec<&str> = pass["techniques"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(Value::as_str)
                .collect();
            let pass_ms = pass["describe_ms"].as_f64().unwrap_or(0.0);
            ensure!(
                names.len() >= 2 && pass_ms > 0.0,
                "{}: a shared pass {pass}",
                at()
            );
            for name in &names {
                let t = techniques
                    .iter()
                    .find(|t| t["technique"] == *name)
                    .with_context(|| format!("{}: {name} of a shared pass has no cost", at()))?;
                let partners: Vec<&str> = t["shares_pass_with"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .filter_map(Value::as_str)
                    .collect();
                let others: Vec<&str> = names.iter().copied().filter(|n| n != name).collect();
                ensure!(
                    partners == others,
                    "{}: {name} shares its pass with {partners:?}, not {others:?}",
                    at()
                );
                saved += t["describe_ms"].as_f64().unwrap_or(0.0);
            }
            saved -= pass_ms;
            checked += 1;
        }
        let all = d["strategies"]
            .as_array()
            .into_iter()
            .flatten()
            .find(|s| s["strategy"] == "all-fused")
            .and_then(|s| s["ms"].as_f64())
            .with_context(|| format!("{}: no cost of all-fused", at()))?;
        let every: f64 = techniques.iter().map(total).sum();
        ensure!(
            (all - (every - saved)).abs() <= 1e-9 * every.max(1.0),
            "{}: all-fused costs {all} ms, not every technique's {every} ms less the {saved} ms its shared passes save",
            at()
        );
    }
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

    /// A costs.json of one dataset: `b` alone, `x` and `y` from one pass of 7 ms; fusing all
    /// costs `all_ms`.
    fn costs(all_ms: f64, partners_of_x: &[&str]) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let costs = serde_json::json!({"datasets": [{
            "dataset": "d",
            "techniques": [
                {"technique": "b", "describe_ms": 1.0, "match_ms": 0.5, "source": "measured"},
                {"technique": "x", "describe_ms": 5.0, "match_ms": 0.5, "source": "measured",
                 "shares_pass_with": partners_of_x},
                {"technique": "y", "describe_ms": 6.0, "match_ms": 0.5, "source": "measured",
                 "shares_pass_with": ["x"]},
            ],
            "classifier_ms": 0.1,
            "shared_passes": [{"techniques": ["x", "y"], "describe_ms": 7.0}],
            "strategies": [{"strategy": "all-fused", "ms": all_ms}],
        }]});
        std::fs::write(dir.path().join("costs.json"), costs.to_string()).unwrap();
        dir
    }

    #[test]
    fn a_shared_pass_must_be_counted_once() {
        // 1.5 + 0.5 + 0.5 + 7 = 9.5, where the passes apart would cost 13.5.
        assert_eq!(check_costs(costs(9.5, &["y"]).path(), 1).unwrap(), 1);
        let err = check_costs(costs(13.5, &["y"]).path(), 1).unwrap_err();
        assert!(err.to_string().contains("less the 4 ms"), "{err}");
        let err = check_costs(costs(9.5, &[]).path(), 1).unwrap_err();
        assert!(
            err.to_string().contains("x shares its pass with []"),
            "{err}"
        );
        let err = check_costs(costs(9.5, &["y"]).path(), 2).unwrap_err();
        assert!(err.to_string().contains("expected at least 2"), "{err}");
    }
}
