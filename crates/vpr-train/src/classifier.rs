//! Training the MLP with libtorch (`tch`), exactly as the paper's final model was trained:
//! BCE-with-logits, Adam, shuffled mini-batches, validation loss every epoch, and the authors'
//! stop rule — ReduceLROnPlateau (factor 0.1, patience 1) and stop at the first drop.

use ndarray::{Array1, Array2, ArrayView2};
use serde::Serialize;
use tch::nn::{self, ModuleT, OptimizerConfig};
use tch::{Device, Kind, Reduction, Tensor};

pub use vpr_classifier::ClassifierParams;
use vpr_classifier::{Classifier, ClassifierError, Layer, ModelConfig, Pca};

use crate::{Result, TrainError};

/// Held while a training runs; see [`train`].
static TRAINING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// One epoch of the training log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Epoch {
    /// 1-based epoch number.
    pub epoch: usize,
    /// Mean training loss over the epoch's batches.
    pub train_loss: f64,
    /// Validation loss after the epoch.
    pub val_loss: f64,
    /// Learning rate used during the epoch.
    pub learning_rate: f64,
}

/// The training log: loss per epoch and why training stopped.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainingLog {
    /// Every epoch run.
    pub epochs: Vec<Epoch>,
    /// `"lr-drop"` (the authors' rule) or `"max-epochs"`.
    pub stopped_by: &'static str,
}

/// PyTorch's `ReduceLROnPlateau(mode="min", factor, patience, threshold=1e-4, rel)`.
struct Plateau {
    best: f64,
    bad_epochs: usize,
    patience: usize,
}

impl Plateau {
    /// Whether the learning rate drops after an epoch with validation loss `loss`.
    fn step(&mut self, loss: f64) -> bool {
        if loss < self.best * (1.0 - 1e-4) {
            self.best = loss;
            self.bad_epochs = 0;
        } else {
            self.bad_epochs += 1;
        }
        if self.bad_epochs > self.patience {
            self.bad_epochs = 0;
            return true;
        }
        false
    }
}

fn tensor(x: ArrayView2<'_, f32>) -> Tensor {
    let x = x.as_standard_layout();
    Tensor::from_slice(x.as_slice().unwrap_or(&[])).reshape([x.nrows() as i64, x.ncols() as i64])
}

fn check(
    features: ArrayView2<'_, f32>,
    labels: ArrayView2<'_, f32>,
) -> Result<(), ClassifierError> {
    if features.nrows() != labels.nrows() {
        return Err(ClassifierError::Counts {
            features: features.nrows(),
            labels: labels.nrows(),
        });
    }
    if let Some(((row, col), _)) = features.indexed_iter().find(|(_, v)| !v.is_finite()) {
        return Err(ClassifierError::NonFinite { row, col });
    }
    Ok(())
}

/// A fully connected layer initialised as PyTorch's `nn.Linear` is: weights and biases uniform
/// in ±1/√fan_in (`kaiming_uniform_(a=√5)` comes to that bound). tch's default draws the
/// weights from a Kaiming uniform for ReLU, √6 times wider, which the paper's model never saw.
fn linear(path: nn::Path<'_>, fan_in: i64, fan_out: i64) -> nn::Linear {
    let bound = 1.0 / (fan_in as f64).sqrt();
    let init = nn::Init::Uniform {
        lo: -bound,
        up: bound,
    };
    nn::linear(
        path,
        fan_in,
        fan_out,
        nn::LinearConfig {
            ws_init: init,
            bs_init: Some(init),
            bias: true,
        },
    )
}

/// The mean over batches of `batch` rows, in order, of each batch's mean BCE-with-logits loss:
/// the validation loss as the authors' training script computes it (a last, shorter batch
/// weighs as much as a full one).
fn batched_loss(forward: impl Fn(&Tensor) -> Tensor, x: &Tensor, y: &Tensor, batch: usize) -> f64 {
    let n = x.size()[0];
    let mut total = 0.0;
    let mut batches = 0u32;
    for start in (0..n).step_by(batch.max(1)) {
        let len = (batch as i64).min(n - start);
        total += forward(&x.narrow(0, start, len))
            .binary_cross_entropy_with_logits::<Tensor>(
                &y.narrow(0, start, len),
                None,
                None,
                Reduction::Mean,
            )
            .double_value(&[]);
        batches += 1;
    }
    total / f64::from(batches.max(1))
}

