//! The compute cost of each strategy per query, from the measured cost of each technique: a
//! strategy costs the describing and matching of every technique it runs, and techniques that
//! read one network pass ([`SharedPass`]) pay that pass once.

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
    /// The experiment's other techniques described by the same network pass (empty when it
    /// shares none); `describe_ms` is still this technique's pass alone.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub shares_pass_with: Vec<String>,
}

impl TechniqueCost {
    /// Describing plus matching.
    pub fn total_ms(&self) -> f64 {
        self.describe_ms + self.match_ms
    }
}

/// One network pass that describes several techniques at once (outputs of one ONNX model),
/// and what it costs per query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SharedPass {
    /// The techniques it describes, in the experiment's order.
    pub techniques: Vec<String>,
    /// Milliseconds to describe one query image with all of them in the one pass.
    pub describe_ms: f64,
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
///
/// Techniques in one of `passes` are described together, as the pipeline and the online path
/// describe them: the base step runs the base's whole pass when it has one (so a candidate in
/// it adds only its matching), and fusing everything runs each pass once. A pair of
/// candidates in a pass without the base, which no strategy here runs alone, is not special.
pub fn strategy_costs(
    strategies: &[Strategy],
    base: &TechniqueCost,
    candidates: &[TechniqueCost],
    passes: &[SharedPass],
    average: usize,
    specific: usize,
    ours_run: OursRun<'_>,
) -> Vec<StrategyCost> {
    let pass_of = |t: &TechniqueCost| passes.iter().find(|p| p.techniques.contains(&t.technique));
    let base_pass = pass_of(base);
    let base_step = base.match_ms + base_pass.map_or(base.describe_ms, |p| p.describe_ms);
    // What a candidate adds to the base step.
    let extra = |c: &TechniqueCost| match base_pass {
        Some(p) if p.techniques.contains(&c.technique) => c.match_ms,
        _ => c.total_ms(),
    };
    let extra_of = |i: usize| candidates.get(i).map_or(0.0, extra);
    let pair = |c: usize| base_step + extra_of(c);
    let all = all_ms(base, candidates, passes);
    let chosen = candidates
        .iter()
        .zip(ours_run.chosen_share)
        .map(|(c, share)| extra(c) * share)
        .sum::<f64>();
    let ours = base_step + ours_run.classifier_ms + chosen;
    let gated = ours_run.gated.map_or(ours, |(fallback, abstained)| {
        let fallback_ms = match fallback {
            Fallback::Base => 0.0,
            Fallback::BestAveragePair => extra_of(average),
        };
        base_step + ours_run.classifier_ms + (1.0 - abstained) * chosen + abstained * fallback_ms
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

/// Every technique described and matched, each of `passes` with two or more of them once.
fn all_ms(base: &TechniqueCost, candidates: &[TechniqueCost], passes: &[SharedPass]) -> f64 {
    let every: Vec<&TechniqueCost> = std::iter::once(base).chain(candidates).collect();
    let in_pass = |t: &TechniqueCost| {
        passes.iter().position(|p| {
            p.techniques.contains(&t.technique)
                && every
                    .iter()
                    .filter(|o| p.techniques.contains(&o.technique))
                    .count()
                    > 1
        })
    };
    let mut counted = vec![false; passes.len()];
    every
        .iter()
        .map(|t| {
            t.match_ms
                + match in_pass(t) {
                    Some(p) if counted[p] => 0.0,
                    Some(p) => {
                        counted[p] = true;
                        passes[p].describe_ms
                    }
                    None => t.describe_ms,
                }
        })
        .sum()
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
            shares_pass_with: Vec::new(),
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
        let costs = strategy_costs(&Strategy::ALL, &base, &candidates, &[], 1, 0, run);
        let ms: Vec<f64> = costs.iter().map(|c| c.ms).collect();
        // Ours: 11 + 0.5 + 0.75 · 2 + 0.25 · 32 = 21; gated: 11.5 + 0.5 · 9.5 + 0.5 · 32 = 32.25.
        assert_eq!(ms, vec![11.0, 43.0, 13.0, 21.0, 32.25, 45.0, 45.0]);
        assert_eq!(costs[3].strategy, Strategy::Ours);
        let paper = strategy_costs(&Strategy::PAPER, &base, &candidates, &[], 1, 0, run);
        assert_eq!(paper.len(), 6);
        assert_eq!(paper[4].strategy, Strategy::Oracle);
    }

    #[test]
    fn a_shared_pass_is_paid_once() {
        let base = cost("b", 10.0, 1.0);
        let candidates = [
            cost("x", 2.0, 0.0),
            cost("y", 30.0, 2.0),
            cost("z", 28.0, 1.0),
        ];
        let run = OursRun {
            classifier_ms: 0.5,
            chosen_share: &[0.5, 0.25, 0.25],
            gated: Some((Fallback::BestAveragePair, 0.5)),
        };
        // y and z are outputs of one network: 35 ms for both.
        let pass = SharedPass {
            techniques: vec!["y".into(), "z".into()],
            describe_ms: 35.0,
        };
        let ms = |passes: &[SharedPass], base: &TechniqueCost| -> Vec<f64> {
            strategy_costs(&Strategy::ALL, base, &candidates, passes, 1, 2, run)
                .iter()
                .map(|c| c.ms)
                .collect()
        };
        // Without the pass everything is 11 + 2 + 32 + 29 = 74; with it 11 + 2 + 35 + 3 = 51.
        // Pairs and ours are unchanged: the base is in no pass.
        let alone = ms(&[], &base);
        assert_eq!(alone[5], 74.0);
        let shared = ms(std::slice::from_ref(&pass), &base);
        assert_eq!(shared[..5], alone[..5]);
        assert_eq!(shared[5..], [51.0, 51.0]);
        // A base in the pass: its step runs the whole pass (35 + 2 match), a candidate in the
        // pass adds its matching alone. Base 32 (its own pass); pairs: y 37 + 2 = 39, z 37 + 1
        // = 38; ours 37.5 + 0.5·2 + 0.25·2 + 0.25·1 = 39.25; gated 37.5 + 0.5·1.75 + 0.5·2 =
        // 39.375; all: the pass 35, the matching of b, y and z 2 + 2 + 1, and x 2: 42.
        let mut in_pass = pass.clone();
        in_pass.techniques.insert(0, "b".into());
        let b = cost("b", 30.0, 2.0);
        let with_base = ms(std::slice::from_ref(&in_pass), &b);
        assert_eq!(with_base, vec![32.0, 39.0, 38.0, 39.25, 39.375, 42.0, 42.0]);
    }
}
