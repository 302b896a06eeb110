//! The experiment report: what `report.json` holds (numbers computed from the stored
//! artifacts, byte-identical between runs), what `costs.json` and `stage-times.json` hold
//! (measured, so kept apart), and their rendering as Markdown and CSV.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};
use vpr_data::DatasetRole;
use vpr_labels::TableOne;

use crate::cost::{SharedPass, StrategyCost, TechniqueCost};
use crate::gate::Fallback;
use crate::stats::PairedDifference;
use crate::strategies::{COMPARED, Comparison, Row, RowKind, SequenceTable, Strategy, TableTwo};

/// One dataset of the experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    /// Its name in the manifest.
    pub name: String,
    /// Combined or unseen.
    pub role: DatasetRole,
    /// Queries.
    pub n_queries: usize,
    /// References.
    pub n_refs: usize,
    /// Queries per split, all and curated (the paper's Table I).
    pub table_one: TableOne,
}

/// Everything `report.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// The experiment's name.
    pub experiment: String,
    /// Its description from the manifest.
    pub description: String,
    /// The base technique.
    pub base: String,
    /// The technique whose descriptors feed the classifier.
    pub features: String,
    /// The candidate techniques, in the classifier's column order.
    pub candidates: Vec<String>,
    /// The datasets, in the experiment's order.
    pub datasets: Vec<DatasetInfo>,
    /// Table II and the comparisons beside it.
    pub table_two: TableTwo,
    /// A few test queries per dataset with what the base and ours matched, for the report's
    /// match panels (the paper's Figs. 1 and 3).
    #[serde(default)]
    pub examples: Vec<ExampleQuery>,
}

/// One test query of the report's match panels: query | base's match | ours' match | a correct
/// reference, with the technique ours chose.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ExampleQuery {
    /// The dataset.
    pub dataset: String,
    /// The query's index.
    pub query: usize,
    /// The candidate ours fused with the base for it.
    pub chosen: String,
    /// The base's top-1 reference.
    pub base_top1: usize,
    /// Ours' top-1 reference (the base fused with the chosen candidate).
    pub ours_top1: usize,
    /// The correct reference ours ranks highest; `None` when the query has no true match.
    pub correct: Option<usize>,
    /// Whether the base's top-1 is correct.
    pub base_correct: bool,
    /// Whether ours' top-1 is correct.
    pub ours_correct: bool,
}

/// One dataset's measured costs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetCosts {
    /// The dataset.
    pub dataset: String,
    /// The base first, then every candidate.
    pub techniques: Vec<TechniqueCost>,
    /// Milliseconds for the classifier's features and forward pass of one query.
    pub classifier_ms: f64,
    /// The network passes that describe several of the techniques at once.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub shared_passes: Vec<SharedPass>,
    /// Each strategy's cost per query.
    pub strategies: Vec<StrategyCost>,
}

/// Everything `costs.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Costs {
    /// Per dataset.
    pub datasets: Vec<DatasetCosts>,
}

/// One stage's wall time, as `cargo xtask reproduce` records it in `stage-times.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageTime {
    /// The stage.
    pub stage: String,
    /// Seconds it took.
    pub seconds: f64,
}

/// One strategy of an online run (`vpr localize --compare`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OnlineStrategy {
    /// `ours`, `static-pair` or `brute-force`.
    pub strategy: String,
    /// Queries localised.
    pub queries: usize,
    /// Share whose top-1 is correct; `None` without ground truth.
    pub recall_at_1: Option<f64>,
    /// Median milliseconds per query.
    pub p50_ms: f64,
    /// 95th-percentile milliseconds per query.
    pub p95_ms: f64,
    /// Mean milliseconds per query.
    pub mean_ms: f64,
}

/// What `online.json` holds: an online run over one dataset's queries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Online {
    /// The experiment.
    pub experiment: String,
    /// The reference dataset whose queries were localised.
    pub dataset: String,
    /// The candidate of the static pair compared.
    pub static_pair: String,
    /// Queries given.
    pub queries: usize,
    /// Queries that failed (undecodable images).
    pub failed: usize,
    /// Ours, then the static pair and brute force when compared.
    pub strategies: Vec<OnlineStrategy>,
}

/// The file stem of the match panels `vpr report` draws from [`Report::examples`] (PNG only:
/// they are photographs).
pub const EXAMPLES_FIGURE: &str = "fig1-matches";

/// The match panels' table and picture: per example query, what the base and ours matched.
fn examples_section(out: &mut String, report: &Report) {
    if report.examples.is_empty() {
        return;
    }
    let _ = writeln!(
        out,
        "\n## What matched\n\nA few test queries per dataset, in query order (where ours is right and \
         {base} wrong, and one where ours is wrong): the query, {base}'s top-1 reference, ours' \
         (the base fused with the technique it chose) and the correct reference ours ranks \
         highest.\n\n\
         | dataset | query | ours chose | {base}'s match | ours' match | correct |\n|---|---:|---|---:|---:|---:|",
        base = report.base
    );
    let verdict = |r: usize, ok: bool| format!("{r} {}", if ok { "✓" } else { "✗" });
    for e in &report.examples {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} |",
            e.dataset,
            e.query,
            e.chosen,
            verdict(e.base_top1, e.base_correct),
            verdict(e.ours_top1, e.ours_correct),
            e.correct
                .map_or_else(|| "none".to_owned(), |r| r.to_string())
        );
    }
    let _ = writeln!(
        out,
        "\n![query | {base}'s match | ours' match | correct]({EXAMPLES_FIGURE}.png)\n\n\
         Green frames are correct matches, red wrong ones (drawn by `vpr report` when the \
         datasets are in the data root).",
        base = report.base
    );
}

