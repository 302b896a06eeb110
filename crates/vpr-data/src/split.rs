//! The paper's geographic split of a dataset's queries by order: train, validation, test.

use std::ops::Range;

use serde::{Deserialize, Serialize};

use crate::{DataError, Result};

/// How a dataset takes part in an experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DatasetRole {
    /// Split into train, validation and test by query order.
    Combined,
    /// Test only: never seen in training ("unseen" in the paper).
    Unseen,
}

/// Unchecked split fractions, as written in a manifest.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplitParams {
    /// Fraction of queries, from the start, used for training.
    pub train: f64,
    /// Fraction that follows, used for validation; the rest is the test split.
    pub val: f64,
}

impl Default for SplitParams {
    /// The paper's 60 % / 20 % / 20 %.
    fn default() -> Self {
        SplitParams {
            train: 0.6,
            val: 0.2,
        }
    }
}

/// A validated split: fractions, or the counts of the paper's Table I.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SplitSpec {
    train: f64,
    val: f64,
    table_one: bool,
}

impl SplitSpec {
    /// The paper's Table I counts ([`Splits::table_one`]) in place of the fractions.
    pub fn table_one() -> Self {
        let p = SplitParams::default();
        SplitSpec {
            train: p.train,
            val: p.val,
            table_one: true,
        }
    }
}

impl SplitParams {
    /// Checks that both fractions are in [0, 1] and leave a non-empty share for testing.
    pub fn validate(self) -> Result<SplitSpec> {
        let ok = |f: f64| f.is_finite() && (0.0..=1.0).contains(&f);
        if !ok(self.train) || !ok(self.val) || self.train + self.val >= 1.0 {
            return Err(DataError::Split {
                reason: format!(
                    "train {} and val {} must lie in [0, 1] and sum to less than 1",
                    self.train, self.val
                ),
            });
        }
        Ok(SplitSpec {
            train: self.train,
            val: self.val,
            table_one: false,
        })
    }
}

/// Query ranges of one dataset's splits.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Splits {
    /// Training queries.
    pub train: Range<usize>,
    /// Validation queries.
    pub val: Range<usize>,
    /// Test queries.
    pub test: Range<usize>,
}

impl Splits {
    /// Splits `n_queries` by order: the first `train` share, the next `val` share, the rest.
    /// Boundaries are `floor(n · fraction)`, as the paper's `int()` slicing gives; a
    /// [`SplitSpec::table_one`] spec gives [`Splits::table_one`]'s counts instead.
    pub fn geographic(n_queries: usize, spec: SplitSpec) -> Self {
        if spec.table_one {
            return Self::table_one(n_queries);
        }
        // The small epsilon keeps 0.7 + 0.1 of 10 queries at 8, not 7.99… → 7.
        let cut = |f: f64| ((n_queries as f64 * f + 1e-9).floor() as usize).min(n_queries);
        let a = cut(spec.train);
        let b = cut(spec.train + spec.val).max(a);
        Splits {
            train: 0..a,
            val: a..b,
            test: b..n_queries,
        }
    }

    /// The counts of the paper's Table I: train `⌊0.6 n⌋`, validation `⌊0.2 n⌋ − 1`, test the
    /// rest, which reproduces all four of its rows (its validation split is one query short of
    /// [`geographic`](Self::geographic)'s). Fewer than 10 queries leave validation empty.
    pub fn table_one(n_queries: usize) -> Self {
        let train = n_queries * 3 / 5;
        let val = (n_queries / 5).saturating_sub(1);
        Splits {
            train: 0..train,
            val: train..train + val,
            test: train + val..n_queries,
        }
    }

    /// A test-only dataset: every query is a test query.
    pub fn test_only(n_queries: usize) -> Self {
        Splits {
            train: 0..0,
            val: 0..0,
            test: 0..n_queries,
        }
    }

    /// The splits a dataset of `role` gets.
    pub fn for_role(role: DatasetRole, n_queries: usize, spec: SplitSpec) -> Self {
        match role {
            DatasetRole::Combined => Self::geographic(n_queries, spec),
            DatasetRole::Unseen => Self::test_only(n_queries),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_split_of_spedtest() {
        let s = Splits::geographic(607, SplitParams::default().validate().unwrap());
        assert_eq!(
            s,
            Splits {
                train: 0..364,
                val: 364..485,
                test: 485..607
            }
        );
        let s = Splits::for_role(
            DatasetRole::Unseen,
            210,
            SplitParams::default().validate().unwrap(),
        );
        assert_eq!(s.test, 0..210);
        assert!(s.train.is_empty() && s.val.is_empty());
    }

    #[test]
    fn table_one_gives_the_papers_counts() {
        // Gardens Point, Nordland, Pittsburgh and SFU Mountain as Table I lists them.
        for (n, want) in [
            (200, (120, 39, 41)),
            (2760, (1656, 551, 553)),
            (1000, (600, 199, 201)),
            (238, (142, 46, 50)),
        ] {
            let s = Splits::table_one(n);
            assert_eq!((s.train.len(), s.val.len(), s.test.len()), want, "{n}");
            assert_eq!(
                (s.train.start, s.val.start, s.test.end),
                (0, s.train.end, n)
            );
            assert_eq!(s.val.end, s.test.start);
        }
        assert_eq!(Splits::table_one(9).val.len(), 0);
        let by_spec = Splits::for_role(DatasetRole::Combined, 238, SplitSpec::table_one());
        assert_eq!(by_spec, Splits::table_one(238));
        assert_eq!(Splits::table_one(0).test, 0..0);
    }

    #[test]
    fn bad_fractions_are_rejected() {
        for (train, val) in [(0.8, 0.2), (-0.1, 0.2), (f64::NAN, 0.1), (0.5, 1.5)] {
            assert!(
                SplitParams { train, val }.validate().is_err(),
                "{train} {val}"
            );
        }
    }
}
