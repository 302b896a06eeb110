//! The uncertainty of a Recall@1 over test queries: a percentile-bootstrap interval of one
//! strategy's hit rate, a paired-bootstrap interval of the difference of two strategies' hit
//! rates on the same queries, and McNemar's exact test of that difference; for a mean over
//! datasets (strata), the same intervals resampled within each dataset and the stratified
//! sign-flip test of the mean difference.
//!
//! Each query's outcome is a hit or a miss. A bootstrap resample draws the queries' indices with
//! replacement; the paired bootstrap draws one set of indices for both strategies, so that what
//! the strategies share (the query's difficulty) cancels. The interval is the
//! `(1 − level) / 2` and `(1 + level) / 2` percentiles of the resampled statistic, interpolated
//! linearly between order statistics (numpy's default `percentile` method).
//!
//! The resampling stream is SplitMix64 (Steele, Lea & Flood, OOPSLA 2014) seeded by the spec,
//! an index drawn as `(x · n) >> 64` (Lemire's multiply-shift). Both are written out here rather
//! than taken from `rand` so that the stream is a fixed contract an independent script can
//! reproduce exactly (`tests/fixtures/stats/generate.py` does, with numpy and scipy): `rand`
//! documents its range sampling as free to change between versions.

use crate::EvalError;

/// Unchecked bootstrap settings, as an experiment gives them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BootstrapParams {
    /// Resamples drawn.
    pub resamples: usize,
    /// The interval's coverage, in (0, 1).
    pub level: f64,
    /// Seed of the resampling stream.
    pub seed: u64,
}

impl Default for BootstrapParams {
    /// 10,000 resamples, 95 %, seed 0 ([`BootstrapSpec::default`]).
    fn default() -> Self {
        BootstrapSpec::default().params()
    }
}

/// The most resamples a bootstrap may draw.
pub const MAX_RESAMPLES: usize = 1_000_000;

/// Checked bootstrap settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BootstrapSpec {
    resamples: usize,
    level: f64,
    seed: u64,
}

impl BootstrapParams {
    /// Checks that there are 1..=[`MAX_RESAMPLES`] resamples and the level lies in (0, 1).
    pub fn validate(self) -> Result<BootstrapSpec, EvalError> {
        if !(1..=MAX_RESAMPLES).contains(&self.resamples) {
            return Err(EvalError::Bootstrap {
                reason: format!("{} resamples, outside [1, {MAX_RESAMPLES}]", self.resamples),
            });
        }
        if !(self.level > 0.0 && self.level < 1.0) {
            return Err(EvalError::Bootstrap {
                reason: format!("level {} outside (0, 1)", self.level),
            });
        }
        Ok(BootstrapSpec {
            resamples: self.resamples,
            level: self.level,
            seed: self.seed,
        })
    }
}

impl BootstrapSpec {
    /// The settings it was checked from (what a report records).
    pub fn params(&self) -> BootstrapParams {
        BootstrapParams {
            resamples: self.resamples,
            level: self.level,
            seed: self.seed,
        }
    }
}

impl Default for BootstrapSpec {
    /// 10,000 resamples, 95 %, seed 0.
    fn default() -> Self {
        BootstrapSpec {
            resamples: 10_000,
            level: 0.95,
            seed: 0,
        }
    }
}

/// A two-sided interval of a statistic.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Interval {
    /// Its lower end.
    pub low: f64,
    /// Its upper end.
    pub high: f64,
}

impl Interval {
    /// Whether `x` lies in the interval, ends included.
    pub fn contains(&self, x: f64) -> bool {
        self.low <= x && x <= self.high
    }
}

/// SplitMix64: the resampling stream (see the module docs for why it is written out).
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// An index in `0..n` by multiply-shift.
    fn index(&mut self, n: usize) -> usize {
        ((u128::from(self.next()) * n as u128) >> 64) as usize
    }
}

/// The fraction of hits.
fn hit_rate(hits: &[bool]) -> f64 {
    hits.iter().filter(|&&h| h).count() as f64 / hits.len() as f64
}

/// The `q`-quantile (0 ≤ q ≤ 1) of sorted values, linear between order statistics.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let at = q * (sorted.len() - 1) as f64;
    let below = at.floor() as usize;
    let above = (below + 1).min(sorted.len() - 1);
    sorted[below] + (at - below as f64) * (sorted[above] - sorted[below])
}

