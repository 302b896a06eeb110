//! Evaluation of place-recognition results: Recall@N of a query×reference similarity matrix
//! against ground truth, VPR-Bench's precision–recall figures, the uncertainty of hit rates and
//! their differences (`stats`), the gated selector (`gate`), the strategies of the paper's
//! Table II, the report and, with the `figures` feature, its figures (Figs. 2–4 with plotters).
//!
//! # Example
//!
//! Recall@1 and Recall@2 of three queries: the first finds its place first, the second second,
//! the third not at all.
//!
//! ```
//! use ndarray::array;
//! use vpr_data::GroundTruth;
//! use vpr_eval::recall_at;
//!
//! let gt = GroundTruth::from_rows("gt", vec![vec![0], vec![1], vec![2]]);
//! let similarity = array![
//!     [0.9, 0.1, 0.0],
//!     [0.8, 0.5, 0.1],
//!     [0.3, 0.2, 0.1],
//! ];
//! let recall = recall_at(similarity.view(), &gt, &[1, 2])?;
//! assert_eq!(recall, vec![1.0 / 3.0, 2.0 / 3.0]);
//! # Ok::<(), vpr_eval::EvalError>(())
//! ```

pub mod cost;
#[cfg(feature = "figures")]
pub mod figures;
pub mod gate;
pub mod metrics;
pub mod pr;
pub mod report;
pub mod stats;
pub mod strategies;

#[cfg(feature = "figures")]
pub use figures::{DatasetSpan, choice_per_query, selection_share, success_strips};
pub use pr::{PrCurve, PrPoint, PrSummary, pr_summary, precision_recall_curve};

use ndarray::{ArrayView1, ArrayView2};
use serde::Serialize;
use vpr_data::GroundTruth;

/// What can go wrong while evaluating.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    /// The matrix and the ground truth disagree on the number of queries.
    #[error("similarity matrix has {rows} queries but the ground truth {path} has {n_queries}")]
    QueryCount {
        /// Rows of the matrix.
        rows: usize,
        /// Queries in the ground truth.
        n_queries: usize,
        /// The ground-truth file.
        path: String,
    },
    /// No N to evaluate at, or N = 0.
    #[error("recall needs at least one N ≥ 1")]
    NoN,
    /// An evaluation without candidate techniques.
    #[error("no candidate technique to evaluate")]
    NoCandidates,
    /// A shortlist shorter than the longest Recall@N Table II reports: references outside it
    /// are unranked, so Recall@N past K would count them by index.
    #[error(
        "fusion shortlist:{k} is shorter than Table II's Recall@{longest}: use a shortlist of at least {longest}"
    )]
    ShortShortlist {
        /// The shortlist's length.
        k: usize,
        /// The longest N of Recall@N.
        longest: usize,
    },
    /// The classifier's choices do not cover the dataset's queries.
    #[error("dataset {dataset}: {chosen} choices for {n_queries} queries")]
    ChoiceCount {
        /// The dataset.
        dataset: String,
        /// Choices given.
        chosen: usize,
        /// Queries of the dataset.
        n_queries: usize,
    },
    /// A choice names a candidate that does not exist.
    #[error("dataset {dataset}: choice {chosen} but only {n_candidates} candidates")]
    ChoiceOutOfRange {
        /// The dataset.
        dataset: String,
        /// The out-of-range choice.
        chosen: usize,
        /// Candidates there are.
        n_candidates: usize,
    },
    /// A split reaches past the dataset's queries.
    #[error("dataset {dataset}: splits reach query {end} but there are {n_queries}")]
    SplitRange {
        /// The dataset.
        dataset: String,
        /// Where the splits end.
        end: usize,
        /// Queries of the dataset.
        n_queries: usize,
    },
    /// Datasets give choices of different numbers of seeds.
    #[error("dataset {dataset}: choices of {seeds} other seeds, the first dataset has {expected}")]
    SeedCount {
        /// The dataset.
        dataset: String,
        /// Other seeds' choices it gives.
        seeds: usize,
        /// What the first dataset gives.
        expected: usize,
    },
    /// Candidate matrices and names disagree.
    #[error("dataset {dataset}: {matrices} candidate matrices for {names} candidate names")]
    CandidateCount {
        /// The dataset.
        dataset: String,
        /// Matrices given.
        matrices: usize,
        /// Names given.
        names: usize,
    },
    /// The matrices of a dataset cannot be fused.
    #[error("dataset {dataset}")]
    Fusion {
        /// The dataset.
        dataset: String,
        /// Why.
        #[source]
        source: vpr_fusion::FusionError,
    },
    /// Sequence matching failed on a dataset's test queries.
    #[error("dataset {dataset}: sequence matching")]
    Sequence {
        /// The dataset.
        dataset: String,
        /// Why.
        #[source]
        source: vpr_sequence::SequenceError,
    },
    /// A per-query input has a different length from the scores.
    #[error("{what} has {len} entries but scores has {expected}")]
    LengthMismatch {
        /// Which input.
        what: &'static str,
        /// Its length.
        len: usize,
        /// The number of scores.
        expected: usize,
    },
    /// There is no query to evaluate.
    #[error("precision-recall needs at least one query")]
    NoQueries,
    /// A score is NaN or infinite.
    #[error("score of query {query} is not finite")]
    NonFiniteScore {
        /// The query.
        query: usize,
    },
    /// A query's retrieval is marked correct although it has no correct reference.
    #[error("query {query} has a correct top-1 retrieval but no correct reference")]
    CorrectWithoutMatch {
        /// The query.
        query: usize,
    },
    /// No top-1 retrieval is correct, so recall has no denominator.
    #[error("no query of {queries} has a correct top-1 retrieval, so recall is undefined")]
    NoCorrectRetrieval {
        /// The number of queries.
        queries: usize,
    },
    /// A similarity matrix without a single reference.
    #[error("similarity matrix of {queries} queries has no references")]
    NoReferences {
        /// Its rows.
        queries: usize,
    },
    /// Every reference of a query is a soft-only match, so it has nothing left to retrieve.
    #[error(
        "query {query}: every reference is a soft-only match in {path}, nothing is left to retrieve"
    )]
    AllSoft {
        /// The query.
        query: usize,
        /// The soft ground-truth file.
        path: String,
    },
    /// Bootstrap settings out of range.
    #[error("invalid bootstrap setting: {reason}")]
    Bootstrap {
        /// What is wrong.
        reason: String,
    },
    /// A figure cannot be drawn or written.
    #[error("cannot draw figure {path}: {reason}")]
    Figure {
        /// The figure's stem or the file being written.
        path: String,
        /// What is wrong.
        reason: String,
    },
}

