//! The strategies of the paper's Table II and the comparisons beside it, evaluated on every
//! dataset's test split from the similarity matrices, the ground truth and the classifier's
//! choices.
//!
//! A *pair* is the multi-process fusion of the base with one candidate. The strategies:
//! the base alone; the best average training pair (one candidate for every dataset, the highest
//! Recall@1 over the combined training queries); the best dataset-specific pair (chosen on each
//! dataset's own training split; unseen datasets take the best average pair); ours (the pair
//! the classifier predicts, per query); the oracle (per query, the pair that ranks a correct
//! reference best, which needs the ground truth); and brute-force fusion of every technique.

use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};
use vpr_data::{DatasetRole, GroundTruth, Splits};
use vpr_fusion::{argmax, fuse};

use crate::pr::{PrSummary, pr_summary};
use crate::{EvalError, rank_of_first_correct};

/// The recall cut-offs of the report, as VPR-Bench and the paper give them.
pub const RECALL_AT: [usize; 4] = [1, 5, 10, 20];

/// One way of choosing what to run and fuse for a query.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Strategy {
    /// The base technique alone.
    Base,
    /// The pair with the highest Recall@1 over the combined training queries.
    BestAveragePair,
    /// The pair with the highest Recall@1 on the dataset's own training split.
    BestDatasetPair,
    /// The pair the classifier predicts for each query.
    Ours,
    /// The pair that ranks a correct reference best for each query (ground truth needed).
    Oracle,
    /// Multi-process fusion of the base and every candidate.
    AllFused,
}

impl Strategy {
    /// Every strategy, in the report's column order.
    pub const ALL: [Strategy; 6] = [
        Strategy::Base,
        Strategy::BestAveragePair,
        Strategy::BestDatasetPair,
        Strategy::Ours,
        Strategy::Oracle,
        Strategy::AllFused,
    ];

    /// The column heading used in tables.
    pub fn heading(self) -> &'static str {
        match self {
            Strategy::Base => "base",
            Strategy::BestAveragePair => "best average pair",
            Strategy::BestDatasetPair => "best dataset pair",
            Strategy::Ours => "ours",
            Strategy::Oracle => "oracle",
            Strategy::AllFused => "MPF of all",
        }
    }
}

/// What one strategy gives one query.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Outcome {
    /// Rank (0 = first) of the best-ranked correct reference; `None` without a true match.
    pub rank: Option<usize>,
    /// The score of the top-ranked reference (the fused score for fusions).
    pub top1_score: f32,
}

impl Outcome {
    /// Whether a correct reference is among the first `n`.
    pub fn hit(&self, n: usize) -> bool {
        self.rank.is_some_and(|r| r < n)
    }
}

/// One dataset's inputs: every technique's matrix on it, its ground truth, its splits and the
/// classifier's choice per query.
#[derive(Debug, Clone)]
pub struct DatasetInput<'a> {
    /// The dataset's name.
    pub name: String,
    /// Combined (split) or unseen (test only).
    pub role: DatasetRole,
    /// The base technique's query×reference matrix.
    pub base: ArrayView2<'a, f32>,
    /// Each candidate's matrix, in the experiment's candidate order.
    pub candidates: Vec<ArrayView2<'a, f32>>,
    /// The ground truth.
    pub ground_truth: &'a GroundTruth,
    /// Its query splits.
    pub splits: Splits,
    /// The candidate (index) the classifier chose for each query.
    pub chosen: Vec<usize>,
}

/// The outcomes of every query of one dataset under the base, each pair and all fused.
#[derive(Debug, Clone)]
pub struct DatasetOutcomes {
    /// The base alone, per query.
    pub base: Vec<Outcome>,
    /// `pairs[c][q]`: MPF of the base and candidate `c` on query `q`.
    pub pairs: Vec<Vec<Outcome>>,
    /// MPF of the base and every candidate, per query.
    pub all_fused: Vec<Outcome>,
}

