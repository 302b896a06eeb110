//! Multi-hot labels: for a base technique B and candidates N, whether the multi-process fusion
//! MPF(B, n) puts a correct reference first, per query and candidate.
//!
//! These are what the complementarity classifier learns. Alongside them: each technique alone,
//! MPF of all techniques (the brute-force comparison), the paper's curation of training data,
//! Table I's counts and per-pair statistics.
//!
//! # Example
//!
//! A base that localises only the first of two queries, and a candidate that localises only the
//! second: their fusion localises both, so the pair is labelled 1 for each.
//!
//! ```
//! use ndarray::array;
//! use vpr_data::GroundTruth;
//! use vpr_labels::label;
//!
//! let gt = GroundTruth::from_rows("gt", vec![vec![0], vec![2]]);
//! let base = array![[0.9, 0.1, 0.0], [0.2, 0.3, 0.25]];
//! let candidate = array![[0.4, 0.5, 0.0], [0.0, 0.1, 1.0]];
//! let labels = label(("base", base.view()), &[("candidate", candidate.view())], &gt)?;
//! assert_eq!(labels.pairs, array![[1], [1]]);
//! // Alone, column 0 the base: each localises one query.
//! assert_eq!(labels.alone, array![[1, 0], [0, 1]]);
//! assert_eq!(labels.stats(&[0, 1]).oracle, 1.0);
//! # Ok::<(), vpr_labels::LabelError>(())
//! ```

use std::ops::Range;

use ndarray::{Array1, Array2, ArrayView2, Axis};
use serde::{Deserialize, Serialize};
use vpr_data::{GroundTruth, Splits};
use vpr_fusion::{FusionError, argmax, fuse, normalise_in_place};

/// What can go wrong while labelling.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LabelError {
    /// The matrices cannot be fused.
    #[error(transparent)]
    Fusion(#[from] FusionError),
    /// No candidate technique.
    #[error("no candidate technique to label")]
    NoCandidates,
    /// Names and matrices disagree.
    #[error("{names} candidate names for {matrices} candidate matrices")]
    Names {
        /// Names given.
        names: usize,
        /// Matrices given.
        matrices: usize,
    },
    /// The ground truth does not fit the matrices.
    #[error("ground truth {path} has {n_queries} queries but the matrices have {rows}")]
    Queries {
        /// The ground-truth file.
        path: String,
        /// Its queries.
        n_queries: usize,
        /// The matrices' rows.
        rows: usize,
    },
}

/// Labels of one dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct Labels {
    /// The base technique's name.
    pub base: String,
    /// The candidates' names, in column order.
    pub candidates: Vec<String>,
    /// Q × |N|: 1 where MPF(base, candidate) localises the query.
    pub pairs: Array2<u8>,
    /// Q × (1 + |N|): 1 where the technique alone localises the query; column 0 is the base.
    pub alone: Array2<u8>,
    /// Q: 1 where MPF of the base and every candidate localises the query.
    pub all_fused: Array1<u8>,
}

/// Whether the best reference of each row of `scores` is correct.
fn localised(scores: ArrayView2<'_, f32>, gt: &GroundTruth) -> Array1<u8> {
    Array1::from_iter(
        scores
            .outer_iter()
            .enumerate()
            .map(|(q, row)| argmax(row).is_some_and(|r| gt.is_correct(q, r)) as u8),
    )
}