/// The figures the report links to, by file stem inside the results folder.
pub const FIGURES: [(&str, &str); 3] = [
    (
        "fig2-success",
        "Fig. 2: per test query, ours vs the best average pair (Recall@1)",
    ),
    (
        "fig3-choice",
        "Fig. 3: the technique ours chose per query along the test sets",
    ),
    (
        "fig4-selection",
        "Fig. 4: share of test queries for which ours chose each technique",
    ),
];

fn role_name(kind: RowKind) -> &'static str {
    match kind {
        RowKind::Dataset(DatasetRole::Combined) => "combined",
        RowKind::Dataset(DatasetRole::Unseen) => "unseen",
        RowKind::Combined => "pooled",
        RowKind::Mean => "mean",
    }
}

/// The column headings of `strategies`, the best average pair's with its candidate named.
fn strategy_headings(t: &TableTwo, strategies: &[Strategy]) -> Vec<String> {
    strategies
        .iter()
        .map(|s| match s {
            Strategy::BestAveragePair => format!("{} ({})", s.heading(), t.best_average_pair),
            _ => s.heading().to_owned(),
        })
        .collect()
}

/// Table II (Recall@N for the `n_index`-th N) over `rows` as a Markdown table; Recall@1 cells
/// carry their interval, and the Recall@1 table adds ours over every seed and the gated
/// selector's abstention where the report has them.
fn recall_table(out: &mut String, t: &TableTwo, rows: &[Row], n_index: usize) {
    let mut headings = strategy_headings(t, &t.strategies);
    let seeds = rows
        .iter()
        .find_map(|r| r.ours_seeds.as_ref())
        .map(|s| s.recall_at_1.len())
        .filter(|_| n_index == 0);
    if let Some(k) = seeds {
        headings.push(format!("ours, {k} seeds (mean ± sd)"));
    }
    let abstains = n_index == 0 && rows.iter().any(|r| r.abstention.is_some());
    if abstains {
        headings.push("gated: abstained".into());
    }
    let _ = writeln!(
        out,
        "| dataset | role | test queries | {} |",
        headings.join(" | ")
    );
    let _ = writeln!(out, "|---|---|---:|{}", "---:|".repeat(headings.len()));
    for row in rows {
        let name = match &row.dataset_pair {
            Some(pair) if !row.cells.is_empty() => format!("{} (own pair: {pair})", row.name),
            _ => row.name.clone(),
        };
        let mut cells: Vec<String> = row
            .cells
            .iter()
            .map(|c| match c.recall_at_1_interval {
                Some(i) if n_index == 0 => {
                    format!("{:.4} [{:.3}, {:.3}]", c.recall[0], i.low, i.high)
                }
                _ => format!("{:.4}", c.recall[n_index]),
            })
            .collect();
        if seeds.is_some() {
            cells.push(
                row.ours_seeds
                    .as_ref()
                    .map_or_else(|| "–".into(), |s| format!("{:.4} ± {:.4}", s.mean, s.sd)),
            );
        }
        if abstains {
            cells.push(
                row.abstention
                    .map_or_else(|| "–".into(), |a| format!("{a:.3}")),
            );
        }
        let _ = writeln!(
            out,
            "| {name} | {} | {} | {} |",
            role_name(row.kind),
            row.test_queries,
            cells.join(" | ")
        );
    }
}

/// A signed difference with its interval, as the comparison tables print it.
fn signed(d: &PairedDifference) -> String {
    format!(
        "{:+.4} [{:+.4}, {:+.4}]",
        d.difference, d.interval.low, d.interval.high
    )
}

/// Ours against each compared strategy in every row: the difference of Recall@1, its
/// paired-bootstrap interval and its p-value (McNemar's; for the mean row, the stratified
/// sign-flip test of the mean).
fn comparison_table(out: &mut String, rows: &[Row], compared: &[Strategy]) {
    let headings: Vec<String> = compared
        .iter()
        .map(|s| format!("ours − {}", s.heading()))
        .collect();
    let _ = writeln!(out, "| dataset | {} |", headings.join(" | "));
    let _ = writeln!(out, "|---|{}", "---:|".repeat(headings.len()));
    for row in rows {
        let cells: Vec<String> = row
            .comparisons
            .iter()
            .map(|c| {
                let d = &c.difference;
                format!(
                    "{} {} ({}:{})",
                    signed(d),
                    p_value(d.p_value),
                    d.only_a,
                    d.only_b
                )
            })
            .collect();
        if !cells.is_empty() {
            let _ = writeln!(out, "| {} | {} |", row.name, cells.join(" | "));
        }
    }
}

