//! Training settings and the ranges they must lie in, checked before libtorch sees them.
//!
//! libtorch panics or aborts on settings a manifest can easily hold (a hidden layer of width 0,
//! a learning rate of 1e308) and allocates whatever a width asks for (4e9 wide is 16 GB before
//! the first step), so every setting gets a range here. The ranges are wide — far beyond the
//! paper's sweep — and exist to turn nonsense into a clear error, not to tune anything.

use std::ops::RangeInclusive;

use serde::{Deserialize, Serialize};

use crate::{ClassifierError, Result};

/// Widths a hidden layer may have.
pub const WIDTHS: RangeInclusive<usize> = 1..=4096;
/// The most hidden layers a network may have.
pub const MAX_HIDDEN_LAYERS: usize = 8;
/// Learning rates Adam may be given.
pub const LEARNING_RATES: RangeInclusive<f64> = 1e-8..=1.0;
/// Mini-batch sizes.
pub const BATCH_SIZES: RangeInclusive<usize> = 1..=65_536;
/// Bounds on the number of epochs.
pub const EPOCHS: RangeInclusive<usize> = 1..=100_000;

/// Training settings, as the experiment manifest gives them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainParams {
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
    /// Seed of libtorch's generator (initial weights, shuffling, dropout).
    pub seed: u64,
}

impl Default for TrainParams {
    /// The paper's final model.
    fn default() -> Self {
        TrainParams {
            hidden: vec![32],
            dropout: 0.126450,
            learning_rate: 4.550325e-4,
            batch_size: 8,
            max_epochs: 100,
            seed: 0,
        }
    }
}

impl TrainParams {
    /// Checks every setting against its range; the error names the first one outside it.
    pub fn validate(&self) -> Result<()> {
        let outside = |param: &'static str, value: String, range: String| ClassifierError::Config {
            param,
            reason: format!("{value} lies outside {range}"),
        };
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

    fn reason(params: TrainParams) -> String {
        params.validate().unwrap_err().to_string()
    }

    #[test]
    fn the_paper_and_its_sweep_lie_inside_the_ranges() {
        TrainParams::default().validate().unwrap();
        let widest = TrainParams {
            hidden: vec![256; 3],
            dropout: 0.5,
            learning_rate: 1e-2,
            batch_size: 64,
            ..TrainParams::default()
        };
        widest.validate().unwrap();
        let linear = TrainParams {
            hidden: vec![],
            ..TrainParams::default()
        };
        linear.validate().unwrap();
    }

    #[test]
    fn settings_libtorch_cannot_take_are_refused_by_name() {
        let p = TrainParams::default;
        let cases = [
            (
                TrainParams {
                    hidden: vec![0],
                    ..p()
                },
                "invalid classifier setting `hidden`: width 0 lies outside [1, 4096]",
            ),
            (
                TrainParams {
                    hidden: vec![4_000_000_000],
                    ..p()
                },
                "invalid classifier setting `hidden`: width 4000000000 lies outside [1, 4096]",
            ),
            (
                TrainParams {
                    hidden: vec![8; 9],
                    ..p()
                },
                "invalid classifier setting `hidden`: 9 layers, more than 8",
            ),
            (
                TrainParams {
                    learning_rate: 1e308,
                    ..p()
                },
                "invalid classifier setting `learning_rate`: 1e308 lies outside [1e-8, 1]",
            ),
            (
                TrainParams {
                    learning_rate: f64::NAN,
                    ..p()
                },
                "invalid classifier setting `learning_rate`: NaN lies outside [1e-8, 1]",
            ),
            (
                TrainParams {
                    learning_rate: 0.0,
                    ..p()
                },
                "invalid classifier setting `learning_rate`: 0e0 lies outside [1e-8, 1]",
            ),
            (
                TrainParams {
                    dropout: 1.0,
                    ..p()
                },
                "invalid classifier setting `dropout`: 1 lies outside [0, 1)",
            ),
            (
                TrainParams {
                    batch_size: 0,
                    ..p()
                },
                "invalid classifier setting `batch_size`: 0 lies outside [1, 65536]",
            ),
            (
                TrainParams {
                    max_epochs: 1 << 40,
                    ..p()
                },
                "invalid classifier setting `max_epochs`: 1099511627776 lies outside [1, 100000]",
            ),
        ];
        for (params, expected) in cases {
            assert_eq!(reason(params), expected);
        }
    }
}
