//! CoHOG benchmarks on one thread with seeded inputs: describing one image at the working size,
//! matching one query–reference pair (all 961 query regions good) by the exact product and by
//! the screened kernel (with the reference's preparation apart), and a 16×16 similarity
//! (a 111×111 one is 12 321 pairs, ~10 s per iteration on one core).
//!
//! Run with `cargo bench -p vpr-descriptors --bench cohog`.

use criterion::{Criterion, criterion_group, criterion_main};
use image::{DynamicImage, GrayImage, Luma};
use ndarray::Array2;
use std::hint::black_box;
use vpr_descriptors::Technique;
use vpr_descriptors::cohog::screen::{Kernel, Scratch};
use vpr_descriptors::cohog::{
    CoHogParams, PreparedQuery, PreparedRegions, REGION_DIM, good_regions, match_pair,
    match_prepared,
};

/// A seeded pseudo-random textured image (xorshift noise over a smooth pattern).
fn image(seed: u64, w: u32, h: u32) -> DynamicImage {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    DynamicImage::ImageLuma8(GrayImage::from_fn(w, h, |x, y| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        let smooth = ((x as f64 / 9.0).sin() * 60.0 + (y as f64 / 13.0).cos() * 60.0) as i64;
        Luma([(128 + smooth + (s % 40) as i64 - 20).clamp(0, 255) as u8])
    }))
}

fn bench(c: &mut Criterion) {
    // One thread: the figures are per core (if the global pool already exists,
    // `RAYON_NUM_THREADS=1` makes it one thread too).
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global();
    {
        let t = CoHogParams::default().validate().unwrap();
        let size = t.size();
        let img = image(1, 640, 480);
        c.bench_function(&format!("cohog/describe/{size}"), |b| {
            b.iter(|| t.describe(black_box(&img)).unwrap())
        });

        let n = t.regions();
        let q = t.describe(&image(2, 640, 480)).unwrap();
        let r = t.describe(&image(3, 640, 480)).unwrap();
        let (qr, _) = t.split_row(&q);
        let (rr, _) = t.split_row(&r);
        let all_good = vec![1.0f32; n];
        let good = good_regions(qr, &all_good);
        c.bench_function(&format!("cohog/match_pair/{n}x{n}"), |b| {
            b.iter(|| match_pair(black_box(good.view()), black_box(rr)))
        });
        // The screened kernel (AMX where the processor has it), the query and the reference
        // prepared once, as `similarity` prepares each for all the pairs it is in; and those
        // preparations.
        let prepared = PreparedRegions::new(rr);
        let query = PreparedQuery::new(good.view());
        assert_eq!(
            match_prepared(&query, &prepared, &mut Scratch::default()).to_bits(),
            match_pair(good.view(), rr).to_bits()
        );
        let kernel = match prepared.kernel() {
            Kernel::Amx => "amx",
            Kernel::Exact => "exact",
        };
        let mut scratch = Scratch::default();
        c.bench_function(&format!("cohog/match_prepared/{kernel}/{n}x{n}"), |b| {
            b.iter(|| match_prepared(black_box(&query), black_box(&prepared), &mut scratch))
        });
        c.bench_function(&format!("cohog/prepare_reference/{n}"), |b| {
            b.iter(|| PreparedRegions::new(black_box(rr)))
        });
        c.bench_function(&format!("cohog/prepare_query/{n}"), |b| {
            b.iter(|| PreparedQuery::new(black_box(good.view())))
        });

        let m = 16;
        let mut rows = Array2::<f32>::zeros((m, t.dim()));
        let (base_q, base_r) = (q.clone(), r.clone());
        for (i, mut row) in rows.outer_iter_mut().enumerate() {
            let src = if i % 2 == 0 { &base_q } else { &base_r };
            row.assign(&ndarray::ArrayView1::from(&src[..]));
            // Perturb a region so rows differ, keeping the layout valid.
            row[i % (n * REGION_DIM)] += 0.01;
        }
        let mut g = c.benchmark_group("cohog/similarity");
        g.sample_size(10);
        g.bench_function(format!("{m}x{m}"), |b| {
            b.iter(|| {
                t.similarity(black_box(rows.view()), black_box(rows.view()))
                    .unwrap()
            })
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
