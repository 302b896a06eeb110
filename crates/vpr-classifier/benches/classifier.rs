//! Benches of the classifier's hot paths: PCA fit on 2,000 × 4,096 and prediction of one query
//! (training is benched in `vpr-train`).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use ndarray::Array2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use vpr_classifier::{Classifier, Difference, Layer, ModelConfig, Pca};

fn random(rows: usize, cols: usize, seed: u64) -> Array2<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Array2::from_shape_simple_fn((rows, cols), || StandardNormal.sample(&mut rng))
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("classifier");
    group.sample_size(10);
    let x = random(2000, 4096, 1);
    group.bench_function(BenchmarkId::new("pca_fit", "2000x4096/k128"), |b| {
        b.iter(|| Pca::fit(x.view(), 128, 0).unwrap())
    });
    let pca = Pca::fit(x.view(), 128, 0).unwrap();
    let config = ModelConfig {
        base: "base".into(),
        candidates: (0..9).map(|i| format!("t{i}")).collect(),
        none_class: false,
        hidden: vec![32],
        dropout: 0.12645,
        difference: Difference::QueryMinusRef,
    };
    let layers = vec![
        Layer {
            weight: random(32, 128, 2),
            bias: random(1, 32, 3).row(0).to_owned(),
        },
        Layer {
            weight: random(9, 32, 4),
            bias: random(1, 9, 5).row(0).to_owned(),
        },
    ];
    let classifier = Classifier::new(config, pca, layers).unwrap();
    let (q, r) = (x.row(0), x.row(1));
    group.sample_size(100);
    // The whole online step (projecting two 4096-d descriptors' difference, then the MLP), and
    // the MLP alone on an already projected 128-d difference.
    group.bench_function(BenchmarkId::new("predict", "4096->128->32->9"), |b| {
        b.iter(|| classifier.predict(q, r).unwrap())
    });
    // The default experiment's base (open_nsfw's ResNet stage 2) describes with 512 values.
    let small = Classifier::new(
        classifier.config.clone(),
        Pca::fit(random(2000, 512, 8).view(), 128, 0).unwrap(),
        classifier.layers.clone(),
    )
    .unwrap();
    let x512 = random(2, 512, 9);
    group.bench_function(BenchmarkId::new("predict", "512->128->32->9"), |b| {
        b.iter(|| small.predict(x512.row(0), x512.row(1)).unwrap())
    });
    let features = classifier.features(q, r).unwrap();
    group.bench_function(BenchmarkId::new("mlp", "128->32->9"), |b| {
        b.iter(|| classifier.choose(classifier.logits(features.view()).view()))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
