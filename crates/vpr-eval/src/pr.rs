//! VPR-Bench's precision–recall metrics of top-1 retrievals: the curve, its area (AUC-PR) and the
//! recall at 100 % precision.
//!
//! Each query contributes its top-1 retrieved reference, that reference's score (the confidence)
//! and whether it is correct. The definitions are those of VPR-Bench's
//! `performance_comparison.py` (MubarizZaffar/VPR-Bench), which hands the per-query outcomes to
//! scikit-learn:
//!
//! - [`precision_recall_curve`] mirrors `compute_precision_recall`, that is scikit-learn's
//!   `precision_recall_curve(matches, scores_all)`, where `matches` comes from
//!   `compute_matches`: 1 when the retrieved reference is in the query's ground truth, else 0.
//!   A query whose ground truth is `[-1]` (no true match) can never contain its retrieval, so it
//!   is a negative like any wrong retrieval: it lowers the precision of every threshold at or
//!   below its score. Recall is over the positives, the correct top-1 retrievals, and not over
//!   the queries that have a match; `has_match` therefore does not change any value and is only
//!   checked against `correct`.
//! - [`PrCurve::auc`] mirrors `compute_auc_PR`, scikit-learn's `auc(recall, precision)`: the
//!   trapezoidal rule over the curve's points in scikit-learn's order.
//! - [`PrCurve::extended_precision`] is `compute_extendedprecision`: the mean of the precision
//!   at the highest threshold (`precision[-2]`) and the recall at 100 % precision.
//! - [`PrCurve::recall_at_full_precision`] mirrors `recall_at_precision_one` inside
//!   `compute_extendedprecision`: 0 when the precision at the highest threshold is below 1, else
//!   the recall of the first point (in scikit-learn's order) whose precision is exactly 1, which
//!   is the largest recall reached with no false positive.
//!
//! Thresholds sweep the distinct scores, as scikit-learn's `_binary_clf_curve` does: a query is
//! retrieved at threshold `t` when its score is ≥ `t`, so queries with equal scores enter
//! together and their order never matters. Scores are compared as `f32`, with `-0.0 == 0.0`.
//! scikit-learn before 1.1, which VPR-Bench used, cut the curve at the first point of full
//! recall; the points it dropped all have recall 1, so they add no area and no recall at full
//! precision, and this module returns the whole curve as current scikit-learn does.

use serde::{Deserialize, Serialize};

use crate::EvalError;

/// One point of a precision–recall curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PrPoint {
    /// Correct retrievals at or above the threshold over all correct retrievals.
    pub recall: f64,
    /// Correct retrievals at or above the threshold over all retrievals at or above it.
    pub precision: f64,
}

/// A precision–recall curve in scikit-learn's order: thresholds increasing, so recall decreasing,
/// ending with the `(recall 0, precision 1)` point that has no threshold.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PrCurve {
    /// The points; `points[i]` belongs to `thresholds[i]`, and the last point is the anchor.
    pub points: Vec<PrPoint>,
    /// The distinct scores, increasing; one fewer than the points.
    pub thresholds: Vec<f32>,
}

/// The two numbers VPR-Bench reports from a precision–recall curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PrSummary {
    /// Area under the precision–recall curve (VPR-Bench's `AUC-PR`).
    pub auc: f64,
    /// The largest recall reached at 100 % precision, 0 if the best-scored retrieval is wrong.
    pub recall_at_full_precision: f64,
}

impl PrCurve {
    /// Area under the curve by the trapezoidal rule, as scikit-learn's `auc(recall, precision)`.
    pub fn auc(&self) -> f64 {
        // scikit-learn integrates in its own order (recall decreasing) and flips the sign; the
        // same order keeps the rounding the same.
        -self
            .points
            .windows(2)
            .map(|w| (w[1].recall - w[0].recall) * (w[1].precision + w[0].precision) / 2.0)
            .sum::<f64>()
    }

    /// Recall at 100 % precision, as `recall_at_precision_one` in VPR-Bench's
    /// `compute_extendedprecision`.
    pub fn recall_at_full_precision(&self) -> f64 {
        let n = self.points.len();
        // `precision[-2]`: the highest threshold's precision (the last point is the anchor).
        if n < 2 || self.points[n - 2].precision < 1.0 {
            return 0.0;
        }
        // `recall[min(argwhere(precision == 1))]`; the anchor guarantees a match.
        self.points
            .iter()
            .find(|p| p.precision == 1.0)
            .map_or(0.0, |p| p.recall)
    }

    /// The precision at the highest threshold, where recall is lowest (`P_R0`, VPR-Bench's
    /// `precision[-2]`): the share of correct retrievals among the best-scored ones.
    pub fn precision_at_lowest_recall(&self) -> f64 {
        let n = self.points.len();
        if n < 2 {
            1.0
        } else {
            self.points[n - 2].precision
        }
    }

    /// Extended precision, `(P_R0 + R_P100) / 2`, as VPR-Bench's `compute_extendedprecision`
    /// (Ferrarini et al., "Exploring performance bounds of visual place recognition using
    /// extended precision").
    pub fn extended_precision(&self) -> f64 {
        (self.precision_at_lowest_recall() + self.recall_at_full_precision()) / 2.0
    }

