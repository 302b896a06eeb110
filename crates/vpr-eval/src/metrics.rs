//! Every figure of merit of one similarity matrix at once: Recall@N at any N and VPR-Bench's
//! AUC-PR, recall at 100 % precision and extended precision, against hard ground truth and,
//! where given, soft ground truth.
//!
//! Soft ground truth follows VPR_Tutorial (Schubert, Neubert et al.): `GThard` holds the
//! references a query must match, `GTsoft` those it may match without penalty. A reference that
//! is soft but not hard counts neither as a true nor as a false positive. VPR_Tutorial gets that
//! by lowering such entries to the matrix's minimum before evaluating; here they are taken out
//! of the query's ranking altogether, which is the same wherever the minimum is not itself a
//! contender and stays exact where it is (a lowered entry could still tie the minimum and win a
//! tie). Queries without a hard match stay in the denominator of Recall@N and are negatives of
//! the precision–recall curve, as in VPR-Bench.
//!
//! # Example
//!
//! ```
//! use ndarray::array;
//! use vpr_data::GroundTruth;
//! use vpr_eval::metrics::evaluate;
//!
//! let hard = GroundTruth::from_rows("hard", vec![vec![0], vec![2]]);
//! // Query 1 may also match reference 1, its best-scored one, without penalty.
//! let soft = GroundTruth::from_rows("soft", vec![vec![0], vec![1, 2]]);
//! let s = array![[0.9f32, 0.2, 0.1], [0.1, 0.8, 0.5]];
//! let without = evaluate(s.view(), &hard, None, &[1])?;
//! let with = evaluate(s.view(), &hard, Some(&soft), &[1])?;
//! assert_eq!(without.recall, vec![(1, 0.5)]);
//! assert_eq!(with.recall, vec![(1, 1.0)]);
//! # Ok::<(), vpr_eval::EvalError>(())
//! ```

use ndarray::{ArrayView1, ArrayView2};
use rayon::prelude::*;
use serde::ser::{Serialize, SerializeMap, Serializer};
use vpr_data::GroundTruth;

use crate::{EvalError, precision_recall_curve};

/// VPR-Bench's three figures of the precision–recall curve of top-1 retrievals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrMetrics {
    /// Area under the curve (VPR-Bench's `AUC-PR`).
    pub auc: f64,
    /// The largest recall with no false positive (`R_P100`).
    pub recall_at_full_precision: f64,
    /// Extended precision, `(P_R0 + R_P100) / 2` (Ferrarini et al.; VPR-Bench's
    /// `compute_extendedprecision`).
    pub extended_precision: f64,
}

/// What [`evaluate`] finds for one matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct Metrics {
    /// `(N, Recall@N)` for each N asked for, in the order asked.
    pub recall: Vec<(usize, f64)>,
    /// The precision–recall figures; `None` when no top-1 retrieval is correct (recall has no
    /// denominator).
    pub pr: Option<PrMetrics>,
    /// Queries evaluated.
    pub queries: usize,
    /// Queries with at least one hard match.
    pub queries_with_match: usize,
    /// Query–reference entries taken out of the rankings as soft-only matches.
    pub soft_only: usize,
}

impl Serialize for Metrics {
    /// One flat object, as `vpr recall --json` prints it: `recall@N` for each N, `pr_auc`,
    /// `recall@100p`, `extended_precision` (null when undefined), then the counts.
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(None)?;
        for (n, r) in &self.recall {
            map.serialize_entry(&format!("recall@{n}"), r)?;
        }
        map.serialize_entry("pr_auc", &self.pr.map(|p| p.auc))?;
        map.serialize_entry("recall@100p", &self.pr.map(|p| p.recall_at_full_precision))?;
        map.serialize_entry("extended_precision", &self.pr.map(|p| p.extended_precision))?;
        map.serialize_entry("queries", &self.queries)?;
        map.serialize_entry("queries_with_match", &self.queries_with_match)?;
        map.serialize_entry("soft_only", &self.soft_only)?;
        map.end()
    }
}

/// One query's ranking, soft-only references left out.
struct Ranked {
    /// Rank of the best-ranked hard match (0 = first), `None` without one.
    rank: Option<usize>,
    /// The top-1 reference's score, `None` when every reference was left out.
    top1_score: Option<f32>,
}