/// The interval of the resampled mean of per-query `values` (one per query), or, with several
/// strata, of the mean over strata of each stratum's resampled mean.
///
/// Each stratum is resampled within itself (a stratified bootstrap: a dataset keeps its own
/// number of queries in every resample), all from one stream: per resample, stratum by stratum,
/// each stratum's indices in turn. With one stratum this is the plain bootstrap.
fn bootstrap(strata: &[Vec<f64>], spec: BootstrapSpec) -> Interval {
    let mut stream = SplitMix64(spec.seed);
    let k = strata.len() as f64;
    let mut means: Vec<f64> = (0..spec.resamples)
        .map(|_| {
            strata
                .iter()
                .map(|values| {
                    let n = values.len();
                    (0..n).map(|_| values[stream.index(n)]).sum::<f64>() / n as f64
                })
                .sum::<f64>()
                / k
        })
        .collect();
    means.sort_by(f64::total_cmp);
    let tail = (1.0 - spec.level) / 2.0;
    Interval {
        low: quantile(&means, tail),
        high: quantile(&means, 1.0 - tail),
    }
}

/// 1 for a hit, 0 for a miss.
fn indicator(hits: &[bool]) -> Vec<f64> {
    hits.iter().map(|&h| f64::from(u8::from(h))).collect()
}

/// The percentile-bootstrap interval of the hit rate of `hits` (one outcome per query).
pub fn hit_rate_interval(hits: &[bool], spec: BootstrapSpec) -> Result<Interval, EvalError> {
    mean_hit_rate_interval(&[hits], spec)
}

/// The stratified-bootstrap interval of the mean over strata (datasets) of each stratum's hit
/// rate: the uncertainty of a mean row, each dataset resampled within itself.
pub fn mean_hit_rate_interval(
    strata: &[&[bool]],
    spec: BootstrapSpec,
) -> Result<Interval, EvalError> {
    if strata.is_empty() || strata.iter().any(|s| s.is_empty()) {
        return Err(EvalError::NoQueries);
    }
    let values: Vec<Vec<f64>> = strata.iter().map(|s| indicator(s)).collect();
    Ok(bootstrap(&values, spec))
}

/// Checks that two strategies' outcomes are of the same, non-empty set of queries.
fn paired(a: &[bool], b: &[bool]) -> Result<(), EvalError> {
    if a.len() != b.len() {
        return Err(EvalError::LengthMismatch {
            what: "the second strategy's outcomes",
            len: b.len(),
            expected: a.len(),
        });
    }
    if a.is_empty() {
        return Err(EvalError::NoQueries);
    }
    Ok(())
}

/// The paired-bootstrap interval of `hit_rate(a) − hit_rate(b)`, `a` and `b` the outcomes of
/// two strategies on the same queries, in the same order.
pub fn difference_interval(
    a: &[bool],
    b: &[bool],
    spec: BootstrapSpec,
) -> Result<Interval, EvalError> {
    Ok(mean_paired_difference(&[(a, b)], spec)?.interval)
}

/// The difference of two strategies' hit rates on the same queries, with its interval and
/// McNemar's p-value.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PairedDifference {
    /// `hit_rate(a) − hit_rate(b)` (over strata, the mean of each stratum's difference).
    pub difference: f64,
    /// Its paired-bootstrap interval.
    pub interval: Interval,
    /// Queries only `a` localises.
    pub only_a: usize,
    /// Queries only `b` localises.
    pub only_b: usize,
    /// McNemar's exact two-sided p-value.
    pub p_value: f64,
}

/// [`difference_interval`] and [`mcnemar_exact`] of two strategies' outcomes.
pub fn paired_difference(
    a: &[bool],
    b: &[bool],
    spec: BootstrapSpec,
) -> Result<PairedDifference, EvalError> {
    mean_paired_difference(&[(a, b)], spec)
}

/// The paired difference of two strategies over several strata (datasets), each a pair of the
/// two strategies' outcomes on that dataset's queries: the mean over strata of each stratum's
/// difference of hit rates, its stratified paired-bootstrap interval, and its p-value. With one
/// stratum the p-value is McNemar's exact test; with several it is the stratified sign-flip
/// test of the same mean (each discordant query's sign a fair coin under no difference, the
/// mean redrawn `resamples` times from the spec's stream, `p = (1 + #{|T*| ≥ |T|}) / (1 +
/// resamples)`), so that p-value and difference weigh the datasets alike (pooling the
/// discordant queries into one McNemar test would weigh queries instead).
pub fn mean_paired_difference(
    strata: &[(&[bool], &[bool])],
    spec: BootstrapSpec,
) -> Result<PairedDifference, EvalError> {
    if strata.is_empty() {
        return Err(EvalError::NoQueries);
    }
    for (a, b) in strata {
        paired(a, b)?;
    }
    let values: Vec<Vec<f64>> = strata
        .iter()
        .map(|(a, b)| {
            a.iter()
                .zip(b.iter())
                .map(|(&x, &y)| f64::from(u8::from(x)) - f64::from(u8::from(y)))
                .collect()
        })
        .collect();
    let difference = strata
        .iter()
        .map(|(a, b)| hit_rate(a) - hit_rate(b))
        .sum::<f64>()
        / strata.len() as f64;
    let (only_a, only_b) = strata
        .iter()
        .map(|(a, b)| discordant(a, b))
        .fold((0, 0), |(x, y), (a, b)| (x + a, y + b));
    let p_value = if strata.len() == 1 {
        mcnemar_counts(only_a, only_b)
    } else {
        sign_flip_p(&values, spec)
    };
    Ok(PairedDifference {
        difference,
        interval: bootstrap(&values, spec),
        only_a,
        only_b,
        p_value,
    })
}

