//! The compute cost of each strategy per query, from the measured cost of each technique: a
//! strategy costs the describing and matching of every technique it runs.

use serde::{Deserialize, Serialize};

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

/// The per-query cost of every strategy of [`Strategy::ALL`] on one dataset.
///
/// `candidates` are in candidate order; `average` and `specific` are the candidates of the best
/// average and dataset-specific pairs; `chosen_share` is how often ours chose each candidate.
/// Ours runs the base, the classifier and its chosen candidate; the oracle needs every pair's
/// result, so it costs as much as fusing everything; fusion itself is not counted (it is a pass
/// over one row per technique, microseconds next to describing).
pub fn strategy_costs(
    base: &TechniqueCost,
    candidates: &[TechniqueCost],
    classifier_ms: f64,
    average: usize,
    specific: usize,
    chosen_share: &[f64],
) -> Vec<StrategyCost> {
    let pair = |c: usize| base.total_ms() + candidates.get(c).map_or(0.0, TechniqueCost::total_ms);
    let all = base.total_ms() + candidates.iter().map(TechniqueCost::total_ms).sum::<f64>();
    let ours = base.total_ms()
        + classifier_ms
        + candidates
            .iter()
            .zip(chosen_share)
            .map(|(c, share)| c.total_ms() * share)
            .sum::<f64>();
    Strategy::ALL
        .iter()
        .map(|&strategy| StrategyCost {
            strategy,
            ms: match strategy {
                Strategy::Base => base.total_ms(),
                Strategy::BestAveragePair => pair(average),
                Strategy::BestDatasetPair => pair(specific),
                Strategy::Ours => ours,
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
        let costs = strategy_costs(&base, &candidates, 0.5, 1, 0, &[0.75, 0.25]);
        let ms: Vec<f64> = costs.iter().map(|c| c.ms).collect();
        // Ours: 11 + 0.5 + 0.75 · 2 + 0.25 · 32 = 21.
        assert_eq!(ms, vec![11.0, 43.0, 13.0, 21.0, 45.0, 45.0]);
        assert_eq!(costs[3].strategy, Strategy::Ours);
    }
}