    /// Both numbers VPR-Bench reports.
    pub fn summary(&self) -> PrSummary {
        PrSummary {
            auc: self.auc(),
            recall_at_full_precision: self.recall_at_full_precision(),
        }
    }
}

/// The precision–recall curve of per-query top-1 retrievals.
///
/// `scores[q]` is the score of query `q`'s top-1 reference, `correct[q]` whether that reference
/// is a correct match, `has_match[q]` whether the query has any correct reference. Errors when
/// the lengths differ, there is no query, a score is NaN or infinite, a query is correct without
/// a match, or no retrieval is correct (recall is then 0 / 0).
pub fn precision_recall_curve(
    scores: &[f32],
    correct: &[bool],
    has_match: &[bool],
) -> Result<PrCurve, EvalError> {
    check_inputs(scores, correct, has_match)?;
    let positives = correct.iter().filter(|&&c| c).count();
    if positives == 0 {
        return Err(EvalError::NoCorrectRetrieval {
            queries: scores.len(),
        });
    }
    let mut order: Vec<usize> = (0..scores.len()).collect();
    // Descending by score; the order within a tie does not matter, since a tie is one threshold.
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));

    // Walking from the highest score down, a threshold closes where the next score differs.
    let mut points = Vec::new();
    let mut thresholds = Vec::new();
    let (mut tp, mut fp) = (0usize, 0usize);
    for (i, &q) in order.iter().enumerate() {
        if correct[q] {
            tp += 1;
        } else {
            fp += 1;
        }
        let closes = order
            .get(i + 1)
            .is_none_or(|&next| scores[next] != scores[q]);
        if closes {
            points.push(PrPoint {
                recall: tp as f64 / positives as f64,
                precision: tp as f64 / (tp + fp) as f64,
            });
            thresholds.push(scores[q]);
        }
    }
    points.reverse();
    thresholds.reverse();
    points.push(PrPoint {
        recall: 0.0,
        precision: 1.0,
    });
    Ok(PrCurve { points, thresholds })
}

/// AUC-PR and recall at 100 % precision of per-query top-1 retrievals (see
/// [`precision_recall_curve`] for the arguments and errors).
pub fn pr_summary(
    scores: &[f32],
    correct: &[bool],
    has_match: &[bool],
) -> Result<PrSummary, EvalError> {
    Ok(precision_recall_curve(scores, correct, has_match)?.summary())
}

