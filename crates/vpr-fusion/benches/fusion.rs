//! Normalise + sum + argmax of two Q×R f32 matrices, beside a plain copy of the same bytes,
//! so the fusion's throughput reads as a share of this machine's memory bandwidth.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use ndarray::{Array2, ArrayView2};
use vpr_fusion::{FusionError, argmax, fuse_streamed, fused_argmax};

/// A seeded pseudo-random matrix (xorshift), so every run benches the same input.
fn matrix(rows: usize, cols: usize, seed: u64) -> Array2<f32> {
    let mut state = seed | 1;
    Array2::from_shape_simple_fn((rows, cols), || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    })
}

fn bench(c: &mut Criterion) {
    let n = 5000;
    let (a, b) = (matrix(n, n, 1), matrix(n, n, 2));
    let bytes = 2 * n * n * std::mem::size_of::<f32>();
    let mut group = c.benchmark_group("fusion");
    group
        .sample_size(10)
        .throughput(Throughput::Bytes(bytes as u64));
    // The copy runs on as many threads as the fusion (rayon's pool, RAYON_NUM_THREADS), so both
    // draw on the same share of the machine's memory bandwidth.
    group.bench_function(
        BenchmarkId::new(
            "copy",
            format!("2x{n}x{n}/threads{}", rayon::current_num_threads()),
        ),
        |bench| {
            let mut out = vec![0.0f32; 2 * n * n];
            let chunk = 1 << 16;
            bench.iter(|| {
                use rayon::prelude::*;
                let (first, second) = out.split_at_mut(n * n);
                for (dst, src) in [
                    (first, a.as_slice().unwrap()),
                    (second, b.as_slice().unwrap()),
                ] {
                    dst.par_chunks_mut(chunk)
                        .zip(src.par_chunks(chunk))
                        .for_each(|(d, s)| d.copy_from_slice(s));
                }
                std::hint::black_box(&out);
            })
        },
    );
    group.bench_function(
        BenchmarkId::new(
            "normalise_sum_argmax",
            format!(
                "2x{n}x{n}/in-memory/threads{}",
                rayon::current_num_threads()
            ),
        ),
        |bench| bench.iter(|| fused_argmax(&[a.view(), b.view()]).unwrap()),
    );
    for block in [256usize, 5000] {
        group.bench_function(
            BenchmarkId::new("normalise_sum_argmax", format!("2x{n}x{n}/block{block}")),
            |bench| {
                bench.iter(|| {
                    let mut sources: Vec<ArrayView2<'_, f32>> = vec![a.view(), b.view()];
                    let mut best = Vec::with_capacity(n);
                    fuse_streamed(&mut sources, block, |_, f| {
                        best.extend(f.outer_iter().map(argmax));
                        Ok::<_, FusionError>(())
                    })
                    .unwrap();
                    std::hint::black_box(best)
                })
            },
        );
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