fn torch_err(e: tch::TchError) -> TrainError {
    TrainError::Torch {
        reason: e.to_string(),
    }
}

/// Trains the MLP on PCA features (`train_x`, n × k) and multi-hot labels (`train_y`, n ×
/// outputs, 0/1), validating on `val_x`/`val_y`; returns the exported classifier and the log.
///
/// Deterministic for `params.seed`: libtorch's generator is seeded and runs on one thread.
pub fn train(
    config: ModelConfig,
    pca: Pca,
    params: &ClassifierParams,
    (train_x, train_y): (ArrayView2<'_, f32>, ArrayView2<'_, f32>),
    (val_x, val_y): (ArrayView2<'_, f32>, ArrayView2<'_, f32>),
) -> Result<(Classifier, TrainingLog)> {
    params.validate()?;
    check(train_x, train_y)?;
    check(val_x, val_y)?;
    if train_y.iter().all(|&v| v <= 0.0) {
        return Err(ClassifierError::NoPositive.into());
    }
    if params.batch_size == 0
        || params.max_epochs == 0
        || train_x.nrows() == 0
        || val_x.nrows() == 0
    {
        return Err(ClassifierError::TooSmall {
            what: "the classifier",
            reason: format!(
                "{} training and {} validation rows, batch {}",
                train_x.nrows(),
                val_x.nrows(),
                params.batch_size
            ),
        }
        .into());
    }
    let outputs = config.candidates.len() + usize::from(config.none_class);
    if train_y.ncols() != outputs || val_y.ncols() != outputs || train_x.ncols() != pca.output_dim()
    {
        return Err(ClassifierError::Config {
            param: "labels",
            reason: format!(
                "{} label columns for {outputs} outputs, {} features for {} PCA dims",
                train_y.ncols(),
                train_x.ncols(),
                pca.output_dim()
            ),
        }
        .into());
    }
    // libtorch's generator is process-wide: concurrent trainings would draw from it in turn
    // and neither would be reproducible, so one training runs at a time.
    let _guard = TRAINING
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    tch::manual_seed(params.seed as i64);
    tch::set_num_threads(1);
    let vs = nn::VarStore::new(Device::Cpu);
    let root = vs.root();
    let mut net = nn::seq_t();
    let mut width = train_x.ncols() as i64;
    for (i, &h) in params.hidden.iter().enumerate() {
        net = net.add(linear(&root / format!("l{i}"), width, h as i64));
        let p = params.dropout;
        net = net
            .add_fn(|x| x.relu())
            .add_fn_t(move |x, train| x.dropout(p, train));
        width = h as i64;
    }
    let last = params.hidden.len();
    net = net.add(linear(&root / format!("l{last}"), width, outputs as i64));
    let mut opt = nn::Adam::default()
        .build(&vs, params.learning_rate)
        .map_err(torch_err)?;

    let (x, y) = (tensor(train_x), tensor(train_y));
    let (vx, vy) = (tensor(val_x), tensor(val_y));
    let n = train_x.nrows() as i64;
    let mut plateau = Plateau {
        best: f64::INFINITY,
        bad_epochs: 0,
        patience: 1,
    };
    let mut log = TrainingLog {
        epochs: Vec::new(),
        stopped_by: "max-epochs",
    };
    for epoch in 1..=params.max_epochs {
        let order = Tensor::randperm(n, (Kind::Int64, Device::Cpu));
        // Shuffled once per epoch, so that each batch is a view (`narrow`) rather than two
        // gathers; the batches are the same as gathering each one by its slice of `order`.
        let (xs, ys) = (x.index_select(0, &order), y.index_select(0, &order));
        let mut total = Tensor::zeros([], (Kind::Double, Device::Cpu));
        let mut batches = 0;
        for start in (0..n).step_by(params.batch_size) {
            let len = (params.batch_size as i64).min(n - start);
            let logits = net.forward_t(&xs.narrow(0, start, len), true);
            let loss = logits.binary_cross_entropy_with_logits::<Tensor>(
                &ys.narrow(0, start, len),
                None,
                None,
                Reduction::Mean,
            );
            opt.backward_step(&loss);
            // Summed as a tensor: reading each batch's loss back costs more than the sum.
            total += loss.detach().to_kind(Kind::Double);
            batches += 1;
        }
        let total = total.double_value(&[]);
        let val_loss =
            tch::no_grad(|| batched_loss(|x| net.forward_t(x, false), &vx, &vy, params.batch_size));
        log.epochs.push(Epoch {
            epoch,
            train_loss: total / f64::from(batches),
            val_loss,
            learning_rate: params.learning_rate,
        });
        if plateau.step(val_loss) {
            log.stopped_by = "lr-drop";
            break;
        }
    }
    let variables = vs.variables();
    let layers = (0..=last)
        .map(|i| {
            let get = |what: &str| {
                variables
                    .get(&format!("l{i}.{what}"))
                    .ok_or_else(|| TrainError::Torch {
                        reason: format!("layer l{i} has no {what}"),
                    })
            };
            let w = get("weight")?;
            let b = get("bias")?;
            let (rows, cols) = (w.size()[0] as usize, w.size()[1] as usize);
            let w: Vec<f32> = Vec::try_from(w.contiguous().view([-1])).map_err(torch_err)?;
            let b: Vec<f32> = Vec::try_from(b.contiguous()).map_err(torch_err)?;
            let weight =
                Array2::from_shape_vec((rows, cols), w).map_err(|e| TrainError::Torch {
                    reason: e.to_string(),
                })?;
            Ok(Layer {
                weight,
                bias: Array1::from(b),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let classifier = Classifier::new(
        ModelConfig {
            hidden: params.hidden.clone(),
            dropout: params.dropout,
            ..config
        },
        pca,
        layers,
    )?;
    Ok((classifier, log))
}

/// libtorch's own forward pass of an exported classifier's layers (eval mode), for checking the
/// pure-Rust predictor against it.
pub fn torch_logits(classifier: &Classifier, features: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
    let mut x = tensor(features);
    for (i, l) in classifier.layers.iter().enumerate() {
        let w = tensor(l.weight.view());
        let b = Tensor::from_slice(l.bias.as_slice().unwrap_or(&[]));
        x = x.linear(&w, Some(&b));
        if i + 1 < classifier.layers.len() {
            x = x.relu();
        }
    }
    let (rows, cols) = (x.size()[0] as usize, x.size()[1] as usize);
    let v: Vec<f32> = Vec::try_from(x.contiguous().view([-1])).map_err(torch_err)?;
    Array2::from_shape_vec((rows, cols), v).map_err(|e| TrainError::Torch {
        reason: e.to_string(),
    })
}

/// Mean BCE-with-logits of `logits` against `labels` (for reporting; matches libtorch's).
pub fn bce_with_logits(logits: ArrayView2<'_, f32>, labels: ArrayView2<'_, f32>) -> f64 {
    let n = logits.len().max(1) as f64;
    logits
        .iter()
        .zip(labels.iter())
        .map(|(&z, &y)| {
            let (z, y) = (f64::from(z), f64::from(y));
            z.max(0.0) - z * y + (-z.abs()).exp().ln_1p()
        })
        .sum::<f64>()
        / n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layers_start_as_pytorch_initialises_them() {
        let _guard = TRAINING
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        tch::manual_seed(3);
        let vs = nn::VarStore::new(Device::Cpu);
        let layer = linear(vs.root() / "l", 100, 64);
        let bound = 0.1f64;
        for t in [&layer.ws, layer.bs.as_ref().unwrap()] {
            let max = t.abs().max().double_value(&[]);
            // Uniform over the whole of ±0.1: the largest of 6,400 draws is close to it.
            assert!(max <= bound && max > 0.99 * bound, "{max}");
        }
        let mean = layer.ws.mean(Kind::Double).double_value(&[]);
        assert!(mean.abs() < 0.005, "{mean}");
    }

    #[test]
    fn validation_loss_is_the_mean_of_batch_means() {
        // The network is the identity on logits: rows (0), (2), (-1) with targets 1, 0, 1.
        let x = Tensor::from_slice(&[0.0f32, 2.0, -1.0]).reshape([3, 1]);
        let y = Tensor::from_slice(&[1.0f32, 0.0, 1.0]).reshape([3, 1]);
        let bce = |logit: f64, target: f64| {
            logit.max(0.0) - logit * target + (1.0 + (-logit.abs()).exp()).ln()
        };
        let (l0, l1, l2) = (bce(0.0, 1.0), bce(2.0, 0.0), bce(-1.0, 1.0));
        let by_two = batched_loss(|t| t.shallow_clone(), &x, &y, 2);
        assert!(
            (by_two - ((l0 + l1) / 2.0 + l2) / 2.0).abs() < 1e-6,
            "{by_two}"
        );
        let whole = batched_loss(|t| t.shallow_clone(), &x, &y, 8);
        assert!((whole - (l0 + l1 + l2) / 3.0).abs() < 1e-6, "{whole}");
    }

    #[test]
    fn plateau_drops_after_two_bad_epochs() {
        let mut p = Plateau {
            best: f64::INFINITY,
            bad_epochs: 0,
            patience: 1,
        };
        assert!(!p.step(1.0));
        assert!(!p.step(0.9));
        assert!(!p.step(0.95));
        assert!(p.step(0.9));
    }
}

/// One trial of a hyper-parameter sweep.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Trial {
    /// The settings tried.
    pub params: ClassifierParams,
    /// The best validation loss over its epochs.
    pub val_loss: f64,
    /// Epochs it ran.
    pub epochs: usize,
}

/// The paper's sweep: seeded random search over batch size, learning rate, hidden width
/// {32, 64, 128, 256}, 1–3 hidden layers and dropout, each trial trained with the same stop
/// rule; trials are ranked by validation loss, best first.
pub fn sweep(
    config: &ModelConfig,
    pca: &Pca,
    base: &ClassifierParams,
    trials: usize,
    seed: u64,
    train_xy: (ArrayView2<'_, f32>, ArrayView2<'_, f32>),
    val_xy: (ArrayView2<'_, f32>, ArrayView2<'_, f32>),
) -> Result<Vec<Trial>> {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Uniform};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let pick = |rng: &mut rand_chacha::ChaCha8Rng, n: usize| -> usize {
        Uniform::new(0, n).map_or(0, |u| u.sample(rng))
    };
    let unit = |rng: &mut rand_chacha::ChaCha8Rng| -> f64 {
        Uniform::new(0.0f64, 1.0).map_or(0.0, |u| u.sample(rng))
    };
    let mut out = Vec::new();
    for _ in 0..trials {
        let width = [32, 64, 128, 256][pick(&mut rng, 4)];
        let layers = 1 + pick(&mut rng, 3);
        let params = ClassifierParams {
            hidden: vec![width; layers],
            dropout: 0.5 * unit(&mut rng),
            // Log-uniform over [1e-5, 1e-2].
            learning_rate: 10f64.powf(-5.0 + 3.0 * unit(&mut rng)),
            batch_size: [8, 16, 32, 64][pick(&mut rng, 4)],
            ..base.clone()
        };
        let (_, log) = train(config.clone(), pca.clone(), &params, train_xy, val_xy)?;
        let val_loss = log
            .epochs
            .iter()
            .map(|e| e.val_loss)
            .fold(f64::INFINITY, f64::min);
        out.push(Trial {
            params,
            val_loss,
            epochs: log.epochs.len(),
        });
    }
    out.sort_by(|a, b| a.val_loss.total_cmp(&b.val_loss));
    Ok(out)
}