/// The outcome of every row of `scores`.
fn outcomes(scores: ArrayView2<'_, f32>, gt: &GroundTruth) -> Vec<Outcome> {
    scores
        .outer_iter()
        .enumerate()
        .map(|(q, row)| Outcome {
            rank: rank_of_first_correct(row, gt.correct(q)),
            top1_score: argmax(row).map_or(f32::NEG_INFINITY, |r| row[r]),
        })
        .collect()
}

impl DatasetOutcomes {
    /// Fuses and ranks every pair and all techniques of `input`.
    pub fn compute(input: &DatasetInput<'_>) -> Result<Self, EvalError> {
        let rows = input.base.nrows();
        if rows != input.ground_truth.n_queries() {
            return Err(EvalError::QueryCount {
                rows,
                n_queries: input.ground_truth.n_queries(),
                path: input.ground_truth.path().display().to_string(),
            });
        }
        if input.candidates.is_empty() {
            return Err(EvalError::NoCandidates);
        }
        if input.chosen.len() != rows {
            return Err(EvalError::ChoiceCount {
                dataset: input.name.clone(),
                chosen: input.chosen.len(),
                n_queries: rows,
            });
        }
        if let Some(&c) = input.chosen.iter().find(|&&c| c >= input.candidates.len()) {
            return Err(EvalError::ChoiceOutOfRange {
                dataset: input.name.clone(),
                chosen: c,
                n_candidates: input.candidates.len(),
            });
        }
        let fusion = |matrices: &[ArrayView2<'_, f32>]| -> Result<Array2<f32>, EvalError> {
            fuse(matrices).map_err(|source| EvalError::Fusion {
                dataset: input.name.clone(),
                source,
            })
        };
        let gt = input.ground_truth;
        let pairs = input
            .candidates
            .iter()
            .map(|c| Ok(outcomes(fusion(&[input.base, *c])?.view(), gt)))
            .collect::<Result<Vec<_>, EvalError>>()?;
        let mut everything = vec![input.base];
        everything.extend(input.candidates.iter().copied());
        Ok(DatasetOutcomes {
            base: outcomes(input.base, gt),
            pairs,
            all_fused: outcomes(fusion(&everything)?.view(), gt),
        })
    }

    /// The pair the oracle takes for query `q`: the best rank of a correct reference, ties to
    /// the lower candidate index.
    pub fn oracle_choice(&self, q: usize) -> usize {
        (0..self.pairs.len())
            .min_by_key(|&c| (self.pairs[c][q].rank.unwrap_or(usize::MAX), c))
            .unwrap_or(0)
    }

    /// Recall@1 of pair `c` over `queries`, as a count of hits.
    fn pair_hits(&self, c: usize, queries: &[usize]) -> usize {
        queries.iter().filter(|&&q| self.pairs[c][q].hit(1)).count()
    }
}

/// The candidate with the most Recall@1 hits, ties to the lower index: the best pair of the
/// paper, over whichever queries `hits` counts; `None` without candidates.
pub fn best_pair(n_candidates: usize, hits: impl Fn(usize) -> usize) -> Option<usize> {
    (0..n_candidates).max_by_key(|&c| (hits(c), std::cmp::Reverse(c)))
}

/// One strategy's figures over a set of test queries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Which strategy.
    pub strategy: Strategy,
    /// Recall@N for each N of [`RECALL_AT`].
    pub recall: Vec<f64>,
    /// VPR-Bench's AUC of the precision–recall curve and recall at 100 % precision of the
    /// top-1 retrievals; `None` when no query's top-1 is correct (the curve is undefined).
    pub pr: Option<PrSummary>,
}

/// What a row of Table II covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RowKind {
    /// One dataset's test split.
    Dataset(DatasetRole),
    /// The test splits of every combined dataset, pooled.
    Combined,
    /// The mean over the dataset rows (the combined row excluded), as the paper defines it.
    Mean,
}

/// One row of Table II.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// The dataset's name, `combined` or `mean`.
    pub name: String,
    /// What the row covers.
    pub kind: RowKind,
    /// Test queries in the row (for the mean row, their total).
    pub test_queries: usize,
    /// The candidate the best dataset-specific pair uses (dataset rows only).
    pub dataset_pair: Option<String>,
    /// One cell per strategy, in [`Strategy::ALL`] order.
    pub cells: Vec<Cell>,
}

