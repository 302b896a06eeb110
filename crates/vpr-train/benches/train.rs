//! Bench of training the paper's configuration on 1,500 × 128 random features to its stop rule.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use ndarray::Array2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use vpr_classifier::{ClassifierParams, Difference, ModelConfig, Pca};
use vpr_train::classifier::train;

fn random(rows: usize, cols: usize, seed: u64) -> Array2<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Array2::from_shape_simple_fn((rows, cols), || StandardNormal.sample(&mut rng))
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("classifier");
    let k = 128;
    let x = random(1500, k, 6);
    let y = Array2::from_shape_fn((1500, 9), |(i, j)| f32::from(x[[i, j]] > 0.0));
    let vx = random(300, k, 7);
    let vy = Array2::from_shape_fn((300, 9), |(i, j)| f32::from(vx[[i, j]] > 0.0));
    let pca = Pca {
        mean: ndarray::Array1::zeros(k),
        components: Array2::eye(k),
        variances: ndarray::Array1::ones(k),
    };
    let config = ModelConfig {
        base: "base".into(),
        candidates: (0..9).map(|i| format!("t{i}")).collect(),
        none_class: false,
        hidden: vec![32],
        dropout: 0.12645,
        difference: Difference::QueryMinusRef,
    };
    group.sample_size(10);
    group.bench_function(BenchmarkId::new("train", "1500x128/paper-config"), |b| {
        b.iter(|| {
            train(
                config.clone(),
                pca.clone(),
                &ClassifierParams::default(),
                (x.view(), y.view()),
                (vx.view(), vy.view()),
            )
            .unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