/// Recall@N for each of `ns` and the precision–recall figures of `similarity` (queries ×
/// references) against `hard`, leaving each query's soft-only references (in `soft` but not in
/// `hard`) out of its ranking. Ties go to the lower reference index, as everywhere.
///
/// Errors when an N is 0 or none is given, when the ground truths' query counts differ from the
/// matrix's, when a score is not finite, or when a query has every reference soft-only (it has
/// nothing left to retrieve).
pub fn evaluate(
    similarity: ArrayView2<'_, f32>,
    hard: &GroundTruth,
    soft: Option<&GroundTruth>,
    ns: &[usize],
) -> Result<Metrics, EvalError> {
    if ns.is_empty() || ns.contains(&0) {
        return Err(EvalError::NoN);
    }
    for gt in std::iter::once(hard).chain(soft) {
        if gt.n_queries() != similarity.nrows() {
            return Err(EvalError::QueryCount {
                rows: similarity.nrows(),
                n_queries: gt.n_queries(),
                path: gt.path().display().to_string(),
            });
        }
    }
    let soft_only: Vec<Vec<usize>> = (0..similarity.nrows())
        .map(|q| {
            soft.map_or_else(Vec::new, |s| {
                s.correct(q)
                    .iter()
                    .copied()
                    .filter(|&r| r < similarity.ncols() && !hard.is_correct(q, r))
                    .collect()
            })
        })
        .collect();
    if similarity.ncols() == 0 {
        return Err(EvalError::NoReferences {
            queries: similarity.nrows(),
        });
    }
    let ranked = rank_all(similarity, hard, &soft_only)?;
    if let (Some(query), Some(soft)) = (ranked.iter().position(|r| r.top1_score.is_none()), soft) {
        return Err(EvalError::AllSoft {
            query,
            path: soft.path().display().to_string(),
        });
    }
    let n_queries = similarity.nrows();
    let recall = ns
        .iter()
        .map(|&n| {
            let hits = ranked
                .iter()
                .filter(|r| r.rank.is_some_and(|r| r < n))
                .count();
            (
                n,
                if n_queries == 0 {
                    0.0
                } else {
                    hits as f64 / n_queries as f64
                },
            )
        })
        .collect();
    let (scores, correct, has_match) = curve_inputs(&ranked, hard);
    let pr = match precision_recall_curve(&scores, &correct, &has_match) {
        Ok(curve) => Some(PrMetrics {
            auc: curve.auc(),
            recall_at_full_precision: curve.recall_at_full_precision(),
            extended_precision: curve.extended_precision(),
        }),
        Err(EvalError::NoCorrectRetrieval { .. } | EvalError::NoQueries) => None,
        Err(e) => return Err(e),
    };
    Ok(Metrics {
        recall,
        pr,
        queries: n_queries,
        queries_with_match: has_match.iter().filter(|&&m| m).count(),
        soft_only: soft_only.iter().map(Vec::len).sum(),
    })
}

/// The precision–recall curve of `similarity`'s top-1 retrievals against `ground_truth`
/// (VPR-Bench's definition). Errors as [`crate::precision_recall_curve`] does (no correct
/// retrieval, a score not finite) and when the query counts differ.
pub fn top1_curve(
    similarity: ArrayView2<'_, f32>,
    ground_truth: &GroundTruth,
) -> Result<crate::PrCurve, EvalError> {
    if ground_truth.n_queries() != similarity.nrows() {
        return Err(EvalError::QueryCount {
            rows: similarity.nrows(),
            n_queries: ground_truth.n_queries(),
            path: ground_truth.path().display().to_string(),
        });
    }
    let none = vec![Vec::new(); similarity.nrows()];
    let ranked = rank_all(similarity, ground_truth, &none)?;
    let (scores, correct, has_match) = curve_inputs(&ranked, ground_truth);
    precision_recall_curve(&scores, &correct, &has_match)
}

/// Every query ranked, its `left_out` references excluded.
fn rank_all(
    similarity: ArrayView2<'_, f32>,
    hard: &GroundTruth,
    left_out: &[Vec<usize>],
) -> Result<Vec<Ranked>, EvalError> {
    similarity
        .outer_iter()
        .into_par_iter()
        .enumerate()
        .map(|(q, row)| rank_query(row, hard.correct(q), &left_out[q]).ok_or(q))
        .collect::<Result<_, usize>>()
        .map_err(|query| EvalError::NonFiniteScore { query })
}

/// Each query's top-1 score, whether it is correct and whether the query has a match: the
/// inputs of the precision–recall curve.
fn curve_inputs(ranked: &[Ranked], hard: &GroundTruth) -> (Vec<f32>, Vec<bool>, Vec<bool>) {
    let scores = ranked.iter().filter_map(|r| r.top1_score).collect();
    let correct = ranked.iter().map(|r| r.rank == Some(0)).collect();
    let has_match = (0..ranked.len())
        .map(|q| !hard.correct(q).is_empty())
        .collect();
    (scores, correct, has_match)
}

/// Ranks one query's references with `left_out` (sorted) excluded; `None` when a score is not
/// finite.
fn rank_query(row: ArrayView1<'_, f32>, correct: &[usize], left_out: &[usize]) -> Option<Ranked> {
    let kept = |j: usize| left_out.binary_search(&j).is_err();
    if row.iter().any(|s| !s.is_finite()) {
        return None;
    }
    // The best-ranked hard match is the highest-scored one, the lowest index among equals
    // (the order `rank_of_first_correct` uses); its rank is the kept references ahead of it.
    let best = correct
        .iter()
        .copied()
        .filter(|&c| c < row.len())
        .reduce(|a, b| if row[b] > row[a] { b } else { a });
    let rank = best.map(|c| {
        let sc = row[c];
        row.iter()
            .enumerate()
            .filter(|&(j, &s)| (s > sc || (s == sc && j < c)) && kept(j))
            .count()
    });
    let top1_score = row
        .iter()
        .enumerate()
        .filter(|&(j, _)| kept(j))
        .map(|(_, &s)| s)
        .reduce(f32::max);
    Some(Ranked { rank, top1_score })
}
