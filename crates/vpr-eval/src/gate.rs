//! A selector that abstains: ours runs its chosen pair only when the classifier is confident
//! enough, and otherwise falls back to a fixed strategy. The threshold on the probability the
//! classifier gives its choice, and the fallback, are calibrated on validation queries, never
//! on the test split (the same validation queries that stopped the classifier's training, so
//! the gate's validation Recall@1 is optimistic; the test split says what it is worth).

use serde::{Deserialize, Serialize};

/// What the gated selector runs when the classifier is not confident.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Fallback {
    /// The base technique alone (one technique instead of two).
    Base,
    /// The best average pair.
    BestAveragePair,
}

/// One validation query as the calibration sees it: whether each strategy localises it and how
/// confident the classifier was.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateQuery {
    /// The probability the classifier gave its choice (see
    /// `vpr_classifier::Classifier::choose_with_confidence`).
    pub confidence: f32,
    /// Whether ours' chosen pair localises the query (Recall@1).
    pub ours: bool,
    /// Whether the base alone does.
    pub base: bool,
    /// Whether the best average pair does.
    pub best_average_pair: bool,
}

impl GateQuery {
    /// Whether the fallback localises the query.
    fn fallback(&self, fallback: Fallback) -> bool {
        match fallback {
            Fallback::Base => self.base,
            Fallback::BestAveragePair => self.best_average_pair,
        }
    }
}

/// A calibrated gate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gate {
    /// Ours runs its chosen pair when the probability of its choice is at least this; 0 never
    /// abstains.
    pub threshold: f32,
    /// What runs otherwise.
    pub fallback: Fallback,
    /// Validation queries it was calibrated on.
    pub validation_queries: usize,
    /// The gated selector's Recall@1 on them.
    pub validation_recall: f64,
    /// Ungated ours' Recall@1 on them.
    pub validation_recall_ungated: f64,
}

impl Gate {
    /// Whether the selector abstains (runs the fallback) at this confidence.
    pub fn abstains(&self, confidence: f32) -> bool {
        confidence < self.threshold
    }
}

/// The threshold and fallback with the most validation queries localised, each fallback tried
/// with one threshold per way of splitting the queries by confidence: 0 (never abstain), the
/// midpoint between each two neighbouring confidences (a threshold between the points rather
/// than on one, so a test query as confident as a validation one is treated alike), and just
/// above the highest (always abstain). Ties go to the lower threshold (abstaining less), then
/// to the base (the cheaper fallback). With no validation query the gate never abstains.
pub fn calibrate(queries: &[GateQuery]) -> Gate {
    let mut confidences: Vec<f32> = queries.iter().map(|q| q.confidence).collect();
    confidences.sort_by(f32::total_cmp);
    confidences.dedup();
    let mut thresholds = vec![0.0f32];
    thresholds.extend(confidences.windows(2).map(|w| w[0] + (w[1] - w[0]) / 2.0));
    if let Some(&top) = confidences.last() {
        thresholds.push(top.next_up());
    }
    let hits = |threshold: f32, fallback: Fallback| -> usize {
        queries
            .iter()
            .filter(|q| {
                if q.confidence < threshold {
                    q.fallback(fallback)
                } else {
                    q.ours
                }
            })
            .count()
    };
    let mut best = (0.0f32, Fallback::Base, hits(0.0, Fallback::Base));
    for &threshold in &thresholds {
        for fallback in [Fallback::Base, Fallback::BestAveragePair] {
            let h = hits(threshold, fallback);
            if h > best.2 {
                best = (threshold, fallback, h);
            }
        }
    }
    let share = |h: usize| {
        if queries.is_empty() {
            0.0
        } else {
            h as f64 / queries.len() as f64
        }
    };
    Gate {
        threshold: best.0,
        fallback: best.1,
        validation_queries: queries.len(),
        validation_recall: share(best.2),
        validation_recall_ungated: share(queries.iter().filter(|q| q.ours).count()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn q(confidence: f32, ours: bool, base: bool, best_average_pair: bool) -> GateQuery {
        GateQuery {
            confidence,
            ours,
            base,
            best_average_pair,
        }
    }

    #[test]
    fn the_gate_abstains_where_ours_is_unsure_and_wrong() {
        // Ours is right when confident (0.9, 0.8) and wrong when unsure (0.3, 0.2), where the
        // best average pair is right and the base is not.
        let queries = [
            q(0.9, true, false, false),
            q(0.8, true, true, true),
            q(0.3, false, false, true),
            q(0.2, false, false, true),
        ];
        let gate = calibrate(&queries);
        assert_eq!(gate.fallback, Fallback::BestAveragePair);
        // Any threshold in (0.3, 0.8] localises all four; the one tried is the midpoint.
        assert!((gate.threshold - 0.55).abs() < 1e-6, "{}", gate.threshold);
        assert_eq!(
            (gate.validation_recall, gate.validation_recall_ungated),
            (1.0, 0.5)
        );
        assert!(gate.abstains(0.3) && !gate.abstains(0.8));
    }

    #[test]
    fn a_fallback_better_everywhere_takes_every_query() {
        let queries = [q(0.9, false, true, false), q(0.7, false, true, true)];
        let gate = calibrate(&queries);
        assert_eq!(gate.fallback, Fallback::Base);
        assert!(gate.abstains(0.9) && gate.threshold > 0.9);
        assert_eq!(gate.validation_recall, 1.0);
    }

    #[test]
    fn a_confident_classifier_is_never_gated() {
        let queries = [q(0.6, true, false, false), q(0.4, true, true, true)];
        let gate = calibrate(&queries);
        assert_eq!((gate.threshold, gate.fallback), (0.0, Fallback::Base));
        assert_eq!(calibrate(&[]).threshold, 0.0);
    }
}
