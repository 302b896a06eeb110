//! The classifier's settings, as an experiment's `[classifier]` table gives them, and the
//! ranges they must lie in, checked before libtorch sees them.
//!
//! libtorch panics or aborts on settings a manifest can easily hold (a hidden layer of width 0,
//! a learning rate of 1e308) and allocates whatever a width asks for (4e9 wide is 16 GB before
//! the first step), so every setting gets a range here. The ranges are wide — far beyond the
//! paper's sweep — and exist to turn nonsense into a clear error, not to tune anything.

use std::ops::RangeInclusive;

use serde::{Deserialize, Serialize};

use crate::{ClassifierError, Difference, Result};

/// Widths a hidden layer may have.
pub const WIDTHS: RangeInclusive<usize> = 1..=4096;
/// The most hidden layers a network may have.
pub const MAX_HIDDEN_LAYERS: usize = 8;
/// Learning rates Adam may be given.
pub const LEARNING_RATES: RangeInclusive<f64> = 1e-8..=1.0;
/// Mini-batch sizes.
pub const BATCH_SIZES: RangeInclusive<usize> = 1..=65_536;
/// PCA components the base descriptor may be reduced to.
pub const PCA_DIMS: RangeInclusive<usize> = 1..=65_536;
/// Bounds on the number of epochs.
pub const EPOCHS: RangeInclusive<usize> = 1..=100_000;

/// Classifier settings of an experiment, not yet checked (the paper's final model by default):
/// the features' PCA, the network's shape, how it is trained and which way the difference is
/// taken.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassifierParams {
    /// PCA components of the base descriptor.
    pub pca_dims: usize,
    /// Widths of the hidden layers.
    pub hidden: Vec<usize>,
    /// Dropout after each hidden layer.
    pub dropout: f64,
    /// Adam's learning rate.
    pub learning_rate: f64,
    /// Mini-batch size.
    pub batch_size: usize,
    /// Upper bound on epochs.
    pub max_epochs: usize,
    /// Seed of every random choice in training (libtorch's generator: initial weights,
    /// shuffling, dropout).
    pub seed: u64,
    /// Whether the network has an extra output for "no candidate localises the query".
    pub none_class: bool,
    /// The difference vector's sign.
    pub difference: Difference,
    /// Which correct reference a training query's features are taken against.
    pub train_reference: TrainReference,
}

/// Which of a training query's correct references its difference features are taken against.
/// The paper builds them from "the ground truth reference"; with a tolerance window (±2 frames)
/// a query has several, and which one moves the features.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrainReference {
    /// The correct reference the base technique scores highest: the one it would retrieve if it
    /// retrieved a correct one, as at test time the features use the base's top-1.
    #[default]
    BestCorrect,
    /// The middle one of the listed correct references (the centre of the window).
    Centre,
    /// The first listed correct reference.
    First,
}

impl TrainReference {
    /// The reference to use among `correct` (in the ground truth's order), given the one the
    /// base scores highest; `None` when the query has no correct reference.
    pub fn pick(self, correct: &[usize], best_correct: Option<usize>) -> Option<usize> {
        match self {
            TrainReference::BestCorrect => best_correct,
            TrainReference::Centre => correct.get(correct.len() / 2).copied(),
            TrainReference::First => correct.first().copied(),
        }
    }
}

impl Default for ClassifierParams {
    /// The paper's final model.
    fn default() -> Self {
        ClassifierParams {
            pca_dims: 128,
            hidden: vec![32],
            dropout: 0.126450,
            learning_rate: 4.550325e-4,
            batch_size: 8,
            max_epochs: 100,
            seed: 0,
            none_class: false,
            difference: Difference::QueryMinusRef,
            train_reference: TrainReference::BestCorrect,
        }
    }
}