/// Checks lengths, emptiness, finiteness and that a correct query has a match.
fn check_inputs(scores: &[f32], correct: &[bool], has_match: &[bool]) -> Result<(), EvalError> {
    for (what, len) in [("correct", correct.len()), ("has_match", has_match.len())] {
        if len != scores.len() {
            return Err(EvalError::LengthMismatch {
                what,
                len,
                expected: scores.len(),
            });
        }
    }
    if scores.is_empty() {
        return Err(EvalError::NoQueries);
    }
    if let Some(query) = scores.iter().position(|s| !s.is_finite()) {
        return Err(EvalError::NonFiniteScore { query });
    }
    if let Some(query) = (0..scores.len()).find(|&q| correct[q] && !has_match[q]) {
        return Err(EvalError::CorrectWithoutMatch { query });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A brute-force sweep: for every distinct score, count the retrievals at or above it.
    fn naive(scores: &[f32], correct: &[bool]) -> (Vec<(f64, f64)>, f64, f64) {
        let mut distinct: Vec<f32> = scores.to_vec();
        distinct.sort_by(f32::total_cmp);
        distinct.dedup_by(|a, b| a == b);
        let positives = correct.iter().filter(|&&c| c).count() as f64;
        let mut points: Vec<(f64, f64)> = distinct
            .iter()
            .map(|&t| {
                let above = |want: bool| {
                    (0..scores.len())
                        .filter(|&q| scores[q] >= t && correct[q] == want)
                        .count() as f64
                };
                let (tp, fp) = (above(true), above(false));
                (tp / positives, tp / (tp + fp))
            })
            .collect();
        points.push((0.0, 1.0));
        let mut auc = 0.0;
        for w in points.windows(2) {
            auc += (w[0].0 - w[1].0) * (w[0].1 + w[1].1) / 2.0;
        }
        // The largest recall among thresholds with no false positive (the anchor's recall is 0).
        let full = points
            .iter()
            .filter(|p| p.1 == 1.0)
            .map(|p| p.0)
            .fold(0.0, f64::max);
        (points, auc, full)
    }

    #[test]
    fn a_hand_worked_curve() {
        // Sorted: 0.9 wrong, then 0.8 correct and 0.8 wrong (one threshold), then 0.3 correct.
        let scores = [0.8, 0.9, 0.3, 0.8];
        let correct = [true, false, true, false];
        let curve = precision_recall_curve(&scores, &correct, &[true; 4]).unwrap();
        assert_eq!(curve.thresholds, vec![0.3, 0.8, 0.9]);
        let pts: Vec<(f64, f64)> = curve
            .points
            .iter()
            .map(|p| (p.recall, p.precision))
            .collect();
        assert_eq!(
            pts,
            vec![(1.0, 0.5), (0.5, 1.0 / 3.0), (0.0, 0.0), (0.0, 1.0)]
        );
        // Trapezoids: 0.5·(0.5 + 1/3)/2 + 0.5·(1/3 + 0)/2 + 0.
        assert!((curve.auc() - (0.5 * (0.5 + 1.0 / 3.0) / 2.0 + 0.5 / 3.0 / 2.0)).abs() < 1e-15);
        assert_eq!(curve.recall_at_full_precision(), 0.0);
    }

    #[test]
    fn recall_at_full_precision_stops_at_the_first_false_positive() {
        let scores = [0.9, 0.8, 0.7, 0.6];
        let correct = [true, true, false, true];
        let s = pr_summary(&scores, &correct, &[true; 4]).unwrap();
        assert!((s.recall_at_full_precision - 2.0 / 3.0).abs() < 1e-15);
    }

    #[test]
    fn all_equal_scores_make_one_threshold() {
        let s = pr_summary(&[0.5; 4], &[true, false, false, false], &[true; 4]).unwrap();
        // One point (recall 1, precision 1/4) and the anchor.
        assert_eq!(s.auc, (0.25 + 1.0) / 2.0);
        assert_eq!(s.recall_at_full_precision, 0.0);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let e = pr_summary(&[0.1, 0.2], &[true], &[true, true]).unwrap_err();
        assert_eq!(e.to_string(), "correct has 1 entries but scores has 2");
        let e = pr_summary(&[0.1], &[true], &[true, true]).unwrap_err();
        assert_eq!(e.to_string(), "has_match has 2 entries but scores has 1");
        assert_eq!(pr_summary(&[], &[], &[]), Err(EvalError::NoQueries));
        assert_eq!(
            pr_summary(&[0.1, f32::NAN], &[true, true], &[true, true]),
            Err(EvalError::NonFiniteScore { query: 1 })
        );
        assert_eq!(
            pr_summary(&[f32::INFINITY], &[true], &[true]),
            Err(EvalError::NonFiniteScore { query: 0 })
        );
        assert_eq!(
            pr_summary(&[0.1, 0.2], &[false, true], &[true, false]),
            Err(EvalError::CorrectWithoutMatch { query: 1 })
        );
        let e = pr_summary(&[0.1, 0.2], &[false, false], &[true, false]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "no query of 2 has a correct top-1 retrieval, so recall is undefined"
        );
    }

    #[test]
    fn signed_zeros_are_one_threshold() {
        let curve = precision_recall_curve(&[0.0, -0.0], &[true, false], &[true; 2]).unwrap();
        assert_eq!(curve.points.len(), 2);
    }

    /// Scores on few levels so that ties are common, with an outcome per query.
    fn cases() -> impl Strategy<Value = (Vec<f32>, Vec<bool>, Vec<bool>)> {
        prop::collection::vec((0u8..8, any::<bool>(), any::<bool>()), 1..60).prop_map(|v| {
            let scores = v.iter().map(|t| f32::from(t.0) / 4.0 - 0.5).collect();
            let has_match: Vec<bool> = v.iter().map(|t| t.1 || t.2).collect();
            let correct = v.iter().map(|t| t.1).collect();
            (scores, correct, has_match)
        })
    }

    proptest! {
        #[test]
        fn sorted_sweep_equals_the_brute_force_one((scores, correct, has_match) in cases()) {
            let result = precision_recall_curve(&scores, &correct, &has_match);
            if !correct.contains(&true) {
                prop_assert_eq!(result, Err(EvalError::NoCorrectRetrieval { queries: scores.len() }));
                return Ok(());
            }
            let curve = result.unwrap();
            let (points, auc, full) = naive(&scores, &correct);
            let got: Vec<(f64, f64)> = curve.points.iter().map(|p| (p.recall, p.precision)).collect();
            prop_assert_eq!(got, points);
            prop_assert!((curve.auc() - auc).abs() < 1e-12);
            prop_assert_eq!(curve.recall_at_full_precision(), full);
        }

        #[test]
        fn query_order_does_not_matter((scores, correct, has_match) in cases(), seed in any::<u64>()) {
            prop_assume!(correct.contains(&true));
            // A deterministic shuffle: sort the query indices by a hash of index and seed.
            let mut order: Vec<usize> = (0..scores.len()).collect();
            order.sort_by_key(|&i| (i as u64 ^ seed).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            let pick = |v: &[bool]| order.iter().map(|&i| v[i]).collect::<Vec<_>>();
            let shuffled: Vec<f32> = order.iter().map(|&i| scores[i]).collect();
            let a = precision_recall_curve(&scores, &correct, &has_match).unwrap();
            let b = precision_recall_curve(&shuffled, &pick(&correct), &pick(&has_match)).unwrap();
            prop_assert_eq!(a, b);
        }
    }
}