/// `p = 0.012`, or `p < 0.001`.
fn p_value(p: f64) -> String {
    if p < 0.001 {
        "p < 0.001".into()
    } else {
        format!("p = {p:.3}")
    }
}

/// Table II's strategies with sequence matching on top: each cell the single-frame Recall@1 of
/// the same test queries (from the table over all of them), an arrow, and the sequence's with
/// its interval; then ours against the others.
fn sequence_section(out: &mut String, t: &TableTwo, sequence: &SequenceTable) {
    let params = serde_json::to_value(&sequence.params).unwrap_or_default();
    let settings: Vec<String> = params
        .as_object()
        .into_iter()
        .flatten()
        .filter(|(k, _)| *k != "method")
        .map(|(k, v)| format!("{k} {v}"))
        .collect();
    let _ = writeln!(
        out,
        "\n## Sequence matching on top: `{}` ({})\n",
        sequence.params.method(),
        settings.join(", ")
    );
    let _ = writeln!(
        out,
        "Each sequential dataset's test queries matched as one stream, in order, after fusing as the strategy fuses (ours with the pair it chose for each query). Recall@1 over all test queries, frame by frame → with sequence matching [95 % interval]; the mean row is the mean of the dataset rows.\n"
    );
    let headings = strategy_headings(t, &sequence.strategies);
    let _ = writeln!(out, "| dataset | test queries | {} |", headings.join(" | "));
    let _ = writeln!(out, "|---|---:|{}", "---:|".repeat(headings.len()));
    let single = |row: &Row, strategy: Strategy| -> Option<f64> {
        if row.kind == RowKind::Mean {
            // The mean of the sequential datasets' single-frame figures.
            let names: Vec<&str> = sequence
                .rows
                .iter()
                .filter(|r| r.kind != RowKind::Mean)
                .map(|r| r.name.as_str())
                .collect();
            let values: Vec<f64> = t
                .all_rows()
                .iter()
                .filter(|r| names.contains(&r.name.as_str()))
                .filter_map(|r| r.cells.iter().find(|c| c.strategy == strategy))
                .map(|c| c.recall[0])
                .collect();
            return (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64);
        }
        let frames = t.all_rows().iter().find(|r| r.name == row.name)?;
        frames
            .cells
            .iter()
            .find(|c| c.strategy == strategy)
            .map(|c| c.recall[0])
    };
    for row in &sequence.rows {
        let cells: Vec<String> = row
            .cells
            .iter()
            .map(|c| {
                let before =
                    single(row, c.strategy).map_or_else(|| "–".to_owned(), |v| format!("{v:.4}"));
                match c.recall_at_1_interval {
                    Some(i) => format!(
                        "{before} → {:.4} [{:.3}, {:.3}]",
                        c.recall[0], i.low, i.high
                    ),
                    None => format!("{before} → {:.4}", c.recall[0]),
                }
            })
            .collect();
        let _ = writeln!(
            out,
            "| {} | {} | {} |",
            row.name,
            row.test_queries,
            cells.join(" | ")
        );
    }
    let compared: Vec<Strategy> = sequence
        .rows
        .iter()
        .find_map(|r| {
            (!r.comparisons.is_empty()).then(|| r.comparisons.iter().map(|c| c.against).collect())
        })
        .unwrap_or_default();
    if compared.is_empty() {
        return;
    }
    let _ = writeln!(
        out,
        "\nOurs with sequence matching against the others with it: the difference of Recall@1 [95 % interval], its p-value and the queries only ours / only the other localises.\n"
    );
    comparison_table(out, &sequence.rows, &compared);
}

/// The plain sentence under Table II: which of ours' differences are significant at
/// `alpha` (the bootstrap's `1 − level`), on the mean row and on each dataset.
pub fn significance_sentence(rows: &[Row], alpha: f64) -> String {
    let mut out = String::new();
    if let Some(mean) = rows.iter().find(|r| r.kind == RowKind::Mean)
        && !mean.comparisons.is_empty()
    {
        let (yes, no): (Vec<&Comparison>, Vec<&Comparison>) =
            mean.comparisons.iter().partition(|c| c.significant(alpha));
        let list = |cs: &[&Comparison]| -> String {
            let parts: Vec<String> = cs
                .iter()
                .map(|c| {
                    format!(
                        "{} ({}, {})",
                        c.against.heading(),
                        signed(&c.difference),
                        p_value(c.difference.p_value)
                    )
                })
                .collect();
            join_and(&parts)
        };
        let _ = write!(out, "At the {alpha:.2} level, ours' mean Recall@1 ");
        match (yes.is_empty(), no.is_empty()) {
            (false, false) => {
                let _ = write!(
                    out,
                    "differs significantly from {} and not from {}. ",
                    list(&yes),
                    list(&no)
                );
            }
            (false, true) => {
                let _ = write!(out, "differs significantly from {}. ", list(&yes));
            }
            _ => {
                let _ = write!(out, "does not differ significantly from {}. ", list(&no));
            }
        }
    }
    let per_dataset: Vec<String> = rows
        .iter()
        .filter(|r| matches!(r.kind, RowKind::Dataset(_)))
        .flat_map(|r| {
            r.comparisons
                .iter()
                .filter(|c| c.significant(alpha))
                .map(|c| {
                    format!(
                        "ours {} {} on {} ({})",
                        if c.difference.difference > 0.0 {
                            "beats"
                        } else {
                            "trails"
                        },
                        c.against.heading(),
                        r.name,
                        p_value(c.difference.p_value)
                    )
                })
        })
        .collect();
    let tests: usize = rows
        .iter()
        .filter(|r| matches!(r.kind, RowKind::Dataset(_)))
        .map(|r| r.comparisons.len())
        .sum();
    if per_dataset.is_empty() {
        let _ = write!(
            out,
            "On no single dataset is a difference significant (McNemar's exact test, each of the {tests} at {alpha:.2})."
        );
    } else {
        let _ = write!(
            out,
            "Significant on single datasets (McNemar's exact test, each of the {tests} at {alpha:.2}, uncorrected for their number): {}; every other dataset difference is not.",
            per_dataset.join("; ")
        );
    }
    out
}