impl ClassifierParams {
    /// Checks every setting against its range; the error names the first one outside it.
    pub fn validate(&self) -> Result<()> {
        let outside = |param: &'static str, value: String, range: String| ClassifierError::Config {
            param,
            reason: format!("{value} lies outside {range}"),
        };
        if !PCA_DIMS.contains(&self.pca_dims) {
            let range = format!("[{}, {}]", PCA_DIMS.start(), PCA_DIMS.end());
            return Err(outside("pca_dims", self.pca_dims.to_string(), range));
        }
        if self.hidden.len() > MAX_HIDDEN_LAYERS {
            return Err(ClassifierError::Config {
                param: "hidden",
                reason: format!(
                    "{} layers, more than {MAX_HIDDEN_LAYERS}",
                    self.hidden.len()
                ),
            });
        }
        if let Some(&width) = self.hidden.iter().find(|w| !WIDTHS.contains(w)) {
            let range = format!("[{}, {}]", WIDTHS.start(), WIDTHS.end());
            return Err(outside("hidden", format!("width {width}"), range));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(outside(
                "dropout",
                self.dropout.to_string(),
                "[0, 1)".into(),
            ));
        }
        if !LEARNING_RATES.contains(&self.learning_rate) {
            let range = format!("[{:e}, {}]", LEARNING_RATES.start(), LEARNING_RATES.end());
            return Err(outside(
                "learning_rate",
                format!("{:e}", self.learning_rate),
                range,
            ));
        }
        if !BATCH_SIZES.contains(&self.batch_size) {
            let range = format!("[{}, {}]", BATCH_SIZES.start(), BATCH_SIZES.end());
            return Err(outside("batch_size", self.batch_size.to_string(), range));
        }
        if !EPOCHS.contains(&self.max_epochs) {
            let range = format!("[{}, {}]", EPOCHS.start(), EPOCHS.end());
            return Err(outside("max_epochs", self.max_epochs.to_string(), range));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reason(params: ClassifierParams) -> String {
        params.validate().unwrap_err().to_string()
    }

    #[test]
    fn the_paper_and_its_sweep_lie_inside_the_ranges() {
        ClassifierParams::default().validate().unwrap();
        let widest = ClassifierParams {
            hidden: vec![256; 3],
            dropout: 0.5,
            learning_rate: 1e-2,
            batch_size: 64,
            ..ClassifierParams::default()
        };
        widest.validate().unwrap();
        let linear = ClassifierParams {
            hidden: vec![],
            ..ClassifierParams::default()
        };
        linear.validate().unwrap();
    }

    #[test]
    fn settings_libtorch_cannot_take_are_refused_by_name() {
        let p = ClassifierParams::default;
        let cases = [
            (
                ClassifierParams {
                    hidden: vec![0],
                    ..p()
                },
                "invalid classifier setting `hidden`: width 0 lies outside [1, 4096]",
            ),
            (
                ClassifierParams {
                    hidden: vec![4_000_000_000],
                    ..p()
                },
                "invalid classifier setting `hidden`: width 4000000000 lies outside [1, 4096]",
            ),
            (
                ClassifierParams {
                    hidden: vec![8; 9],
                    ..p()
                },
                "invalid classifier setting `hidden`: 9 layers, more than 8",
            ),
            (
                ClassifierParams {
                    learning_rate: 1e308,
                    ..p()
                },
                "invalid classifier setting `learning_rate`: 1e308 lies outside [1e-8, 1]",
            ),
            (
                ClassifierParams {
                    learning_rate: f64::NAN,
                    ..p()
                },
                "invalid classifier setting `learning_rate`: NaN lies outside [1e-8, 1]",
            ),
            (
                ClassifierParams {
                    learning_rate: 0.0,
                    ..p()
                },
                "invalid classifier setting `learning_rate`: 0e0 lies outside [1e-8, 1]",
            ),
            (
                ClassifierParams {
                    dropout: 1.0,
                    ..p()
                },
                "invalid classifier setting `dropout`: 1 lies outside [0, 1)",
            ),
            (
                ClassifierParams {
                    batch_size: 0,
                    ..p()
                },
                "invalid classifier setting `batch_size`: 0 lies outside [1, 65536]",
            ),
            (
                ClassifierParams {
                    max_epochs: 1 << 40,
                    ..p()
                },
                "invalid classifier setting `max_epochs`: 1099511627776 lies outside [1, 100000]",
            ),
            (
                ClassifierParams { pca_dims: 0, ..p() },
                "invalid classifier setting `pca_dims`: 0 lies outside [1, 65536]",
            ),
        ];
        for (params, expected) in cases {
            assert_eq!(reason(params), expected);
        }
    }

    #[test]
    fn each_training_reference_picks_its_correct_one() {
        let correct = [10, 11, 12, 13, 14];
        assert_eq!(TrainReference::First.pick(&correct, Some(13)), Some(10));
        assert_eq!(TrainReference::Centre.pick(&correct, Some(13)), Some(12));
        assert_eq!(
            TrainReference::BestCorrect.pick(&correct, Some(13)),
            Some(13)
        );
        assert_eq!(TrainReference::Centre.pick(&[], None), None);
        // Written in manifests in kebab case; the default is the base's best correct one.
        let p: ClassifierParams = serde_json::from_str(r#"{"train_reference": "centre"}"#).unwrap();
        assert_eq!(p.train_reference, TrainReference::Centre);
        assert_eq!(
            ClassifierParams::default().train_reference,
            TrainReference::BestCorrect
        );
    }
}