/// The rank (0 = best) that a query's best-ranked correct reference gets, ties between equal
/// scores going to the lower reference index; `None` when the query has no correct reference.
pub fn rank_of_first_correct(scores: ArrayView1<'_, f32>, correct: &[usize]) -> Option<usize> {
    correct
        .iter()
        .filter(|&&c| c < scores.len())
        .map(|&c| {
            let sc = scores[c];
            scores
                .iter()
                .enumerate()
                .filter(|&(j, &s)| s > sc || (s == sc && j < c))
                .count()
        })
        .min()
}

/// Recall@N for each N in `ns`: the share of queries whose top N references (by score, ties to
/// the lower index) hold a correct one. Queries with no correct reference count as failures, as
/// in VPR-Bench.
pub fn recall_at(
    similarity: ArrayView2<'_, f32>,
    ground_truth: &GroundTruth,
    ns: &[usize],
) -> Result<Vec<f64>, EvalError> {
    if ns.is_empty() || ns.contains(&0) {
        return Err(EvalError::NoN);
    }
    let rows = similarity.nrows();
    if rows != ground_truth.n_queries() {
        return Err(EvalError::QueryCount {
            rows,
            n_queries: ground_truth.n_queries(),
            path: ground_truth.path().display().to_string(),
        });
    }
    let ranks: Vec<Option<usize>> = similarity
        .outer_iter()
        .enumerate()
        .map(|(q, row)| rank_of_first_correct(row, ground_truth.correct(q)))
        .collect();
    Ok(ns
        .iter()
        .map(|&n| {
            let hits = ranks.iter().filter(|r| r.is_some_and(|r| r < n)).count();
            if rows == 0 {
                0.0
            } else {
                hits as f64 / rows as f64
            }
        })
        .collect())
}

/// Recall@1, @5 and @10 of one matrix (`vpr recall --json` prints these keys among the others of
/// [`metrics::Metrics`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RecallSummary {
    /// Recall@1.
    #[serde(rename = "recall@1")]
    pub r1: f64,
    /// Recall@5.
    #[serde(rename = "recall@5")]
    pub r5: f64,
    /// Recall@10.
    #[serde(rename = "recall@10")]
    pub r10: f64,
    /// Number of queries evaluated.
    pub queries: usize,
}

/// Recall@1, @5 and @10.
pub fn summary(
    similarity: ArrayView2<'_, f32>,
    ground_truth: &GroundTruth,
) -> Result<RecallSummary, EvalError> {
    let r = recall_at(similarity, ground_truth, &[1, 5, 10])?;
    Ok(RecallSummary {
        r1: r[0],
        r5: r[1],
        r10: r[2],
        queries: similarity.nrows(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn recall_counts_ties_to_the_lower_index_and_unmatched_as_failures() {
        let gt = GroundTruth::from_rows("gt", vec![vec![1], vec![2], vec![]]);
        // Query 0: ref 1 ties ref 0 and loses the tie, so it is rank 1.
        // Query 1: ref 2 is best. Query 2: no correct reference.
        let s = array![[0.5f32, 0.5, 0.1], [0.0, 0.2, 0.9], [1.0, 0.0, 0.0]];
        assert_eq!(
            recall_at(s.view(), &gt, &[1, 2, 3]).unwrap(),
            vec![1.0 / 3.0, 2.0 / 3.0, 2.0 / 3.0]
        );
        assert_eq!(rank_of_first_correct(s.row(0), &[1]), Some(1));
        assert_eq!(rank_of_first_correct(s.row(2), &[]), None);
    }

    #[test]
    fn mismatched_queries_are_an_error() {
        let gt = GroundTruth::from_rows("gt.npy", vec![vec![0]]);
        let s = array![[1.0f32], [2.0]];
        assert_eq!(
            recall_at(s.view(), &gt, &[1]).unwrap_err().to_string(),
            "similarity matrix has 2 queries but the ground truth gt.npy has 1"
        );
        assert_eq!(recall_at(s.view(), &gt, &[0]), Err(EvalError::NoN));
    }
}
