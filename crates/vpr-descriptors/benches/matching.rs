//! The matching kernels on their own and whole similarity matrices: the f32 GEMM of cosine
//! techniques (beside numpy/OpenBLAS in the same run, `tests/fixtures/gemm/bench_numpy.py`),
//! and every native technique's corridor matrix (111 × 111, describing included).

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use ndarray::Array2;
use vpr_descriptors::Technique;
use vpr_descriptors::cohog::CoHogParams;
use vpr_descriptors::hog::HogParams;
use vpr_descriptors::matching::dot_products;
use vpr_descriptors::sad::SadParams;

/// A seeded pseudo-random matrix (an LCG), so every run benches the same input.
fn matrix(rows: usize, cols: usize, seed: u32) -> Array2<f32> {
    let mut state = seed;
    Array2::from_shape_simple_fn((rows, cols), || {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (state >> 8) as f32 / (1u32 << 24) as f32 - 0.5
    })
}

fn gemm(c: &mut Criterion) {
    let mut g = c.benchmark_group("gemm");
    g.sample_size(20);
    let threads = rayon::current_num_threads();
    // Square products at the sizes numpy's side runs, as `a · bᵀ` (queries × refs).
    for n in [512usize, 1024, 2048] {
        let (a, b) = (matrix(n, n, 1), matrix(n, n, 2));
        g.throughput(Throughput::Elements((2 * n * n * n) as u64));
        g.bench_function(
            BenchmarkId::new("f32", format!("{n}x{n}x{n}/threads{threads}")),
            |bench| bench.iter(|| dot_products(a.view(), b.view())),
        );
    }
    g.finish();
}

fn corridor(c: &mut Criterion) {
    let Some(shared) = vpr_data_dir() else {
        return;
    };
    let dir = shared.join("datasets/corridor");
    let load = |side: &str| -> Vec<image::DynamicImage> {
        let mut paths: Vec<_> = std::fs::read_dir(dir.join(side))
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        paths.sort();
        paths
            .iter()
            .map(|p| vpr_data::dataset::load_image(p).unwrap())
            .collect()
    };
    let (queries, refs) = (load("query"), load("ref"));
    let techniques: Vec<(&str, Box<dyn Technique>)> = vec![
        ("sad", Box::new(SadParams::default().validate().unwrap())),
        ("hog", Box::new(HogParams::default().validate().unwrap())),
        (
            "cohog",
            Box::new(CoHogParams::default().validate().unwrap()),
        ),
    ];
    let mut g = c.benchmark_group("corridor");
    g.sample_size(10);
    let threads = rayon::current_num_threads();
    for (name, t) in &techniques {
        let describe = |images: &[image::DynamicImage]| {
            vpr_descriptors::describe_all::<vpr_descriptors::DescriptorError>(
                t.as_ref(),
                images.len(),
                |i| Ok(images[i].clone()),
                &|| {},
            )
            .unwrap()
        };
        g.bench_function(
            BenchmarkId::new(*name, format!("111x111/describe+match/threads{threads}")),
            |bench| {
                bench.iter(|| {
                    let (q, r) = (describe(&queries), describe(&refs));
                    t.similarity(q.view(), r.view()).unwrap()
                })
            },
        );
    }
    g.finish();
}

/// `$VPR_SHARED`, else `../shared` beside the workspace, if it holds the datasets.
fn vpr_data_dir() -> Option<std::path::PathBuf> {
    let dir = std::env::var_os("VPR_SHARED")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared")
        });
    dir.join("datasets/corridor").is_dir().then_some(dir)
}

criterion_group!(benches, gemm, corridor);
criterion_main!(benches);