/// What the seeds, the gate and the paper's §V-B count add under the first Table II.
fn selector_notes(out: &mut String, t: &TableTwo) {
    if let Some(s) = t.all_rows().iter().find_map(|r| r.ours_seeds.as_ref()) {
        let _ = writeln!(
            out,
            "\n`ours` is the deployed model (the experiment's seed); `ours, {} seeds` is the mean ± sample sd of ours' Recall@1 over classifiers trained with {} consecutive seeds, the deployed one among them.",
            s.recall_at_1.len(),
            s.recall_at_1.len()
        );
    }
    if let Some(g) = &t.gate {
        let fallback = match g.fallback {
            Fallback::Base => "the base alone".to_owned(),
            Fallback::BestAveragePair => format!("the best average pair ({})", t.best_average_pair),
        };
        let _ = writeln!(
            out,
            "\n`ours (gated)` runs ours' pair when the probability the classifier gives its choice is at least {:.4} and {fallback} otherwise: the threshold and fallback that localise the most of the combined datasets' {} validation queries ({:.4} there, ungated ours {:.4}; optimistic, as training stopped on the same queries).",
            g.threshold, g.validation_queries, g.validation_recall, g.validation_recall_ungated
        );
    }
    let o = &t.outside_top_three;
    let _ = writeln!(
        out,
        "\nAs in the paper's §V-B: of the {} curated training queries, {} can be localised only by pairs outside the three candidates ours chooses most ({}).",
        o.of,
        o.train_queries,
        o.most_chosen
            .iter()
            .map(|c| format!("`{c}`"))
            .collect::<Vec<_>>()
            .join(", ")
    );
}

/// `a`, `a and b`, `a, b and c`.
fn join_and(parts: &[String]) -> String {
    match parts {
        [] => String::new(),
        [one] => one.clone(),
        [init @ .., last] => format!("{} and {last}", init.join(", ")),
    }
}

/// The precision–recall summaries of every row and strategy as a Markdown table.
fn pr_table(out: &mut String, t: &TableTwo, rows: &[Row]) {
    let headings: Vec<&str> = t.strategies.iter().map(|s| s.heading()).collect();
    let _ = writeln!(out, "| dataset | {} |", headings.join(" | "));
    let _ = writeln!(out, "|---|{}", "---:|".repeat(headings.len()));
    for row in rows {
        let cells: Vec<String> = row
            .cells
            .iter()
            .map(|c| {
                c.pr.map_or_else(
                    || "–".to_owned(),
                    |p| format!("{:.3} / {:.3}", p.auc, p.recall_at_full_precision),
                )
            })
            .collect();
        let _ = writeln!(out, "| {} | {} |", row.name, cells.join(" | "));
    }
}

/// The network passes that describe several techniques at once, with their cost per query on
/// each dataset (nothing when no technique shares one).
fn shared_pass_lines(out: &mut String, costs: &Costs) {
    let mut passes: Vec<&[String]> = Vec::new();
    for d in &costs.datasets {
        for p in &d.shared_passes {
            if !passes.contains(&p.techniques.as_slice()) {
                passes.push(&p.techniques);
            }
        }
    }
    for techniques in passes {
        let per_dataset: Vec<String> = costs
            .datasets
            .iter()
            .filter_map(|d| {
                let p = d
                    .shared_passes
                    .iter()
                    .find(|p| p.techniques == techniques)?;
                Some(format!("{} {:.2}", d.dataset, p.describe_ms))
            })
            .collect();
        let _ = writeln!(
            out,
            "\nOne pass of their network describes {} together (ms per query: {}); a strategy that runs several of them counts the pass once. The figures above are each technique's pass alone.",
            techniques.join(", "),
            per_dataset.join(", ")
        );
    }
}