/// Computes the labels of one dataset from its similarity matrices. A query without a true
/// match (`[-1]` in VPR-Bench) is never localised.
pub fn label(
    base: (&str, ArrayView2<'_, f32>),
    candidates: &[(&str, ArrayView2<'_, f32>)],
    gt: &GroundTruth,
) -> Result<Labels, LabelError> {
    if candidates.is_empty() {
        return Err(LabelError::NoCandidates);
    }
    let rows = base.1.nrows();
    if gt.n_queries() != rows {
        return Err(LabelError::Queries {
            path: gt.path().display().to_string(),
            n_queries: gt.n_queries(),
            rows,
        });
    }
    let mut all: Vec<ArrayView2<'_, f32>> = vec![base.1];
    all.extend(candidates.iter().map(|c| c.1));
    // Fusing all also checks shapes and finiteness, naming the technique at fault.
    let all_fused = localised(fuse(&all)?.view(), gt);
    // Normalise each technique once; a pair's fused row is then a sum of two rows.
    let normalised: Vec<Array2<f32>> = all
        .iter()
        .map(|m| {
            let mut m = m.to_owned();
            m.outer_iter_mut().for_each(normalise_in_place);
            m
        })
        .collect();
    let mut pairs = Array2::<u8>::zeros((rows, candidates.len()));
    let mut alone = Array2::<u8>::zeros((rows, all.len()));
    for (t, m) in normalised.iter().enumerate() {
        alone.column_mut(t).assign(&localised(m.view(), gt));
        if t > 0 {
            let sum = &normalised[0] + m;
            pairs.column_mut(t - 1).assign(&localised(sum.view(), gt));
        }
    }
    Ok(Labels {
        base: base.0.to_owned(),
        candidates: candidates.iter().map(|c| c.0.to_owned()).collect(),
        pairs,
        alone,
        all_fused,
    })
}

/// Queries, per split, before and after the paper's curation (Table I).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SplitCounts {
    /// Training queries.
    pub train: usize,
    /// Validation queries.
    pub val: usize,
    /// Test queries.
    pub test: usize,
}

/// Table I of one dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TableOne {
    /// All queries per split.
    pub all: SplitCounts,
    /// Queries some pair localises, per split: training and validation use only these; Table
    /// II is given over all test queries and over these (the paper's percentages).
    pub curated: SplitCounts,
}

impl Labels {
    /// Whether any pair localises each query (the oracle of pairs).
    pub fn solvable(&self) -> Array1<bool> {
        self.pairs.map_axis(Axis(1), |r| r.iter().any(|&v| v == 1))
    }

    /// The queries of `range` kept by the paper's curation: those some pair localises.
    pub fn curated(&self, range: Range<usize>) -> Vec<usize> {
        let solvable = self.solvable();
        range.filter(|&q| solvable[q]).collect()
    }

    /// The curated query indices of each split.
    pub fn curate(&self, splits: &Splits) -> (Vec<usize>, Vec<usize>, Vec<usize>) {
        (
            self.curated(splits.train.clone()),
            self.curated(splits.val.clone()),
            self.curated(splits.test.clone()),
        )
    }

    /// Table I counts of this dataset under `splits`.
    pub fn table_one(&self, splits: &Splits) -> TableOne {
        let (train, val, test) = self.curate(splits);
        TableOne {
            all: SplitCounts {
                train: splits.train.len(),
                val: splits.val.len(),
                test: splits.test.len(),
            },
            curated: SplitCounts {
                train: train.len(),
                val: val.len(),
                test: test.len(),
            },
        }
    }

    /// Per-candidate statistics and the oracle, over the queries in `queries`.
    pub fn stats(&self, queries: &[usize]) -> Stats {
        let n = queries.len().max(1) as f64;
        let solvable = self.solvable();
        let pairs = self
            .candidates
            .iter()
            .enumerate()
            .map(|(c, name)| {
                let positives = queries.iter().filter(|&&q| self.pairs[[q, c]] == 1).count();
                let unique = queries
                    .iter()
                    .filter(|&&q| {
                        self.pairs[[q, c]] == 1
                            && self.pairs.row(q).iter().filter(|&&v| v == 1).count() == 1
                    })
                    .count();
                PairStats {
                    candidate: name.clone(),
                    positive_rate: positives as f64 / n,
                    unique_solves: unique,
                    alone_recall_at_1: queries
                        .iter()
                        .filter(|&&q| self.alone[[q, c + 1]] == 1)
                        .count() as f64
                        / n,
                }
            })
            .collect();
        Stats {
            queries: queries.len(),
            base_recall_at_1: queries.iter().filter(|&&q| self.alone[[q, 0]] == 1).count() as f64
                / n,
            all_fused_recall_at_1: queries.iter().filter(|&&q| self.all_fused[q] == 1).count()
                as f64
                / n,
            oracle: queries.iter().filter(|&&q| solvable[q]).count() as f64 / n,
            pairs,
        }
    }
}

/// One candidate's statistics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairStats {
    /// The candidate.
    pub candidate: String,
    /// Share of queries MPF(base, candidate) localises: that pair's Recall@1.
    pub positive_rate: f64,
    /// Queries this pair alone localises among all pairs.
    pub unique_solves: usize,
    /// Recall@1 of the candidate by itself.
    pub alone_recall_at_1: f64,
}

/// Statistics of a set of queries.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stats {
    /// Number of queries.
    pub queries: usize,
    /// Recall@1 of the base alone.
    pub base_recall_at_1: f64,
    /// Recall@1 of MPF over every technique (brute force).
    pub all_fused_recall_at_1: f64,
    /// Share of queries some pair localises.
    pub oracle: f64,
    /// Per candidate.
    pub pairs: Vec<PairStats>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn labels_pairs_alone_and_all() {
        // Two queries, three references; query 0's match is ref 0, query 1's is ref 2.
        let gt = GroundTruth::from_rows("gt", vec![vec![0], vec![2]]);
        let base = array![[0.9f32, 1.0, 0.0], [0.0, 1.0, 0.9]];
        let a = array![[1.0f32, 0.0, 0.5], [0.0, 0.0, 1.0]];
        let b = array![[0.0f32, 1.0, 1.0], [1.0, 0.0, 0.0]];
        let l = label(
            ("base", base.view()),
            &[("a", a.view()), ("b", b.view())],
            &gt,
        )
        .unwrap();
        assert_eq!(l.alone, array![[0, 1, 0], [0, 1, 0]]);
        // base+a: q0 sums [1.9,1,0.5] → ref 0 ✓; q1 [0,1,1.9] → ref 2 ✓.
        // base+b: q0 [0.9,2,1] → ref 1 ✗; q1 [1,1,0.9] → ref 0 ✗.
        assert_eq!(l.pairs, array![[1, 0], [1, 0]]);
        assert_eq!(l.solvable().to_vec(), vec![true, true]);
        let s = l.stats(&[0, 1]);
        assert_eq!(
            (s.pairs[0].positive_rate, s.pairs[0].unique_solves, s.oracle),
            (1.0, 2, 1.0)
        );
    }

    #[test]
    fn curation_keeps_the_queries_some_pair_localises() {
        let gt = GroundTruth::from_rows("gt", vec![vec![0], vec![], vec![1], vec![]]);
        let m = array![[1.0f32, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]];
        let l = label(("b", m.view()), &[("c", m.view())], &gt).unwrap();
        let splits = Splits {
            train: 0..2,
            val: 2..3,
            test: 3..4,
        };
        let t = l.table_one(&splits);
        assert_eq!(
            t.all,
            SplitCounts {
                train: 2,
                val: 1,
                test: 1
            }
        );
        assert_eq!(
            t.curated,
            SplitCounts {
                train: 1,
                val: 1,
                test: 0
            }
        );
    }
}
