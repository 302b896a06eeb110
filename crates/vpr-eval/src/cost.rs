//! The compute cost of each strategy per query, from the measured cost of each technique: a
//! strategy costs the describing and matching of every technique it runs.

use serde::{Deserialize, Serialize};

use crate::gate::Fallback;
use crate::strategies::Strategy;

/// What one technique costs per query on one dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TechniqueCost {
    /// The technique.
    pub technique: String,
    /// Milliseconds to describe one query image (decoding excluded).
    pub describe_ms: f64,
    /// Milliseconds to score one query against every reference.
    pub match_ms: f64,
    /// Where the figures come from: `measured`, or `vpr-bench` for VPR-Bench's stored times.
    pub source: String,
}

impl TechniqueCost {
    /// Describing plus matching.
    pub fn total_ms(&self) -> f64 {
        self.describe_ms + self.match_ms
    }
}

/// What one strategy costs per query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StrategyCost {
    /// The strategy.
    pub strategy: Strategy,
    /// Milliseconds per query.
    pub ms: f64,
}

/// How ours ran on one dataset, for its cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OursRun<'a> {
    /// Milliseconds of the classifier's features and forward pass for one query.
    pub classifier_ms: f64,
    /// How often ours chose each candidate.
    pub chosen_share: &'a [f64],
    /// The gated selector's fallback and the share of queries it fell back on, when gated.
    pub gated: Option<(Fallback, f64)>,
}

/// The per-query cost of each of `strategies` on one dataset.
///
/// `candidates` are in candidate order; `average` and `specific` are the candidates of the best
/// average and dataset-specific pairs. Ours runs the base, the classifier and its chosen
/// candidate; the gated selector runs ours' chosen candidate where it does not abstain and its
/// fallback's where it does (the chosen shares taken over every query); the oracle needs every
/// pair's result, so it costs as much as fusing everything; fusion itself is not counted (it is
/// a pass over one row per technique, microseconds next to describing).
pub fn strategy_costs(
    strategies: &[Strategy],
    base: &TechniqueCost,
    candidates: &[TechniqueCost],
    average: usize,
    specific: usize,
    ours_run: OursRun<'_>,
) -> Vec<StrategyCost> {
    let pair = |c: usize| base.total_ms() + candidates.get(c).map_or(0.0, TechniqueCost::total_ms);
    let all = base.total_ms() + candidates.iter().map(TechniqueCost::total_ms).sum::<f64>();
    let chosen = candidates
        .iter()
        .zip(ours_run.chosen_share)
        .map(|(c, share)| c.total_ms() * share)
        .sum::<f64>();
    let ours = base.total_ms() + ours_run.classifier_ms + chosen;
    let gated = ours_run.gated.map_or(ours, |(fallback, abstained)| {
        let fallback_ms = match fallback {
            Fallback::Base => 0.0,
            Fallback::BestAveragePair => {
                candidates.get(average).map_or(0.0, TechniqueCost::total_ms)
            }
        };
        base.total_ms()
            + ours_run.classifier_ms
            + (1.0 - abstained) * chosen
            + abstained * fallback_ms
    });
    strategies
        .iter()
        .map(|&strategy| StrategyCost {
            strategy,
            ms: match strategy {
                Strategy::Base => base.total_ms(),
                Strategy::BestAveragePair => pair(average),
                Strategy::BestDatasetPair => pair(specific),
                Strategy::Ours => ours,
                Strategy::OursGated => gated,
                Strategy::Oracle | Strategy::AllFused => all,
            },
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cost(name: &str, describe_ms: f64, match_ms: f64) -> TechniqueCost {
        TechniqueCost {
            technique: name.into(),
            describe_ms,
            match_ms,
            source: "measured".into(),
        }
    }

    #[test]
    fn strategies_cost_what_they_run() {
        let base = cost("b", 10.0, 1.0);
        let candidates = [cost("x", 2.0, 0.0), cost("y", 30.0, 2.0)];
        let run = OursRun {
            classifier_ms: 0.5,
            chosen_share: &[0.75, 0.25],
            // Falls back to the best average pair (y, 32 ms) on half the queries.
            gated: Some((Fallback::BestAveragePair, 0.5)),
        };
        let costs = strategy_costs(&Strategy::ALL, &base, &candidates, 1, 0, run);
        let ms: Vec<f64> = costs.iter().map(|c| c.ms).collect();
        // Ours: 11 + 0.5 + 0.75 · 2 + 0.25 · 32 = 21; gated: 11.5 + 0.5 · 9.5 + 0.5 · 32 = 32.25.
        assert_eq!(ms, vec![11.0, 43.0, 13.0, 21.0, 32.25, 45.0, 45.0]);
        assert_eq!(costs[3].strategy, Strategy::Ours);
        let paper = strategy_costs(&Strategy::PAPER, &base, &candidates, 1, 0, run);
        assert_eq!(paper.len(), 6);
        assert_eq!(paper[4].strategy, Strategy::Oracle);
    }
}
