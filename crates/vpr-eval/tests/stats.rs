//! `vpr_eval::stats` against the values `tests/fixtures/stats/generate.py` computed
//! independently with numpy and scipy from the same per-query outcomes.

use std::path::PathBuf;

use serde::Deserialize;
use vpr_eval::stats::{
    BootstrapParams, BootstrapSpec, Interval, hit_rate_interval, mean_hit_rate_interval,
    mean_paired_difference, paired_difference,
};

/// The generator's output, `tests/fixtures/stats/cases.json`.
#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
    stratified: Vec<Stratified>,
}

/// A mean row: several datasets' outcomes of two strategies, resampled within each dataset.
#[derive(Deserialize)]
struct Stratified {
    a: Vec<Vec<u8>>,
    b: Vec<Vec<u8>>,
    resamples: usize,
    level: f64,
    seed: u64,
    mean_hit_rate: f64,
    mean_difference: f64,
    hit_rate_interval: [f64; 2],
    difference_interval: [f64; 2],
    only_a: usize,
    only_b: usize,
    p_value: f64,
}

fn spec(resamples: usize, level: f64, seed: u64) -> BootstrapSpec {
    BootstrapParams {
        resamples,
        level,
        seed,
    }
    .validate()
    .unwrap()
}

fn hits(outcomes: &[u8]) -> Vec<bool> {
    outcomes.iter().map(|&h| h == 1).collect()
}

/// Equal up to the rounding of scipy's binomial test.
fn assert_p(got: f64, want: f64, what: &str) {
    assert!(
        (got - want).abs() <= 1e-12 * want.max(1e-300),
        "{what}: p {got} vs scipy's {want}"
    );
}

/// One case: two strategies' outcomes and what numpy and scipy make of them.
#[derive(Deserialize)]
struct Case {
    a: Vec<u8>,
    b: Vec<u8>,
    resamples: usize,
    level: f64,
    seed: u64,
    hit_rate_interval: [f64; 2],
    difference_interval: [f64; 2],
    only_a: usize,
    only_b: usize,
    p_value: f64,
}

fn fixture() -> Fixture {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/stats/cases.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (run generate.py beside it)", path.display()));
    serde_json::from_str(&text).unwrap()
}

/// Equal up to the rounding of summing a resample's values in another order.
fn assert_interval(got: Interval, want: [f64; 2], what: &str) {
    assert!(
        (got.low - want[0]).abs() < 1e-12 && (got.high - want[1]).abs() < 1e-12,
        "{what}: {got:?} vs numpy's {want:?}"
    );
}

#[test]
fn intervals_and_p_values_equal_numpy_and_scipy() {
    let cases = fixture().cases;
    assert_eq!(cases.len(), 3);
    for c in cases {
        let spec = spec(c.resamples, c.level, c.seed);
        let (a, b) = (hits(&c.a), hits(&c.b));
        let what = format!("{} queries, seed {}", a.len(), c.seed);
        assert_interval(
            hit_rate_interval(&a, spec).unwrap(),
            c.hit_rate_interval,
            &what,
        );
        let d = paired_difference(&a, &b, spec).unwrap();
        assert_interval(d.interval, c.difference_interval, &what);
        assert_eq!((d.only_a, d.only_b), (c.only_a, c.only_b), "{what}");
        assert_p(d.p_value, c.p_value, &what);
        assert!(d.interval.contains(d.difference), "{what}");
    }
}

#[test]
fn stratified_intervals_of_a_mean_row_equal_numpy() {
    let cases = fixture().stratified;
    assert_eq!(cases.len(), 1);
    for c in cases {
        let spec = spec(c.resamples, c.level, c.seed);
        let a: Vec<Vec<bool>> = c.a.iter().map(|s| hits(s)).collect();
        let b: Vec<Vec<bool>> = c.b.iter().map(|s| hits(s)).collect();
        let what = format!("{} strata, seed {}", a.len(), c.seed);
        let strata: Vec<&[bool]> = a.iter().map(Vec::as_slice).collect();
        let interval = mean_hit_rate_interval(&strata, spec).unwrap();
        assert_interval(interval, c.hit_rate_interval, &what);
        assert!(interval.contains(c.mean_hit_rate), "{what}");
        let pairs: Vec<(&[bool], &[bool])> = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x.as_slice(), y.as_slice()))
            .collect();
        let d = mean_paired_difference(&pairs, spec).unwrap();
        assert!((d.difference - c.mean_difference).abs() < 1e-12, "{what}");
        assert_interval(d.interval, c.difference_interval, &what);
        assert_eq!((d.only_a, d.only_b), (c.only_a, c.only_b), "{what}");
        // The sign-flip test's p is a count over the same draws: equal exactly.
        assert_eq!(d.p_value, c.p_value, "{what}");
    }
}
