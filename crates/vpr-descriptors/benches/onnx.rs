//! Images per second of the `resnet-s2` ONNX technique (open_nsfw stage 2, average-pooled) at
//! batch 1, 8 and 32 on real corridor images, pre-processing included. Compare with
//! `tests/fixtures/onnx/bench_python.py` (onnxruntime in Python, same model, input size and
//! threads).
//!
//! `cargo bench -p vpr-descriptors --features onnx --bench onnx`; threads from
//! `VPR_BENCH_THREADS` (default: all cores), `VPR_BENCH_SPINNING=0` for intra-op threads that do
//! not spin. Needs the shared fixtures and the model.

#[path = "../tests/common/runtime.rs"]
mod runtime;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use image::DynamicImage;
use vpr_data::Dataset;
use vpr_descriptors::onnx::OnnxParams;
use vpr_project::manifest::TechniqueEntry;

#[derive(serde::Deserialize)]
struct TechniquesFile {
    technique: Vec<TechniqueEntry>,
}

fn params(name: &str) -> OnnxParams {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data-manifests/techniques-onnx.toml");
    let text = std::fs::read_to_string(&path).expect("techniques-onnx.toml");
    let file: TechniquesFile = toml::from_str(&text).expect("techniques-onnx.toml parses");
    let entry = file
        .technique
        .into_iter()
        .find(|e| e.name == name)
        .expect("technique in the manifest");
    toml::Value::Table(entry.params)
        .try_into()
        .expect("valid parameters")
}

fn bench(c: &mut Criterion) {
    runtime::name_runtime();
    let Some(shared) = vpr_data::testing::shared_dir() else {
        return;
    };
    let ds = Dataset::open(&shared.join("datasets/corridor")).expect("corridor");
    let images: Vec<DynamicImage> = (0..32)
        .map(|i| ds.load_query(i % ds.n_queries()).expect("image"))
        .collect();
    let threads = std::env::var("VPR_BENCH_THREADS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let mut group = c.benchmark_group("onnx");
    group.sample_size(10);
    // VPR_BENCH_SPINNING=0 turns ONNX Runtime's spinning intra-op threads off.
    let spinning = std::env::var("VPR_BENCH_SPINNING").ok().map(|v| v != "0");
    for batch in [1usize, 8, 32] {
        let technique = OnnxParams {
            batch_size: batch,
            intra_threads: threads,
            intra_spinning: spinning,
            ..params("resnet-s2")
        }
        .validate()
        .expect("resnet-s2 loads");
        group.throughput(Throughput::Elements(batch as u64));
        group.bench_with_input(
            BenchmarkId::new("resnet-s2/batch", batch),
            &images[..batch],
            |b, imgs| b.iter(|| technique.describe_batch(imgs).expect("describe")),
        );
    }
    group.finish();
    // The Rust-side share of the work: decoding excluded, resizing, cropping and normalising
    // one image into its input sample, on one thread.
    let technique = params("resnet-s2").validate().expect("resnet-s2 loads");
    let mut sample = vec![0f32; 3 * 224 * 224];
    c.bench_function("onnx/resnet-s2/preprocess-one", |b| {
        b.iter(|| {
            technique
                .preprocess_into(&images[0], &mut sample)
                .expect("preprocess")
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
