//! Training the complementarity classifier with libtorch (`tch`), kept apart from every other
//! crate so that only the `vpr-train` program links libtorch: its static initialisers cost each
//! process that links it about 0.34 s and 100 MiB at start, which `vpr localize` or `vpr recall`
//! should not pay. `vpr train` runs `vpr-train`.
//!
//! [`classifier`] trains the MLP on difference features as the paper's final model was trained
//! (BCE-with-logits, Adam, the authors' stop rule) and exports it as the pure-Rust
//! [`vpr_classifier::Classifier`]; [`train_experiment`] assembles an experiment's training and
//! validation rows and stores the model where the rest of the pipeline looks for it.
//!
//! # Example
//!
//! A label that is on where the first feature is positive is learned from 200 rows:
//!
//! ```
//! use ndarray::Array2;
//! use vpr_classifier::{Difference, ModelConfig, Pca, ClassifierParams};
//! use vpr_train::classifier::train;
//!
//! let x = Array2::from_shape_fn((200, 4), |(i, j)| ((i * 7 + j * 3) % 11) as f32 - 5.0);
//! let y = Array2::from_shape_fn((200, 1), |(i, _)| f32::from(x[[i, 0]] > 0.0));
//! let pca = Pca {
//!     mean: ndarray::Array1::zeros(4),
//!     components: Array2::eye(4),
//!     variances: ndarray::Array1::ones(4),
//! };
//! let config = ModelConfig {
//!     base: "base".into(),
//!     candidates: vec!["other".into()],
//!     none_class: false,
//!     hidden: vec![8],
//!     dropout: 0.0,
//!     difference: Difference::QueryMinusRef,
//! };
//! let params = ClassifierParams { hidden: vec![8], dropout: 0.0, learning_rate: 1e-2, ..ClassifierParams::default() };
//! let (model, log) = train(config, pca, &params, (x.view(), y.view()), (x.view(), y.view()))?;
//! let first = log.epochs.first().map(|e| e.val_loss).unwrap_or(f64::NAN);
//! let last = log.epochs.last().map(|e| e.val_loss).unwrap_or(f64::NAN);
//! assert!(last < first, "validation loss {first} -> {last}");
//! assert_eq!(model.layers.len(), 2);
//! # Ok::<(), vpr_train::TrainError>(())
//! ```

pub mod classifier;
mod error;
mod experiment;

pub use error::{Result, TrainError};
pub use experiment::{SeedModel, Trained, train_experiment};