/// The online run's rows: each strategy's Recall@1 and per-query time.
fn online_table(out: &mut String, online: &Online) {
    let _ = writeln!(out, "\n## Online path (`vpr localize --compare`)\n");
    let _ = writeln!(
        out,
        "Every query of `{}` localised against its references, one strategy per pass: ours runs the base and the chosen technique; the static pair always fuses `{}`; brute force describes with every technique. Times are wall-clock per query on this machine, describing included.\n",
        online.dataset, online.static_pair
    );
    let _ = writeln!(
        out,
        "| strategy | queries | Recall@1 | p50 ms | p95 ms | mean ms |"
    );
    let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|");
    for s in &online.strategies {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:.2} | {:.2} | {:.2} |",
            s.strategy,
            s.queries,
            s.recall_at_1
                .map_or_else(|| "–".to_owned(), |r| format!("{r:.4}")),
            s.p50_ms,
            s.p95_ms,
            s.mean_ms
        );
    }
    let mean = |name: &str| {
        online
            .strategies
            .iter()
            .find(|s| s.strategy == name)
            .map(|s| s.mean_ms)
    };
    if let (Some(ours), Some(brute)) = (mean("ours"), mean("brute-force"))
        && ours > 0.0
    {
        let _ = writeln!(
            out,
            "\nBrute force costs {:.2}× ours per query (means).",
            brute / ours
        );
    }
    if online.failed > 0 {
        let _ = writeln!(
            out,
            "\n{} of {} queries failed.",
            online.failed, online.queries
        );
    }
}

/// The report as Markdown: the tables of `report`, then the measured costs and stage times
/// when given.
pub fn markdown(
    report: &Report,
    costs: Option<&Costs>,
    online: Option<&Online>,
    stages: &[StageTime],
) -> String {
    let mut out = String::new();
    let t = &report.table_two;
    let _ = writeln!(out, "# Experiment `{}`\n", report.experiment);
    let _ = writeln!(out, "{}\n", report.description.trim());
    let _ = writeln!(
        out,
        "Base technique: `{}`. Candidates: {}. Classifier features: `{}` descriptors.\n",
        report.base,
        report
            .candidates
            .iter()
            .map(|c| format!("`{c}`"))
            .collect::<Vec<_>>()
            .join(", "),
        report.features
    );

    let _ = writeln!(out, "## Table I: queries per split\n");
    let _ = writeln!(
        out,
        "Curated: the queries some pair localises. Training and validation use only those; Table II follows over all test queries and over the curated ones.\n"
    );
    let _ = writeln!(
        out,
        "| dataset | role | queries | refs | train | val | test | curated train | curated val | curated test |"
    );
    let _ = writeln!(out, "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for d in &report.datasets {
        let _ = writeln!(out, "| {} |", table_one_cells(d).join(" | "));
    }

    let level = t.bootstrap.level;
    for (k, table) in t.tables.iter().enumerate() {
        let _ = writeln!(
            out,
            "\n## Table II{}: Recall@1 on the test splits, {}\n",
            if k == 0 { "" } else { " again" },
            table.queries.title()
        );
        if k == 0 {
            let _ = writeln!(
                out,
                "`pooled` is every combined dataset's test split together; `mean` is the mean of the dataset rows (pooled excluded), as in the paper. The oracle takes, per query, the pair that ranks a correct reference best (it needs the ground truth). Brackets: {:.0} % percentile-bootstrap intervals ({} resamples of each row's test queries, seed {}; the mean row resamples each dataset within itself).\n",
                100.0 * level,
                t.bootstrap.resamples,
                t.bootstrap.seed
            );
        }
        recall_table(&mut out, t, &table.rows, 0);
        let _ = writeln!(
            out,
            "\n### Ours against the others ({})\n\nDifference of Recall@1 with its {:.0} % paired-bootstrap interval, McNemar's exact p and the discordant queries (only ours : only the other). The mean row's difference is the mean of the dataset rows', its p the stratified sign-flip test of that mean ({} draws), its discordant counts those of every dataset.\n",
            table.queries.title(),
            100.0 * level,
            t.bootstrap.resamples
        );
        comparison_table(&mut out, &table.rows, &COMPARED);
        let _ = writeln!(out, "\n{}", significance_sentence(&table.rows, 1.0 - level));
        if k == 0 {
            selector_notes(&mut out, t);
        }
        for (i, n) in t.recall_at.iter().enumerate().skip(1) {
            let _ = writeln!(out, "\n### Recall@{n} ({})\n", table.queries.title());
            recall_table(&mut out, t, &table.rows, i);
        }
    }

    if let Some(sequence) = &t.sequence {
        sequence_section(&mut out, t, sequence);
    }

    let _ = writeln!(out, "\n## Precision–recall of the top-1 retrievals\n");
    let _ = writeln!(
        out,
        "As VPR-Bench reports them, over all test queries: AUC of the precision–recall curve / recall at 100 % precision, thresholding each query's top-1 score (the fused score for fusions). `–` where no top-1 is correct.\n"
    );
    pr_table(&mut out, t, t.all_rows());

    if let Some(costs) = costs {
        let _ = writeln!(out, "\n## Compute per query (ms, measured)\n");
        let _ = writeln!(
            out,
            "Describing one query and matching it against every reference, for each technique a strategy runs; ours adds the classifier.\n"
        );
        // Headings from the costs themselves, so that costs.json and report.json of different
        // runs can never misalign.
        let strategies: Vec<Strategy> = costs
            .datasets
            .first()
            .map(|d| d.strategies.iter().map(|s| s.strategy).collect())
            .unwrap_or_default();
        let headings: Vec<&str> = strategies.iter().map(|s| s.heading()).collect();
        let _ = writeln!(out, "| dataset | {} |", headings.join(" | "));
        let _ = writeln!(out, "|---|{}", "---:|".repeat(headings.len()));
        for d in &costs.datasets {
            let cells: Vec<String> = d
                .strategies
                .iter()
                .map(|s| format!("{:.2}", s.ms))
                .collect();
            let _ = writeln!(out, "| {} | {} |", d.dataset, cells.join(" | "));
        }
        let _ = writeln!(out, "\nPer technique (describe + match ms):\n");
        let _ = writeln!(out, "| dataset | {} |", {
            let mut names = vec![report.base.as_str()];
            names.extend(report.candidates.iter().map(String::as_str));
            names.join(" | ")
        });
        let _ = writeln!(out, "|---|{}", "---:|".repeat(report.candidates.len() + 1));
        for d in &costs.datasets {
            let cells: Vec<String> = d
                .techniques
                .iter()
                .map(|c| format!("{:.2} + {:.2}", c.describe_ms, c.match_ms))
                .collect();
            let _ = writeln!(out, "| {} | {} |", d.dataset, cells.join(" | "));
        }
        shared_pass_lines(&mut out, costs);
    }

    if let Some(online) = online {
        online_table(&mut out, online);
    }

    let _ = writeln!(out, "\n## Technique selection\n");
    let _ = writeln!(
        out,
        "Share of test queries for which ours chose each candidate:\n"
    );
    let _ = writeln!(out, "| dataset | {} |", report.candidates.join(" | "));
    let _ = writeln!(out, "|---|{}", "---:|".repeat(report.candidates.len()));
    for trace in &t.traces {
        let cells: Vec<String> = trace
            .chosen_share
            .iter()
            .map(|s| format!("{s:.3}"))
            .collect();
        let _ = writeln!(out, "| {} | {} |", trace.dataset, cells.join(" | "));
    }
    for (stem, caption) in FIGURES {
        let _ = writeln!(
            out,
            "\n![{caption}]({stem}.svg)\n\n{caption} ([PNG]({stem}.png))"
        );
    }
    examples_section(&mut out, report);

    if !stages.is_empty() {
        let _ = writeln!(out, "\n## Stage times\n");
        let _ = writeln!(out, "| stage | seconds |");
        let _ = writeln!(out, "|---|---:|");
        for s in stages {
            let _ = writeln!(out, "| {} | {:.1} |", s.stage, s.seconds);
        }
    }
    out
}

