//! The online path's per-query latency on real images, step by step: a database of corridor's
//! references (HOG at 128 as the base, SAD and CoHOG at 128 as candidates, a classifier with
//! seeded weights), then ours, the static pair and brute force on one query, and the steps
//! ours adds (classifier, fusion).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use ndarray::{Array1, Array2, Axis};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use vpr_classifier::{Classifier, Difference, Layer, ModelConfig, Pca};
use vpr_data::Dataset;
use vpr_descriptors::Technique;
use vpr_descriptors::cohog::CoHogParams;
use vpr_descriptors::hog::HogParams;
use vpr_descriptors::sad::SadParams;
use vpr_localize::{Database, Localizer, Provenance, References};

fn random(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> Array2<f32> {
    Array2::from_shape_simple_fn((rows, cols), || StandardNormal.sample(rng))
}

fn bench(c: &mut Criterion) {
    let shared =
        vpr_data::testing::shared_dir().expect("the bench reads ../shared/datasets/corridor");
    let ds = Dataset::open(&shared.join("datasets/corridor")).expect("shared corridor dataset");
    let refs: Vec<_> = ds
        .refs()
        .iter()
        .map(|p| vpr_data::dataset::load_image(p).unwrap())
        .collect();
    let query = vpr_data::dataset::load_image(&ds.queries()[40]).unwrap();
    let base: Box<dyn Technique> = Box::new(HogParams { size: 128 }.validate().unwrap());
    let sad: Box<dyn Technique> = Box::new(SadParams::default().validate().unwrap());
    let cohog: Box<dyn Technique> = Box::new(
        CoHogParams {
            size: 128,
            ..CoHogParams::default()
        }
        .validate()
        .unwrap(),
    );
    let names = ["hog-128", "sad", "cohog-128"];
    let techniques = [base.as_ref(), sad.as_ref(), cohog.as_ref()];
    let described: Vec<Array2<f32>> = techniques
        .iter()
        .map(|t| {
            let rows: Vec<Array1<f32>> = refs
                .iter()
                .map(|img| Array1::from(t.describe(img).unwrap()))
                .collect();
            ndarray::stack(Axis(0), &rows.iter().map(|r| r.view()).collect::<Vec<_>>()).unwrap()
        })
        .collect();

    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let pca = Pca::fit(described[0].view(), 32, 0).unwrap();
    let config = ModelConfig {
        base: names[0].into(),
        candidates: vec![names[1].into(), names[2].into()],
        none_class: false,
        hidden: vec![32],
        dropout: 0.0,
        difference: Difference::QueryMinusRef,
    };
    let layers = vec![
        Layer {
            weight: random(32, 32, &mut rng),
            bias: Array1::zeros(32),
        },
        Layer {
            weight: random(2, 32, &mut rng),
            bias: Array1::zeros(2),
        },
    ];
    let model = Classifier::new(config, pca, layers)
        .unwrap()
        .to_bytes()
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let records: Vec<References<'_>> = names
        .iter()
        .zip(&techniques)
        .zip(&described)
        .map(|((name, t), d)| References {
            name,
            fingerprint: t.fingerprint(),
            descriptors: d.view(),
        })
        .collect();
    Database::write(
        dir.path(),
        Provenance {
            experiment: "bench".into(),
            dataset: "corridor".into(),
            dataset_checksum: String::new(),
            base: names[0].into(),
            features: names[0].into(),
            candidates: vec![names[1].into(), names[2].into()],
            static_pair: names[2].into(),
        },
        &records,
        &model,
    )
    .unwrap();
    let db = Database::open(dir.path()).unwrap();
    let localizer = Localizer::new(&db, |name| {
        names.iter().position(|n| *n == name).map(|i| techniques[i])
    })
    .unwrap();

    let mut group = c.benchmark_group("localize");
    group.sample_size(30);
    let id = |strategy: &str| {
        BenchmarkId::new(
            strategy,
            format!("hog-128+sad,cohog-128/refs={}", refs.len()),
        )
    };
    group.bench_function(id("ours"), |b| {
        b.iter(|| localizer.localize(&query, 5).unwrap())
    });
    group.bench_function(id("static-pair-cohog"), |b| {
        b.iter(|| localizer.static_pair(&query, 1, 5).unwrap())
    });
    group.bench_function(id("brute-force"), |b| {
        b.iter(|| localizer.brute_force(&query, 5).unwrap())
    });
    // The steps ours adds to running the base: the classifier on the base's top-1, and fusing
    // two rows.
    let q = Array1::from(base.describe(&query).unwrap());
    let classifier = &db.classifier;
    group.bench_function(id("step-classify"), |b| {
        b.iter(|| {
            let f = classifier.features(q.view(), described[0].row(3)).unwrap();
            classifier.choose(classifier.logits(f.view()).view())
        })
    });
    let similarities = random(2, refs.len(), &mut rng);
    let rows = [
        similarities.row(0).to_owned(),
        similarities.row(1).to_owned(),
    ];
    let mut out = Array1::<f32>::zeros(rows[0].len());
    group.bench_function(id("step-fuse"), |b| {
        b.iter(|| {
            vpr_fusion::fuse_row_into(&[rows[0].view(), rows[1].view()], out.view_mut()).unwrap();
            vpr_fusion::top_k(out.view(), 5)
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
