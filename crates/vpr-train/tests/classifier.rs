//! Training with libtorch: convergence, determinism for a seed, parity of the pure-Rust
//! predictor with libtorch's forward pass, and the bad inputs training must refuse.

use ndarray::{Array2, Axis};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use vpr_classifier::{ClassifierError, ClassifierParams, Difference, ModelConfig, Pca};
use vpr_train::TrainError;
use vpr_train::classifier::{bce_with_logits, torch_logits, train};

/// Learnable multi-label data: label j is on where feature j is positive.
fn data(n: usize, k: usize, outputs: usize, seed: u64) -> (Array2<f32>, Array2<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let x = Array2::from_shape_simple_fn((n, k), || StandardNormal.sample(&mut rng));
    let y = Array2::from_shape_fn((n, outputs), |(i, j)| f32::from(x[[i, j]] > 0.0));
    (x, y)
}

fn identity_pca(k: usize) -> Pca {
    Pca {
        mean: ndarray::Array1::zeros(k),
        components: Array2::eye(k),
        variances: ndarray::Array1::ones(k),
    }
}

fn config(outputs: usize) -> ModelConfig {
    ModelConfig {
        base: "base".into(),
        candidates: (0..outputs).map(|i| format!("t{i}")).collect(),
        none_class: false,
        hidden: vec![32],
        dropout: 0.126450,
        difference: Difference::QueryMinusRef,
    }
}

#[test]
fn converges_deterministically_and_matches_libtorch() {
    let (x, y) = data(1500, 128, 4, 1);
    let (vx, vy) = data(300, 128, 4, 2);
    let params = ClassifierParams::default();
    let run = || {
        train(
            config(4),
            identity_pca(128),
            &params,
            (x.view(), y.view()),
            (vx.view(), vy.view()),
        )
        .unwrap()
    };
    let (model, log) = run();
    let first = &log.epochs[0];
    let last = log.epochs.last().unwrap();
    assert!(log.epochs.len() >= 3, "{log:?}");
    assert!(
        last.val_loss < 0.6 * first.val_loss,
        "validation loss {} → {}",
        first.val_loss,
        last.val_loss
    );
    assert!(last.train_loss < first.train_loss);
    // The pure-Rust forward pass is libtorch's, to 1e-5.
    let ours = model.logits_batch(vx.view());
    let theirs = torch_logits(&model, vx.view()).unwrap();
    let diff = ours
        .iter()
        .zip(theirs.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(diff <= 1e-5, "max |Δlogit| = {diff}");
    // The reported validation loss is the exported model's (dropout off), as the authors'
    // script computes it: the mean of the loss of each batch of 8, in order (300 rows: 37
    // batches of 8 and one of 4, which weighs as much).
    let batches: Vec<f64> = (0..300)
        .step_by(params.batch_size)
        .map(|start| {
            let end = (start + params.batch_size).min(300);
            let rows = ndarray::s![start..end, ..];
            bce_with_logits(ours.slice(rows), vy.slice(rows))
        })
        .collect();
    assert_eq!(batches.len(), 38);
    let mean = batches.iter().sum::<f64>() / batches.len() as f64;
    assert!(
        (mean - last.val_loss).abs() < 1e-5,
        "{mean} vs {}",
        last.val_loss
    );
    // Same seed, same model and log, bit for bit.
    let (again, log2) = run();
    assert!(
        model == again,
        "two runs with one seed gave different weights"
    );
    assert!(
        model.to_bytes().unwrap() == again.to_bytes().unwrap(),
        "same model, different bytes"
    );
    assert_eq!(log, log2);
    // It learned the rule: most validation labels are right.
    let right = ours
        .iter()
        .zip(vy.iter())
        .filter(|(z, y)| (**z > 0.0) == (**y > 0.5))
        .count();
    assert!(
        right as f64 / vy.len() as f64 > 0.9,
        "{right} of {}",
        vy.len()
    );
}

#[test]
fn refuses_bad_training_data() {
    let (x, y) = data(40, 8, 2, 3);
    let p = ClassifierParams {
        max_epochs: 2,
        ..ClassifierParams::default()
    };
    let fit = |x: &Array2<f32>, y: &Array2<f32>| {
        train(
            config(2),
            identity_pca(8),
            &p,
            (x.view(), y.view()),
            (x.view(), y.view()),
        )
        .map(|_| ())
    };
    let zeros = Array2::<f32>::zeros(y.dim());
    assert!(matches!(
        fit(&x, &zeros),
        Err(TrainError::Classifier(ClassifierError::NoPositive))
    ));
    let short = y.slice_axis(Axis(0), (0..30).into()).to_owned();
    assert_eq!(
        fit(&x, &short).unwrap_err().to_string(),
        "40 feature rows but 30 label rows"
    );
    let mut nan = x.clone();
    nan[[5, 1]] = f32::NAN;
    assert_eq!(
        fit(&nan, &y).unwrap_err().to_string(),
        "non-finite feature at row 5, column 1"
    );
}

#[test]
fn sweep_is_seeded_and_ranked_by_validation_loss() {
    use vpr_train::classifier::sweep;
    let (x, y) = data(300, 16, 3, 5);
    let (vx, vy) = data(100, 16, 3, 6);
    let base = ClassifierParams {
        max_epochs: 8,
        ..ClassifierParams::default()
    };
    let run = || {
        sweep(
            &config(3),
            &identity_pca(16),
            &base,
            3,
            11,
            (x.view(), y.view()),
            (vx.view(), vy.view()),
        )
        .unwrap()
    };
    let trials = run();
    assert_eq!(trials.len(), 3);
    assert!(trials.windows(2).all(|w| w[0].val_loss <= w[1].val_loss));
    for t in &trials {
        assert!(
            [32, 64, 128, 256].contains(&t.params.hidden[0])
                && (1..=3).contains(&t.params.hidden.len())
        );
        assert!((1e-5..=1e-2).contains(&t.params.learning_rate) && t.params.dropout < 0.5);
        assert!(t.epochs >= 1 && t.epochs <= 8 && t.val_loss.is_finite());
    }
    assert_eq!(
        trials,
        run(),
        "the same seed tries the same settings with the same outcome"
    );
}