/// The name of a serialised enum value (`all`, `best-average-pair`).
fn kebab(value: impl Serialize) -> String {
    serde_json::to_value(value)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default()
}

/// Table II as CSV: a line per table, row, strategy and N; the interval on Recall@1's lines.
pub fn table_two_csv(t: &TableTwo) -> String {
    let mut out = String::from(
        "queries,row,kind,test_queries,strategy,n,recall,recall_low,recall_high,pr_auc,recall_at_full_precision\n",
    );
    for table in &t.tables {
        for row in &table.rows {
            for cell in &row.cells {
                for (n, r) in t.recall_at.iter().zip(&cell.recall) {
                    let (low, high) = match cell.recall_at_1_interval {
                        Some(i) if *n == 1 => (i.low.to_string(), i.high.to_string()),
                        _ => (String::new(), String::new()),
                    };
                    let (auc, full) = cell.pr.map_or((String::new(), String::new()), |p| {
                        (p.auc.to_string(), p.recall_at_full_precision.to_string())
                    });
                    let _ = writeln!(
                        out,
                        "{},{},{},{},{},{n},{r},{low},{high},{auc},{full}",
                        kebab(table.queries),
                        row.name,
                        role_name(row.kind),
                        row.test_queries,
                        kebab(cell.strategy),
                    );
                }
            }
        }
    }
    out
}

/// Ours' paired comparisons as CSV: a line per table, row and compared strategy.
pub fn comparisons_csv(t: &TableTwo) -> String {
    let mut out =
        String::from("queries,row,kind,against,difference,low,high,only_ours,only_other,p_value\n");
    for table in &t.tables {
        for row in &table.rows {
            for c in &row.comparisons {
                let d = &c.difference;
                let _ = writeln!(
                    out,
                    "{},{},{},{},{},{},{},{},{},{}",
                    kebab(table.queries),
                    row.name,
                    role_name(row.kind),
                    kebab(c.against),
                    d.difference,
                    d.interval.low,
                    d.interval.high,
                    d.only_a,
                    d.only_b,
                    d.p_value
                );
            }
        }
    }
    out
}

/// One dataset's Table I cells: name, role, queries, refs, then all and curated counts.
fn table_one_cells(d: &DatasetInfo) -> [String; 10] {
    let (a, c) = (d.table_one.all, d.table_one.curated);
    [
        d.name.clone(),
        role_name(RowKind::Dataset(d.role)).to_owned(),
        d.n_queries.to_string(),
        d.n_refs.to_string(),
        a.train.to_string(),
        a.val.to_string(),
        a.test.to_string(),
        c.train.to_string(),
        c.val.to_string(),
        c.test.to_string(),
    ]
}

