//! The cost per query of sequence matching in a stream, against single-frame localisation's
//! last step (fusing the base's and the chosen technique's rows and taking the argmax), at the
//! sizes of nordland-trimmed (1,192 references) and of a larger map (10,000): one query pushed
//! into the online HMM (lag 5) and into streamed SeqSLAM (11 frames), in their steady state.
//!
//! Run with `cargo bench -p vpr-sequence`.

use criterion::{Criterion, criterion_group, criterion_main};
use ndarray::{Array1, Array2, s};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use vpr_sequence::hmm::HmmParams;
use vpr_sequence::seqslam::SeqSlamParams;

fn noise(n_queries: usize, n_refs: usize, seed: u64) -> Array2<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Array2::from_shape_fn((n_queries, n_refs), |_| rng.random::<f32>())
}

fn bench(c: &mut Criterion) {
    for n_refs in [1192, 10_000] {
        let base = noise(64, n_refs, 1);
        let chosen = noise(64, n_refs, 2);
        let mut out = Array1::<f32>::zeros(n_refs);
        c.bench_function(&format!("sequence/single_frame_fusion/{n_refs}"), |b| {
            b.iter(|| {
                vpr_fusion::fuse_row_into(&[base.row(7), chosen.row(7)], out.view_mut()).unwrap();
                black_box(vpr_fusion::argmax(out.view()))
            })
        });

        let observations = vpr_fusion::fuse(&[base.view(), chosen.view()]).unwrap();
        let hmm = HmmParams::default().validate().unwrap();
        c.bench_function(&format!("sequence/hmm_online_step/{n_refs}"), |b| {
            b.iter_batched_ref(
                || {
                    // Warmed up: the lag's window full.
                    let mut online = hmm.online();
                    online.push(observations.slice(s![..32, ..])).unwrap();
                    online
                },
                |online| black_box(online.push(observations.slice(s![32..33, ..])).unwrap()),
                criterion::BatchSize::LargeInput,
            )
        });

        let seqslam = SeqSlamParams::default().validate().unwrap();
        c.bench_function(&format!("sequence/seqslam_stream_step/{n_refs}"), |b| {
            b.iter_batched_ref(
                || {
                    let mut stream = seqslam.stream();
                    stream.push(observations.slice(s![..32, ..])).unwrap();
                    stream
                },
                |stream| black_box(stream.push(observations.slice(s![32..33, ..])).unwrap()),
                criterion::BatchSize::LargeInput,
            )
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
