//! DenseVLAD benchmarks on seeded inputs: describing one 640×480 image (dense SIFT at four
//! scales, VLAD with 128 words, with and without a 4096-row PCA-whitening), sixteen at once as
//! the pipeline does (the PCA one matrix product), assigning 65 536 of its RootSIFT descriptors
//! to the nearest word (AMX screen, f32 GEMM screen, plain GEMM argmin), and learning the
//! 128-word vocabulary from 100 000 RootSIFT descriptors. Run on one thread with
//! `RAYON_NUM_THREADS=1 cargo bench -p vpr-descriptors --bench densevlad`.

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use image::{DynamicImage, RgbImage};
use ndarray::{Array1, Array2, Axis};
use vpr_descriptors::Technique;
use vpr_descriptors::densevlad::{DenseVlad, DenseVladParams};
use vpr_descriptors::kmeans;
use vpr_descriptors::nearest::{Kernel, NearestCentre, Scratch};
use vpr_descriptors::vlad::PcaWhitening;

/// A deterministic xorshift generator, so inputs are the same every run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    }
}

/// A seeded test image: blocks, gradients and noise, so every orientation gets votes.
fn image(w: u32, h: u32, seed: u64) -> DynamicImage {
    let mut rng = Rng(seed);
    DynamicImage::ImageRgb8(RgbImage::from_fn(w, h, |x, y| {
        let n = rng.next();
        let base = ((x / 23 + y / 17) % 5) as u64 * 40 + ((x * 3 + y * 5) / 8) as u64;
        image::Rgb([0, 8, 16].map(|s| ((base + ((n >> s) & 15)) % 256) as u8))
    }))
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("densevlad");
    g.sample_size(10);
    let (w, h) = (640u32, 480u32);
    let img = image(w, h, 7);
    let spec = DenseVladParams {
        longer_side: 640,
        ..DenseVladParams::default()
    }
    .validate()
    .unwrap();
    let local = spec.local_descriptors(&img).unwrap();
    let n = 100_000.min(local.nrows());
    let picks: Vec<usize> = (0..n).map(|i| i * local.nrows() / n).collect();
    let train = local.select(Axis(0), &picks);
    let words = spec.params().words;
    g.bench_with_input(
        BenchmarkId::new("vocabulary", format!("n={n}/d=128/k={words}/iters=50")),
        &train,
        |b, train| b.iter(|| black_box(spec.train_vocabulary(train.view()).unwrap())),
    );
    let voc = spec.train_vocabulary(train.view()).unwrap();
    // Word assignment alone: the exact nearest word screened by AMX or by the f32 GEMM, and
    // the plain GEMM argmin k-means uses (which is not exact at near ties).
    let rows = local.slice(ndarray::s![..65_536, ..]);
    for kernel in [Kernel::Amx, Kernel::Portable] {
        let nc = NearestCentre::with_kernel(voc.centres(), kernel);
        let name = format!("{:?}", nc.kernel()).to_lowercase();
        let mut labels = Vec::with_capacity(rows.nrows());
        let mut scratch = Scratch::default();
        g.bench_function(
            BenchmarkId::new("assign", format!("n=65536/d=128/k={words}/screen={name}")),
            |b| {
                b.iter(|| {
                    labels.clear();
                    for block in rows.axis_chunks_iter(Axis(0), 256) {
                        nc.assign_with(block, &mut labels, &mut scratch);
                    }
                    black_box(labels.len())
                })
            },
        );
    }
    g.bench_function(
        BenchmarkId::new("assign", format!("n=65536/d=128/k={words}/gemm-argmin")),
        |b| b.iter(|| black_box(kmeans::assign(rows, voc.centres()).len())),
    );
    let plain = DenseVladParams {
        longer_side: 640,
        pca_dims: 0,
        ..DenseVladParams::default()
    }
    .validate()
    .unwrap();
    let t = DenseVlad::new(plain, voc.clone(), None).unwrap();
    let mut out = Array1::zeros(t.dim());
    g.bench_function(
        BenchmarkId::new(
            "describe",
            format!("{w}x{h}/sizes=4,6,8,10/step=2/k={words}/pca=none"),
        ),
        |b| b.iter(|| t.describe_into(black_box(&img), out.view_mut()).unwrap()),
    );
    // A seeded 4096-row projection stands in for a learned one (same cost).
    let mut rng = Rng(11);
    let d = voc.vlad_dim();
    let proj = Array2::from_shape_fn((4096, d), |_| rng.unit());
    let pca = PcaWhitening::new(Array1::zeros(d), proj).unwrap();
    let t = DenseVlad::new(spec, voc, Some(pca)).unwrap();
    let mut out = Array1::zeros(t.dim());
    g.bench_function(
        BenchmarkId::new(
            "describe",
            format!("{w}x{h}/sizes=4,6,8,10/step=2/k={words}/pca=4096"),
        ),
        |b| b.iter(|| t.describe_into(black_box(&img), out.view_mut()).unwrap()),
    );
    // How the pipeline describes: images in blocks, the PCA one matrix product per block.
    let batch = 16;
    let load = |_: usize| Ok::<_, vpr_descriptors::DescriptorError>(img.clone());
    g.throughput(criterion::Throughput::Elements(batch as u64));
    g.bench_function(
        BenchmarkId::new(
            "describe_all",
            format!("{batch}x{w}x{h}/sizes=4,6,8,10/step=2/k={words}/pca=4096"),
        ),
        |b| b.iter(|| black_box(vpr_descriptors::describe_all(&t, batch, load, &|| {}).unwrap())),
    );
    println!("local descriptors of one {w}x{h} image: {}", local.nrows());
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
