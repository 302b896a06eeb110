//! Matching kernels shared by techniques: dot products and cosine similarity of descriptor rows
//! as one GEMM.

use ndarray::{Array2, ArrayView2, Axis};

use crate::Result;

/// `a · bᵀ` for row-major `a` (m×k) and `b` (n×k), as one f32 GEMM (the `gemm` crate, using
/// rayon's threads when the product is large enough to gain from them). For the kernels' own
/// products, whose sizes are bounded (blocks, tiles, vocabularies); a query × reference matrix,
/// whose size comes from the data, is [`similarity_dot`], which refuses what cannot be
/// allocated.
pub fn dot_products(a: ArrayView2<'_, f32>, b: ArrayView2<'_, f32>) -> Array2<f32> {
    let mut out = Array2::<f32>::zeros((a.nrows(), b.nrows()));
    gemm_into(a, b, &mut out);
    out
}

/// [`dot_products`] for technique `technique`'s query × reference similarity: an error rather
/// than an abort when the matrix cannot be allocated.
pub fn similarity_dot(
    technique: &'static str,
    a: ArrayView2<'_, f32>,
    b: ArrayView2<'_, f32>,
) -> Result<Array2<f32>> {
    let mut out = crate::technique::zeros(technique, a.nrows(), b.nrows())?;
    gemm_into(a, b, &mut out);
    Ok(out)
}

/// `out = a · bᵀ`, `out` being `a.nrows() × b.nrows()`.
fn gemm_into(a: ArrayView2<'_, f32>, b: ArrayView2<'_, f32>, out: &mut Array2<f32>) {
    let (m, k) = a.dim();
    let (n, k2) = b.dim();
    assert_eq!(k, k2, "descriptor lengths differ");
    assert_eq!(out.dim(), (m, n), "output shape");
    if m == 0 || n == 0 {
        return;
    }
    let a = a.as_standard_layout();
    let b = b.as_standard_layout();
    let threads = rayon::current_num_threads();
    let parallelism = if threads > 1 && m * n * k > 1 << 20 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: `gemm` takes raw pointers and strides; each buffer outlives the call and
    // the strides describe exactly the buffers' row-major layouts.
    #[allow(unsafe_code)]
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            out.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            k as isize,
            1,
            0.0f32,
            1.0f32,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// Cosine similarity of every row of `a` with every row of `b`, technique `technique`'s query ×
/// reference matrix (an error where it cannot be allocated); a zero row has similarity 0 with
/// everything (it has no direction), never NaN.
pub fn cosine_similarity(
    technique: &'static str,
    a: ArrayView2<'_, f32>,
    b: ArrayView2<'_, f32>,
) -> Result<Array2<f32>> {
    let inv_norms = |m: ArrayView2<'_, f32>| {
        m.map_axis(Axis(1), |r| {
            let n = r.dot(&r).sqrt();
            if n > 0.0 { 1.0 / n } else { 0.0 }
        })
    };
    // The product first: it is the allocation that can be too large.
    let mut s = similarity_dot(technique, a, b)?;
    let (na, nb) = (inv_norms(a), inv_norms(b));
    for (mut row, &ia) in s.outer_iter_mut().zip(&na) {
        row.zip_mut_with(&nb, |v, &ib| *v *= ia * ib);
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn one_thread_and_two_give_the_same_bits() {
        // Large enough that the GEMM splits across threads; reports must not depend on
        // RAYON_NUM_THREADS.
        let mut state = 7u32;
        let mut next = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (state >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        };
        let a = Array2::from_shape_simple_fn((300, 512), &mut next);
        let b = Array2::from_shape_simple_fn((400, 512), &mut next);
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| dot_products(a.view(), b.view()))
        };
        let (one, two) = (on(1), on(2));
        assert!(
            one.iter()
                .zip(&two)
                .all(|(x, y)| x.to_bits() == y.to_bits())
        );
    }

    #[test]
    fn dot_products_match_the_plain_product() {
        let a = array![[1.0f32, 2.0, 3.0], [0.0, -1.0, 0.5]];
        let b = array![
            [1.0f32, 0.0, 1.0],
            [2.0, 2.0, 2.0],
            [0.0, 0.0, 0.0],
            [-1.0, 1.0, 4.0]
        ];
        assert_eq!(dot_products(a.view(), b.view()), a.dot(&b.t()));
        // Non-standard layouts (a transposed view) give the same answer.
        let bt = b.t().to_owned();
        assert_eq!(dot_products(a.view(), bt.t()), a.dot(&b.t()));
    }

    #[test]
    fn a_similarity_too_large_to_allocate_is_an_error() {
        // 2^40 rows of no values each take no memory; their 2^80-cell product cannot exist.
        let huge = Array2::<f32>::zeros((1 << 40, 0));
        for result in [
            similarity_dot("sad", huge.view(), huge.view()),
            cosine_similarity("sad", huge.view(), huge.view()),
        ] {
            let err = result.unwrap_err().to_string();
            assert!(
                err.contains("sad") && err.contains("1099511627776"),
                "{err}"
            );
        }
    }

    #[test]
    fn cosine_of_zero_rows_is_zero() {
        let a = array![[3.0f32, 4.0], [0.0, 0.0]];
        let b = array![[3.0f32, 4.0], [-4.0, 3.0]];
        let s = cosine_similarity("test", a.view(), b.view()).unwrap();
        assert!((s[[0, 0]] - 1.0).abs() < 1e-6 && s[[0, 1]].abs() < 1e-6);
        assert_eq!(s.row(1).to_vec(), vec![0.0, 0.0]);
    }
}