/// Table I as CSV.
pub fn table_one_csv(report: &Report) -> String {
    let mut out = String::from(
        "dataset,role,queries,refs,train,val,test,curated_train,curated_val,curated_test\n",
    );
    for d in &report.datasets {
        let _ = writeln!(out, "{}", table_one_cells(d).join(","));
    }
    out
}

/// The choice shares as CSV: a line per dataset and candidate.
pub fn selection_csv(report: &Report) -> String {
    let mut out = String::from("dataset,candidate,share\n");
    for trace in &report.table_two.traces {
        for (c, share) in report.candidates.iter().zip(&trace.chosen_share) {
            let _ = writeln!(out, "{},{c},{share}", trace.dataset);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gate::Gate;
    use crate::pr::PrSummary;
    use crate::stats::{BootstrapParams, Interval};
    use crate::strategies::{
        Cell, OutsideTopThree, QueryTrace, RecallTable, Row, SeedSpread, TestQueries,
    };
    use vpr_labels::SplitCounts;

    /// Ours against every compared strategy: `difference` with `p`, the same for each.
    fn comparisons(difference: f64, low: f64, high: f64, p_value: f64) -> Vec<Comparison> {
        COMPARED
            .iter()
            .map(|&against| Comparison {
                against,
                difference: PairedDifference {
                    difference,
                    interval: Interval { low, high },
                    only_a: 3,
                    only_b: 1,
                    p_value,
                },
            })
            .collect()
    }

    fn report() -> Report {
        let cells = |r: f64| -> Vec<Cell> {
            Strategy::ALL
                .iter()
                .map(|&strategy| Cell {
                    strategy,
                    recall: vec![r, 1.0, 1.0, 1.0],
                    recall_at_1_interval: Some(Interval {
                        low: 0.25,
                        high: 0.75,
                    }),
                    pr: Some(PrSummary {
                        auc: 0.75,
                        recall_at_full_precision: 0.25,
                    }),
                })
                .collect()
        };
        Report {
            experiment: "x".into(),
            description: "An experiment.".into(),
            base: "b".into(),
            features: "b".into(),
            candidates: vec!["c0".into(), "c1".into()],
            datasets: vec![DatasetInfo {
                name: "d".into(),
                role: DatasetRole::Combined,
                n_queries: 10,
                n_refs: 12,
                table_one: TableOne {
                    all: SplitCounts {
                        train: 6,
                        val: 2,
                        test: 2,
                    },
                    curated: SplitCounts {
                        train: 5,
                        val: 2,
                        test: 2,
                    },
                },
            }],
            table_two: TableTwo {
                recall_at: vec![1, 5, 10, 20],
                candidates: vec!["c0".into(), "c1".into()],
                best_average_pair: "c1".into(),
                strategies: Strategy::ALL.to_vec(),
                bootstrap: BootstrapParams::default(),
                gate: Some(Gate {
                    threshold: 0.5,
                    fallback: Fallback::BestAveragePair,
                    validation_queries: 4,
                    validation_recall: 0.75,
                    validation_recall_ungated: 0.5,
                }),
                outside_top_three: OutsideTopThree {
                    most_chosen: vec!["c0".into(), "c1".into()],
                    train_queries: 0,
                    of: 5,
                },
                tables: vec![RecallTable {
                    queries: TestQueries::All,
                    rows: vec![
                        Row {
                            name: "d".into(),
                            kind: RowKind::Dataset(DatasetRole::Combined),
                            test_queries: 2,
                            dataset_pair: Some("c0".into()),
                            cells: cells(0.5),
                            comparisons: comparisons(0.25, 0.05, 0.45, 0.01),
                            ours_seeds: Some(SeedSpread {
                                recall_at_1: vec![0.5, 0.4, 0.6],
                                mean: 0.5,
                                sd: 0.1,
                            }),
                            abstention: Some(0.5),
                        },
                        Row {
                            name: "mean".into(),
                            kind: RowKind::Mean,
                            test_queries: 2,
                            dataset_pair: None,
                            cells: cells(0.5),
                            comparisons: comparisons(0.25, -0.05, 0.45, 0.2),
                            ours_seeds: None,
                            abstention: Some(0.25),
                        },
                    ],
                }],
                traces: vec![QueryTrace {
                    dataset: "d".into(),
                    queries: vec![8, 9],
                    chosen: vec![0, 1],
                    ours: vec![true, false],
                    best_average_pair: vec![false, false],
                    chosen_share: vec![0.5, 0.5],
                }],
                sequence: None,
                shortlist: None,
            },
            examples: Vec::new(),
        }
    }

    #[test]
    fn json_round_trips() {
        let r = report();
        let json = serde_json::to_string(&r).unwrap();
        assert_eq!(serde_json::from_str::<Report>(&json).unwrap(), r);
    }

    #[test]
    fn the_papers_protocol_renders_without_the_gate_or_seeds() {
        let mut r = report();
        let t = &mut r.table_two;
        t.strategies = Strategy::PAPER.to_vec();
        t.gate = None;
        for table in &mut t.tables {
            table.queries = TestQueries::Curated;
            for row in &mut table.rows {
                row.cells.retain(|c| c.strategy != Strategy::OursGated);
                row.ours_seeds = None;
                row.abstention = None;
            }
        }
        let md = markdown(&r, None, None, &[]);
        let header = md
            .lines()
            .find(|l| l.starts_with("| dataset | role | test queries |"))
            .unwrap();
        let row = md.lines().find(|l| l.starts_with("| d (own pair")).unwrap();
        // Six strategies after the three leading columns, in the heading and in the row alike.
        assert_eq!(header.matches(" | ").count(), 3 + 6 - 1, "{header}");
        assert_eq!(
            row.matches(" | ").count(),
            header.matches(" | ").count(),
            "{row}"
        );
        assert!(
            !md.contains("ours (gated)") && !md.contains("seeds (mean"),
            "{md}"
        );
        assert!(md.contains("Recall@1 on the test splits, curated test queries"));
    }

    #[test]
    fn markdown_and_csv_hold_the_cells() {
        let r = report();
        let online = Online {
            experiment: "x".into(),
            dataset: "d".into(),
            static_pair: "c1".into(),
            queries: 2,
            failed: 0,
            strategies: vec![
                OnlineStrategy {
                    strategy: "ours".into(),
                    queries: 2,
                    recall_at_1: Some(0.5),
                    p50_ms: 10.0,
                    p95_ms: 12.0,
                    mean_ms: 11.0,
                },
                OnlineStrategy {
                    strategy: "brute-force".into(),
                    queries: 2,
                    recall_at_1: Some(0.5),
                    p50_ms: 40.0,
                    p95_ms: 50.0,
                    mean_ms: 44.0,
                },
            ],
        };
        let md = markdown(
            &r,
            None,
            Some(&online),
            &[StageTime {
                stage: "labels".into(),
                seconds: 2.25,
            }],
        );
        assert!(
            md.contains(
                "| d (own pair: c0) | combined | 2 | 0.5000 [0.250, 0.750] | 0.5000 [0.250, 0.750] |"
            ),
            "{md}"
        );
        // Seven strategies, then ours over three seeds and the abstention.
        assert!(
            md.contains("| 0.5000 [0.250, 0.750] | 0.5000 ± 0.1000 | 0.500 |"),
            "{md}"
        );
        assert!(
            md.contains("| mean | mean | 2 |") && md.contains("| – | 0.250 |"),
            "{md}"
        );
        assert!(
            md.contains("at least 0.5000 and the best average pair (c1) otherwise"),
            "{md}"
        );
        assert!(md.contains("of the 5 curated training queries, 0 can be localised only"));
        assert!(
            md.contains("| d | +0.2500 [+0.0500, +0.4500] p = 0.010 (3:1) |")
                && md.contains("| mean | +0.2500 [-0.0500, +0.4500] p = 0.200 (3:1) |"),
            "{md}"
        );
        assert!(
            md.contains("At the 0.05 level, ours' mean Recall@1 does not differ significantly from base (+0.2500 [-0.0500, +0.4500], p = 0.200), "),
            "{md}"
        );
        assert!(
            md.contains("Significant on single datasets (McNemar's exact test, each of the 4 at 0.05, uncorrected for their number): ours beats base on d (p = 0.010); ours beats best average pair on d"),
            "{md}"
        );
        assert!(md.contains("best average pair (c1)"));
        assert!(
            md.contains("| ours | 2 | 0.5000 | 10.00 | 12.00 | 11.00 |"),
            "{md}"
        );
        assert!(
            md.contains("Brute force costs 4.00× ours per query"),
            "{md}"
        );
        assert!(md.contains("| d | 0.750 / 0.250 | 0.750 / 0.250 |"), "{md}");
        assert!(md.contains("| d | combined | 10 | 12 | 6 | 2 | 2 | 5 | 2 | 2 |"));
        assert!(md.contains("| labels | 2.2 |") || md.contains("| labels | 2.3 |"));
        let csv = table_two_csv(&r.table_two);
        assert!(
            csv.starts_with("queries,row,kind,test_queries,strategy,n,recall,recall_low,recall_high,pr_auc,recall_at_full_precision\nall,d,combined,2,base,1,0.5,0.25,0.75,0.75,0.25\nall,d,combined,2,base,5,1,,,0.75,0.25\n"),
            "{csv}"
        );
        let comparisons = comparisons_csv(&r.table_two);
        assert_eq!(comparisons.lines().count(), 1 + 2 * COMPARED.len());
        assert_eq!(
            comparisons.lines().nth(1),
            Some("all,d,combined,base,0.25,0.05,0.45,3,1,0.01")
        );
        assert_eq!(csv.lines().count(), 1 + 2 * 7 * 4);
        assert_eq!(
            selection_csv(&r),
            "dataset,candidate,share\nd,c0,0.5\nd,c1,0.5\n"
        );
        assert_eq!(
            table_one_csv(&r).lines().nth(1),
            Some("d,combined,10,12,6,2,2,5,2,2")
        );
    }
}