/// The two-sided p-value of the stratified sign-flip (randomisation) test of a mean over strata
/// of per-query differences in {−1, 0, 1}: under no difference between the strategies each
/// discordant query's sign is a fair coin, so the statistic `mean over strata of (sum of the
/// stratum's differences / its queries)` is recomputed with every discordant sign drawn afresh,
/// `resamples` times from the spec's stream (per resample, stratum by stratum, one draw per
/// discordant query in order: the sign flips when the draw's top bit is set). The p-value is
/// `(1 + #{|T*| ≥ |T|}) / (1 + resamples)` (add-one, so it is never 0). With one stratum this is
/// McNemar's test estimated by simulation, which is why one stratum gets the exact test.
fn sign_flip_p(values: &[Vec<f64>], spec: BootstrapSpec) -> f64 {
    let k = values.len() as f64;
    // Per stratum: its discordant signs and its number of queries.
    let strata: Vec<(Vec<f64>, f64)> = values
        .iter()
        .map(|v| {
            let signs = v.iter().copied().filter(|&d| d != 0.0).collect();
            (signs, v.len() as f64)
        })
        .collect();
    let statistic = |flip: &mut dyn FnMut() -> bool| -> f64 {
        strata
            .iter()
            .map(|(signs, n)| {
                signs
                    .iter()
                    .map(|&d| if flip() { -d } else { d })
                    .sum::<f64>()
                    / n
            })
            .sum::<f64>()
            / k
    };
    let observed = statistic(&mut || false).abs();
    // Sums of the same few values in another order differ by rounding only.
    let tolerance = 1e-12 * observed.max(1.0);
    let mut stream = SplitMix64(spec.seed);
    let extreme = (0..spec.resamples)
        .filter(|_| statistic(&mut || stream.next() >> 63 == 1).abs() >= observed - tolerance)
        .count();
    (1 + extreme) as f64 / (1 + spec.resamples) as f64
}

/// The discordant queries: those only `a` localises, and those only `b` does.
fn discordant(a: &[bool], b: &[bool]) -> (usize, usize) {
    let only_a = a.iter().zip(b).filter(|&(&x, &y)| x && !y).count();
    let only_b = a.iter().zip(b).filter(|&(&x, &y)| !x && y).count();
    (only_a, only_b)
}

/// McNemar's exact test of two strategies on the same queries: the two-sided binomial test
/// (p = ½) of the discordant queries, `min(1, 2 · P(X ≤ min(only_a, only_b)))` with
/// `X ~ Binomial(only_a + only_b, ½)`; 1 when no query is discordant. Summed in log space, so
/// thousands of discordant queries do not underflow.
pub fn mcnemar_exact(a: &[bool], b: &[bool]) -> Result<f64, EvalError> {
    paired(a, b)?;
    let (only_a, only_b) = discordant(a, b);
    Ok(mcnemar_counts(only_a, only_b))
}

