//! `vpr_eval::stats` against the values `tests/fixtures/stats/generate.py` computed
//! independently with numpy and scipy from the same per-query outcomes.

use std::path::PathBuf;

use serde::Deserialize;
use vpr_eval::stats::{BootstrapParams, Interval, hit_rate_interval, paired_difference};

/// The generator's output, `tests/fixtures/stats/cases.json`.
#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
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
        let spec = BootstrapParams {
            resamples: c.resamples,
            level: c.level,
            seed: c.seed,
        }
        .validate()
        .unwrap();
        let a: Vec<bool> = c.a.iter().map(|&h| h == 1).collect();
        let b: Vec<bool> = c.b.iter().map(|&h| h == 1).collect();
        let what = format!("{} queries, seed {}", a.len(), c.seed);
        assert_interval(
            hit_rate_interval(&a, spec).unwrap(),
            c.hit_rate_interval,
            &what,
        );
        let d = paired_difference(&a, &b, spec).unwrap();
        assert_interval(d.interval, c.difference_interval, &what);
        assert_eq!((d.only_a, d.only_b), (c.only_a, c.only_b), "{what}");
        assert!(
            (d.p_value - c.p_value).abs() <= 1e-12 * c.p_value.max(1e-300),
            "{what}: p {} vs scipy's {}",
            d.p_value,
            c.p_value
        );
        assert!(d.interval.contains(d.difference), "{what}");
    }
}
