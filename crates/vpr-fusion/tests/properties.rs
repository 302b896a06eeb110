//! Property tests of multi-process fusion's invariants against a plain reference version.

use ndarray::{Array2, ArrayView2};
use proptest::prelude::*;
use vpr_fusion::{FusionError, argmax, fuse, fuse_streamed, fuse_top_k, normalise_in_place};

/// A simple reference: f64, per element, straight from Eq. 1 and Eq. 2.
fn reference(matrices: &[Array2<f32>]) -> Array2<f64> {
    let (rows, cols) = matrices[0].dim();
    let mut out = Array2::<f64>::zeros((rows, cols));
    for m in matrices {
        for q in 0..rows {
            let row: Vec<f64> = m.row(q).iter().map(|&v| f64::from(v)).collect();
            let lo = row.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            for (r, v) in row.iter().enumerate() {
                out[[q, r]] += if hi > lo { (v - lo) / (hi - lo) } else { 0.0 };
            }
        }
    }
    out
}

/// `n` techniques' matrices of one random `rows × cols` shape; scores drawn from a few values
/// so ties and constant rows happen.
fn matrices(
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
    n: std::ops::Range<usize>,
) -> impl Strategy<Value = Vec<Array2<f32>>> {
    (rows, cols, n).prop_flat_map(|(rows, cols, n)| {
        let value = prop_oneof![Just(0.0f32), Just(1.0), Just(0.5), -100.0f32..100.0];
        proptest::collection::vec(proptest::collection::vec(value, rows * cols), n).prop_map(
            move |ms| {
                ms.into_iter()
                    .map(|m| Array2::from_shape_vec((rows, cols), m).unwrap())
                    .collect()
            },
        )
    })
}

/// 1–4 techniques of up to 11 × 11.
fn techniques() -> impl Strategy<Value = Vec<Array2<f32>>> {
    matrices(1..12, 1..12, 1..5)
}

/// Rows of 8 to 40 references, so the eight-lane kernel runs several full chunks and a tail.
fn wide() -> impl Strategy<Value = Vec<Array2<f32>>> {
    matrices(1..4, 8..41, 1..4)
}

fn views(ms: &[Array2<f32>]) -> Vec<ArrayView2<'_, f32>> {
    ms.iter().map(|m| m.view()).collect()
}

proptest! {
    #[test]
    fn equals_the_reference(ms in techniques()) {
        let fused = fuse(&views(&ms)).unwrap();
        let expected = reference(&ms);
        for (a, b) in fused.iter().zip(expected.iter()) {
            prop_assert!((f64::from(*a) - b).abs() < 1e-4, "{a} vs {b}");
        }
    }

    #[test]
    fn fused_scores_lie_in_zero_to_n(ms in techniques()) {
        let fused = fuse(&views(&ms)).unwrap();
        let n = ms.len() as f32;
        prop_assert!(fused.iter().all(|&v| (0.0..=n + 1e-5).contains(&v)));
    }

    #[test]
    fn normalised_rows_span_exactly_unit_range_unless_constant(ms in techniques()) {
        for mut row in ms[0].clone().outer_iter_mut() {
            let constant = row.iter().all(|&v| v == row[0]);
            normalise_in_place(row.view_mut());
            let lo = row.iter().copied().fold(f32::INFINITY, f32::min);
            let hi = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            if constant {
                prop_assert!(row.iter().all(|&v| v == 0.0));
            } else {
                prop_assert_eq!(lo, 0.0);
                prop_assert!((hi - 1.0).abs() < 1e-6, "{}", hi);
            }
        }
    }

    #[test]
    fn positive_affine_maps_change_nothing(ms in techniques(), a in 0.5f32..4.0, b in -10.0f32..10.0) {
        let mut mapped = ms.clone();
        mapped[0].mapv_inplace(|v| a * v + b);
        let (f, g) = (fuse(&views(&ms)).unwrap(), fuse(&views(&mapped)).unwrap());
        for (x, y) in f.iter().zip(g.iter()) {
            prop_assert!((x - y).abs() < 1e-3, "{x} vs {y}");
        }
    }

    #[test]
    fn technique_order_changes_nothing(ms in techniques()) {
        let mut reversed = ms.clone();
        reversed.reverse();
        let (f, g) = (fuse(&views(&ms)).unwrap(), fuse(&views(&reversed)).unwrap());
        for (x, y) in f.iter().zip(g.iter()) {
            prop_assert!((x - y).abs() < 1e-5);
        }
    }

    #[test]
    fn one_technique_keeps_its_own_argmax(ms in techniques()) {
        let fused = fuse(&views(&ms[..1])).unwrap();
        for (f, m) in fused.outer_iter().zip(ms[0].outer_iter()) {
            let constant = m.iter().all(|&v| v == m[0]);
            if !constant {
                prop_assert_eq!(argmax(f), argmax(m));
            }
        }
    }

    #[test]
    fn streaming_in_blocks_equals_the_whole(ms in techniques(), block in 1usize..5) {
        let whole = fuse(&views(&ms)).unwrap();
        let mut streamed = Array2::<f32>::zeros(whole.dim());
        let mut sources = views(&ms);
        fuse_streamed(&mut sources, block, |start, b| {
            streamed.slice_mut(ndarray::s![start..start + b.nrows(), ..]).assign(&b);
            Ok::<_, FusionError>(())
        }).unwrap();
        prop_assert_eq!(streamed, whole);
    }

    #[test]
    fn top_k_is_sorted_and_starts_with_the_argmax(ms in techniques(), k in 1usize..6, block in 1usize..5) {
        let whole = fuse(&views(&ms)).unwrap();
        let top = fuse_top_k(&mut views(&ms), block, k).unwrap();
        for (q, row) in top.rows.iter().enumerate() {
            prop_assert_eq!(row.len(), k.min(whole.ncols()));
            prop_assert_eq!(Some(row[0].0), argmax(whole.row(q)));
            prop_assert!(row.windows(2).all(|w| w[0].1 > w[1].1 || (w[0].1 == w[1].1 && w[0].0 < w[1].0)));
        }
    }
}

proptest! {
    #[test]
    fn fused_argmax_is_the_argmax_of_the_fused_matrix(ms in prop_oneof![techniques(), wide()]) {
        let whole = fuse(&views(&ms)).unwrap();
        let best = vpr_fusion::fused_argmax(&views(&ms)).unwrap();
        let expected: Vec<usize> = whole.outer_iter().map(|r| argmax(r).unwrap()).collect();
        prop_assert_eq!(best, expected);
    }
}