/// [`mcnemar_exact`] from the counts of discordant queries.
fn mcnemar_counts(only_a: usize, only_b: usize) -> f64 {
    let n = only_a + only_b;
    if n == 0 {
        return 1.0;
    }
    let k = only_a.min(only_b);
    // log P(X = i), from log P(X = 0) = −n ln 2 by the ratio (n − i + 1) / i.
    let mut log_pmf = Vec::with_capacity(k + 1);
    let mut at = -(n as f64) * std::f64::consts::LN_2;
    log_pmf.push(at);
    for i in 1..=k {
        at += ((n - i + 1) as f64).ln() - (i as f64).ln();
        log_pmf.push(at);
    }
    let top = log_pmf.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let tail = top.exp() * log_pmf.iter().map(|l| (l - top).exp()).sum::<f64>();
    (2.0 * tail).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(resamples: usize, seed: u64) -> BootstrapSpec {
        BootstrapParams {
            resamples,
            level: 0.95,
            seed,
        }
        .validate()
        .unwrap()
    }

    #[test]
    fn splitmix64_is_the_published_stream() {
        // The first outputs for seed 0 in the reference implementation (Vigna's splitmix64.c).
        let mut s = SplitMix64(0);
        assert_eq!(s.next(), 0xe220_a839_7b1d_cdaf);
        assert_eq!(s.next(), 0x6e78_9e6a_a1b9_65f4);
        assert_eq!(s.next(), 0x06c4_5d18_8009_454f);
    }

    #[test]
    fn the_interval_holds_the_hit_rate_and_narrows_with_more_queries() {
        let few: Vec<bool> = (0..40).map(|i| i % 3 != 0).collect();
        let many: Vec<bool> = (0..4000).map(|i| i % 3 != 0).collect();
        let a = hit_rate_interval(&few, spec(2000, 1)).unwrap();
        let b = hit_rate_interval(&many, spec(2000, 1)).unwrap();
        assert!(a.contains(hit_rate(&few)) && b.contains(hit_rate(&many)));
        assert!(b.high - b.low < (a.high - a.low) / 5.0);
        // Deterministic for a seed.
        assert_eq!(a, hit_rate_interval(&few, spec(2000, 1)).unwrap());
    }

    #[test]
    fn identical_strategies_differ_by_nothing() {
        let hits: Vec<bool> = (0..50).map(|i| i % 4 == 0).collect();
        let d = paired_difference(&hits, &hits, spec(500, 3)).unwrap();
        assert_eq!(d.difference, 0.0);
        assert_eq!((d.interval.low, d.interval.high), (0.0, 0.0));
        assert_eq!((d.only_a, d.only_b, d.p_value), (0, 0, 1.0));
    }

    #[test]
    fn mcnemar_matches_the_binomial_by_hand() {
        // 1 query only a localises, 6 only b: 2 · (1 + 7) / 2^7 = 0.125.
        let a = [true, false, false, false, false, false, false, true];
        let b = [false, true, true, true, true, true, true, true];
        let close = |p: f64| (p - 0.125).abs() < 1e-12;
        assert!(close(mcnemar_exact(&a, &b).unwrap()));
        assert!(close(mcnemar_exact(&b, &a).unwrap()));
        // Many discordant queries, evenly split: p = 1 (capped), and no underflow far apart.
        let n = 5000;
        let even: Vec<bool> = (0..n).map(|i| i % 2 == 0).collect();
        let odd: Vec<bool> = (0..n).map(|i| i % 2 == 1).collect();
        assert_eq!(mcnemar_exact(&even, &odd).unwrap(), 1.0);
        let lopsided: Vec<bool> = (0..n).map(|i| i % 10 != 0).collect();
        let p = mcnemar_exact(&lopsided, &vec![false; n]).unwrap();
        assert!(p == 0.0 || (p > 0.0 && p < 1e-300), "{p}");
    }

    #[test]
    fn the_sign_flip_test_of_a_mean_row() {
        // Two datasets where a always localises and b never does: only flipping every sign
        // reaches |T| = 1 (a chance of 2 in 2^60), so p is the add-one floor.
        let (a, b) = (vec![true; 30], vec![false; 30]);
        let d = mean_paired_difference(&[(&a, &b), (&a, &b)], spec(999, 5)).unwrap();
        assert_eq!((d.difference, d.p_value), (1.0, 1.0 / 1000.0));
        // Identical strategies: every draw is as extreme as the observed 0, so p = 1.
        let d = mean_paired_difference(&[(&a, &a), (&b, &b)], spec(999, 5)).unwrap();
        assert_eq!(d.p_value, 1.0);
        // One dataset keeps McNemar's exact test.
        let one = mean_paired_difference(&[(&a[..8], &b[..8])], spec(999, 5)).unwrap();
        assert!((one.p_value - 2.0 / 256.0).abs() < 1e-15);
    }

    #[test]
    fn bad_settings_and_unpaired_outcomes_are_refused() {
        for (resamples, level) in [
            (0, 0.95),
            (MAX_RESAMPLES + 1, 0.95),
            (10, 1.0),
            (10, f64::NAN),
        ] {
            let p = BootstrapParams {
                resamples,
                level,
                seed: 0,
            };
            assert!(p.validate().is_err(), "{p:?}");
        }
        assert!(mcnemar_exact(&[true], &[true, false]).is_err());
        assert!(hit_rate_interval(&[], spec(10, 0)).is_err());
    }
}