/// Which candidate each strategy ran on each test query of one dataset: what the figures draw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QueryTrace {
    /// The dataset's name.
    pub dataset: String,
    /// The test queries' indices.
    pub queries: Vec<usize>,
    /// The candidate index ours chose for each.
    pub chosen: Vec<usize>,
    /// Whether ours localised each (Recall@1).
    pub ours: Vec<bool>,
    /// Whether the best average pair localised each.
    pub best_average_pair: Vec<bool>,
    /// The share of test queries for which ours chose each candidate.
    pub chosen_share: Vec<f64>,
}

/// Table II with the comparisons beside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TableTwo {
    /// The N of each recall column.
    pub recall_at: Vec<usize>,
    /// The candidates, in column order of the classifier.
    pub candidates: Vec<String>,
    /// The candidate of the best average pair.
    pub best_average_pair: String,
    /// Per dataset, then the combined row, then the mean row.
    pub rows: Vec<Row>,
    /// Per dataset, what ours chose and how it fared.
    pub traces: Vec<QueryTrace>,
}

/// Evaluates every strategy on every dataset's test split.
pub fn table_two(
    inputs: &[DatasetInput<'_>],
    candidates: &[String],
) -> Result<TableTwo, EvalError> {
    let outcomes = inputs
        .iter()
        .map(|input| {
            if input.candidates.len() != candidates.len() {
                return Err(EvalError::CandidateCount {
                    dataset: input.name.clone(),
                    matrices: input.candidates.len(),
                    names: candidates.len(),
                });
            }
            DatasetOutcomes::compute(input)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let n = candidates.len();
    let train = |input: &DatasetInput<'_>| -> Vec<usize> { input.splits.train.clone().collect() };
    let average = best_pair(n, |c| {
        inputs
            .iter()
            .zip(&outcomes)
            .filter(|(input, _)| input.role == DatasetRole::Combined)
            .map(|(input, o)| o.pair_hits(c, &train(input)))
            .sum()
    })
    .ok_or(EvalError::NoCandidates)?;

    // Per dataset and strategy, the outcome of each test query.
    let mut per_dataset: Vec<Vec<Vec<Outcome>>> = Vec::new();
    let mut rows = Vec::new();
    let mut traces = Vec::new();
    for (input, o) in inputs.iter().zip(&outcomes) {
        let own = train(input);
        let specific = if own.is_empty() {
            average
        } else {
            best_pair(n, |c| o.pair_hits(c, &own)).unwrap_or(average)
        };
        let test: Vec<usize> = input.splits.test.clone().collect();
        let columns: Vec<Vec<Outcome>> = Strategy::ALL
            .iter()
            .map(|strategy| {
                test.iter()
                    .map(|&q| match strategy {
                        Strategy::Base => o.base[q],
                        Strategy::BestAveragePair => o.pairs[average][q],
                        Strategy::BestDatasetPair => o.pairs[specific][q],
                        Strategy::Ours => o.pairs[input.chosen[q]][q],
                        Strategy::Oracle => o.pairs[o.oracle_choice(q)][q],
                        Strategy::AllFused => o.all_fused[q],
                    })
                    .collect()
            })
            .collect();
        rows.push(Row {
            name: input.name.clone(),
            kind: RowKind::Dataset(input.role),
            test_queries: test.len(),
            dataset_pair: Some(candidates[specific].clone()),
            cells: cells(&columns),
        });
        let chosen: Vec<usize> = test.iter().map(|&q| input.chosen[q]).collect();
        traces.push(QueryTrace {
            dataset: input.name.clone(),
            chosen_share: (0..n)
                .map(|c| share(chosen.iter().filter(|&&x| x == c).count(), chosen.len()))
                .collect(),
            chosen,
            ours: columns[3].iter().map(|o| o.hit(1)).collect(),
            best_average_pair: columns[1].iter().map(|o| o.hit(1)).collect(),
            queries: test,
        });
        per_dataset.push(columns);
    }

    let pooled: Vec<Vec<Outcome>> = (0..Strategy::ALL.len())
        .map(|s| {
            inputs
                .iter()
                .zip(&per_dataset)
                .filter(|(input, _)| input.role == DatasetRole::Combined)
                .flat_map(|(_, columns)| columns[s].iter().copied())
                .collect()
        })
        .collect();
    let combined = Row {
        name: "combined".into(),
        kind: RowKind::Combined,
        test_queries: pooled[0].len(),
        dataset_pair: None,
        cells: cells(&pooled),
    };
    let mean = mean_row(&rows);
    rows.push(combined);
    rows.push(mean);
    Ok(TableTwo {
        recall_at: RECALL_AT.to_vec(),
        candidates: candidates.to_vec(),
        best_average_pair: candidates[average].clone(),
        rows,
        traces,
    })
}

/// `count / total`, or 0 for an empty total.
fn share(count: usize, total: usize) -> f64 {
    if total == 0 {
        0.0
    } else {
        count as f64 / total as f64
    }
}

/// One cell per strategy from each strategy's outcomes over the same queries.
fn cells(columns: &[Vec<Outcome>]) -> Vec<Cell> {
    Strategy::ALL
        .iter()
        .zip(columns)
        .map(|(&strategy, outcomes)| Cell {
            strategy,
            recall: RECALL_AT
                .iter()
                .map(|&n| share(outcomes.iter().filter(|o| o.hit(n)).count(), outcomes.len()))
                .collect(),
            pr: pr_of(outcomes),
        })
        .collect()
}

/// The precision–recall summary of top-1 outcomes, `None` when it is undefined.
fn pr_of(outcomes: &[Outcome]) -> Option<PrSummary> {
    let scores: Vec<f32> = outcomes.iter().map(|o| o.top1_score).collect();
    let correct: Vec<bool> = outcomes.iter().map(|o| o.hit(1)).collect();
    let has_match: Vec<bool> = outcomes.iter().map(|o| o.rank.is_some()).collect();
    pr_summary(&scores, &correct, &has_match).ok()
}

/// The mean of the dataset rows, cell by cell.
fn mean_row(rows: &[Row]) -> Row {
    let k = rows.len().max(1) as f64;
    Row {
        name: "mean".into(),
        kind: RowKind::Mean,
        test_queries: rows.iter().map(|r| r.test_queries).sum(),
        dataset_pair: None,
        cells: Strategy::ALL
            .iter()
            .enumerate()
            .map(|(s, &strategy)| Cell {
                strategy,
                recall: (0..RECALL_AT.len())
                    .map(|i| rows.iter().map(|r| r.cells[s].recall[i]).sum::<f64>() / k)
                    .collect(),
                pr: mean_pr(rows.iter().map(|r| r.cells[s].pr)),
            })
            .collect(),
    }
}

/// The mean of the rows' summaries, over the rows where it is defined.
fn mean_pr(summaries: impl Iterator<Item = Option<PrSummary>>) -> Option<PrSummary> {
    let defined: Vec<PrSummary> = summaries.flatten().collect();
    let k = defined.len() as f64;
    (k > 0.0).then(|| PrSummary {
        auc: defined.iter().map(|p| p.auc).sum::<f64>() / k,
        recall_at_full_precision: defined
            .iter()
            .map(|p| p.recall_at_full_precision)
            .sum::<f64>()
            / k,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    fn splits(train: usize, val: usize, n: usize) -> Splits {
        Splits {
            train: 0..train,
            val: train..train + val,
            test: train + val..n,
        }
    }

    #[test]
    fn strategies_pick_their_pairs_and_rows_add_up() {
        // Four queries, three refs, ground truth: query q matches ref q % 3; query 3 has none.
        let gt = GroundTruth::from_rows("gt", vec![vec![0], vec![1], vec![2], vec![]]);
        // The base gets queries 0 and 2 right. Candidate 0 rescues query 1 when fused;
        // candidate 1 breaks query 0 and rescues nothing.
        let base = array![
            [0.9f32, 0.1, 0.0],
            [0.8, 0.5, 0.0],
            [0.0, 0.1, 0.9],
            [0.5, 0.4, 0.1]
        ];
        let good = array![
            [1.0f32, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, 1.0]
        ];
        let bad = array![
            [0.0f32, 1.0, 0.9],
            [1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 0.0]
        ];
        let input = DatasetInput {
            name: "d".into(),
            role: DatasetRole::Combined,
            base: base.view(),
            candidates: vec![good.view(), bad.view()],
            ground_truth: &gt,
            // Train on queries 0 and 1, test on 2 and 3.
            splits: splits(2, 0, 4),
            // Ours picks the bad candidate for query 2 (still right) and the good one for 3.
            chosen: vec![0, 0, 1, 0],
        };
        let names = vec!["good".to_string(), "bad".to_string()];
        let table = table_two(&[input], &names).unwrap();
        assert_eq!(table.best_average_pair, "good");
        let row = &table.rows[0];
        assert_eq!(row.dataset_pair.as_deref(), Some("good"));
        assert_eq!(row.test_queries, 2);
        // Query 3 has no true match, so every strategy is at most 1/2.
        for cell in &row.cells {
            assert_eq!(cell.recall[0], 0.5, "{:?}", cell.strategy);
        }
        assert_eq!(table.rows[1].kind, RowKind::Combined);
        assert_eq!(table.rows[1].cells, row.cells);
        assert_eq!(table.rows[2].kind, RowKind::Mean);
        assert_eq!(table.traces[0].chosen, vec![1, 0]);
        assert_eq!(table.traces[0].chosen_share, vec![0.5, 0.5]);
        assert_eq!(table.traces[0].ours, vec![true, false]);
    }

    #[test]
    fn the_oracle_takes_the_best_ranked_pair() {
        let gt = GroundTruth::from_rows("gt", vec![vec![1]]);
        let base = array![[1.0f32, 0.5, 0.0]];
        // Fused with base: candidate 0 gives [1, 1.5, 1] → ref 1 first;
        // candidate 1 gives [2, 0.5, 0] → ref 1 second.
        let c0 = array![[0.0f32, 1.0, 1.0]];
        let c1 = array![[1.0f32, 0.0, 0.0]];
        let input = DatasetInput {
            name: "d".into(),
            role: DatasetRole::Unseen,
            base: base.view(),
            candidates: vec![c1.view(), c0.view()],
            ground_truth: &gt,
            splits: Splits::test_only(1),
            chosen: vec![0],
        };
        let o = DatasetOutcomes::compute(&input).unwrap();
        assert_eq!(o.pairs[0][0].rank, Some(1));
        assert_eq!(o.pairs[1][0].rank, Some(0));
        assert_eq!(o.oracle_choice(0), 1);
        assert_eq!(o.pairs[1][0].top1_score, 1.5);
    }

    #[test]
    fn inconsistent_inputs_are_errors() {
        let gt = GroundTruth::from_rows("gt.npy", vec![vec![0], vec![0]]);
        let m = array![[1.0f32, 0.0], [0.0, 1.0]];
        let mut input = DatasetInput {
            name: "d".into(),
            role: DatasetRole::Unseen,
            base: m.view(),
            candidates: vec![m.view()],
            ground_truth: &gt,
            splits: Splits::test_only(2),
            chosen: vec![0],
        };
        let names = vec!["c".to_string()];
        assert_eq!(
            table_two(&[input.clone()], &names).unwrap_err().to_string(),
            "dataset d: 1 choices for 2 queries"
        );
        input.chosen = vec![0, 3];
        assert_eq!(
            table_two(&[input.clone()], &names).unwrap_err().to_string(),
            "dataset d: choice 3 but only 1 candidates"
        );
        input.chosen = vec![0, 0];
        assert_eq!(
            table_two(&[input], &[]).unwrap_err().to_string(),
            "dataset d: 1 candidate matrices for 0 candidate names"
        );
    }
}
