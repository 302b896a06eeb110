//! Per-strategy summaries of a run of localisations: Recall@1 when the ground truth is known,
//! and the per-query time's median and 95th percentile. The report's `online.json` holds the
//! same fields (`vpr_eval::report::OnlineStrategy`), which the binary fills from these.

use serde::{Deserialize, Serialize};

use crate::localizer::Localization;

/// One strategy's summary over a run of localisations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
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

/// The nearest-rank `p`-th percentile (0–100) of sorted values; 0 for none.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Summarises `runs`: each localisation and, when the ground truth is known, whether its top-1
/// is correct.
pub fn summarize(strategy: &str, runs: &[(&Localization, Option<bool>)]) -> Summary {
    let mut times: Vec<f64> = runs.iter().map(|(l, _)| l.times.total_ms()).collect();
    times.sort_by(f64::total_cmp);
    let judged: Vec<bool> = runs.iter().filter_map(|(_, c)| *c).collect();
    let recall_at_1 = (!judged.is_empty() && judged.len() == runs.len())
        .then(|| judged.iter().filter(|&&c| c).count() as f64 / judged.len() as f64);
    Summary {
        strategy: strategy.to_owned(),
        queries: runs.len(),
        recall_at_1,
        p50_ms: percentile(&times, 50.0),
        p95_ms: percentile(&times, 95.0),
        mean_ms: if times.is_empty() {
            0.0
        } else {
            times.iter().sum::<f64>() / times.len() as f64
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::localizer::StepTimes;

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=20).map(f64::from).collect();
        assert_eq!(percentile(&v, 50.0), 10.0);
        assert_eq!(percentile(&v, 95.0), 19.0);
        assert_eq!(percentile(&v, 100.0), 20.0);
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert_eq!(percentile(&[], 50.0), 0.0);
    }

    #[test]
    fn summaries_count_correct_top1s() {
        let l = |ms: f64| Localization {
            chosen: None,
            top: Vec::new(),
            certified: None,
            times: StepTimes {
                describe_base_ms: ms,
                ..StepTimes::default()
            },
        };
        let (a, b, c) = (l(1.0), l(3.0), l(2.0));
        let s = summarize(
            "ours",
            &[(&a, Some(true)), (&b, Some(false)), (&c, Some(true))],
        );
        assert_eq!(s.recall_at_1, Some(2.0 / 3.0));
        assert_eq!((s.p50_ms, s.p95_ms, s.mean_ms), (2.0, 3.0, 2.0));
        assert_eq!(summarize("ours", &[(&a, None)]).recall_at_1, None);
    }
}
