//! HOG benchmarks: describing one 512×512 BGR image on the calling thread (compare with
//! `tests/fixtures/hog/bench_opencv.py`, OpenCV's `HOGDescriptor.compute` on one thread), and
//! the cosine similarity matrix of a corridor-sized set of descriptors.

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use image::{DynamicImage, RgbImage};
use ndarray::Array2;
use vpr_descriptors::Technique;
use vpr_descriptors::hog::HogParams;

/// A deterministic xorshift generator, so inputs are the same every run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

/// A seeded 512×512 test image: smooth gradients plus noise, so all bins get votes.
fn image(size: u32, seed: u64) -> DynamicImage {
    let mut rng = Rng(seed);
    DynamicImage::ImageRgb8(RgbImage::from_fn(size, size, |x, y| {
        let n = rng.next();
        let base = ((x * 3 + y * 5) / 4 + ((x * y) >> 6)) as u64;
        image::Rgb([0, 8, 16].map(|s| ((base + ((n >> s) & 31)) % 256) as u8))
    }))
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("hog");
    let size = 512u32;
    let hog = HogParams { size }.validate().unwrap();
    let img = image(size, 7);
    let mut out = ndarray::Array1::zeros(hog.dim());
    g.bench_with_input(BenchmarkId::new("describe", size), &img, |b, img| {
        b.iter(|| hog.describe_into(black_box(img), out.view_mut()).unwrap())
    });
    let hog = HogParams::default().validate().unwrap();
    let (n, dim) = (111, hog.dim());
    let mut rng = Rng(11);
    let mut random = || {
        Array2::from_shape_simple_fn((n, dim), || (rng.next() >> 40) as f32 / (1u64 << 24) as f32)
    };
    let (q, r) = (random(), random());
    g.bench_function(BenchmarkId::new("similarity", format!("{n}x{n}")), |b| {
        b.iter(|| {
            hog.similarity(black_box(q.view()), black_box(r.view()))
                .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
