//! AVX-512 kernels of dense SIFT: the gradient sixteen pixels at a time and each descriptor
//! assembled and normalised in eight registers. Every value is computed by the same f32
//! operations, in the same order, as the scalar code beside them (`gradient_at`,
//! `finish_one`), so both give the same bits; the tests check that.

use std::arch::x86_64::*;

use super::{EPSILON_F, ORIENTATIONS};

/// Whether this processor has the instructions these kernels use.
pub(super) fn available() -> bool {
    crate::simd::detected!("avx512f", "avx512dq")
}

/// The gradient of row `y`'s pixels `x0..x0 + 16·n` into `out` (one 8-value pixel each), for
/// interior columns: `row[x − 1]` and `row[x + 1]` exist for every x. `prev` and `next` are
/// the rows differenced along y, `ky` 0.5 for central differences and 1 for one-sided ones.
/// Returns the pixels done (whole groups of sixteen).
///
/// # Safety
/// The processor must have AVX-512F and DQ ([`available`]).
#[target_feature(enable = "avx512f,avx512dq")]
#[allow(unsafe_code)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn gradient_span(
    prev: &[f32],
    row: &[f32],
    next: &[f32],
    ky: f32,
    x0: usize,
    x1: usize,
    out: &mut [[f32; ORIENTATIONS]],
) -> usize {
    const C3: f32 = 0.1821;
    const C1: f32 = 0.9675;
    let groups = (x1 - x0) / 16;
    assert!(x0 >= 1 && x1 < row.len());
    assert!(prev.len() == row.len() && next.len() == row.len() && out.len() >= 16 * groups);
    let scale = _mm512_set1_pd(ORIENTATIONS as f64 / std::f64::consts::TAU);
    let two_pi = _mm512_set1_ps(std::f64::consts::TAU as f32);
    let q1 = _mm512_set1_ps(std::f64::consts::FRAC_PI_4 as f32);
    let q3 = _mm512_set1_ps((3.0 * std::f64::consts::FRAC_PI_4) as f32);
    let half = _mm512_set1_ps(0.5);
    let zero = _mm512_setzero_ps();
    let sign = _mm512_set1_epi32(i32::MIN);
    let seven = _mm512_set1_epi32(7);
    let one = _mm512_set1_epi32(1);
    let lane_bin = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 0, 1, 2, 3, 4, 5, 6, 7);
    let pairs: [__m512i; 8] = std::array::from_fn(|j| {
        let (a, b) = (2 * j as i32, 2 * j as i32 + 1);
        _mm512_setr_epi32(a, a, a, a, a, a, a, a, b, b, b, b, b, b, b, b)
    });
    for g in 0..groups {
        let x = x0 + 16 * g;
        // SAFETY: x − 1 ≥ 0 and x + 16 < row.len() (asserted), the rows equally long.
        let (p, n, l, r) = unsafe {
            (
                _mm512_loadu_ps(prev.as_ptr().add(x)),
                _mm512_loadu_ps(next.as_ptr().add(x)),
                _mm512_loadu_ps(row.as_ptr().add(x - 1)),
                _mm512_loadu_ps(row.as_ptr().add(x + 1)),
            )
        };
        let dy = _mm512_sub_ps(n, p);
        let gy = if ky == 1.0 {
            dy
        } else {
            _mm512_mul_ps(half, dy)
        };
        let gx = _mm512_mul_ps(half, _mm512_sub_ps(r, l));
        // fast_atan2(gy, gx).
        let abs_y = _mm512_add_ps(_mm512_abs_ps(gy), _mm512_set1_ps(EPSILON_F));
        let pos = _mm512_cmp_ps_mask::<_CMP_GE_OQ>(gx, zero);
        let num = _mm512_mask_blend_ps(pos, _mm512_add_ps(gx, abs_y), _mm512_sub_ps(gx, abs_y));
        let den = _mm512_mask_blend_ps(pos, _mm512_sub_ps(abs_y, gx), _mm512_add_ps(gx, abs_y));
        let t = _mm512_div_ps(num, den);
        let base = _mm512_mask_blend_ps(pos, q3, q1);
        let poly = _mm512_sub_ps(
            _mm512_mul_ps(_mm512_mul_ps(_mm512_set1_ps(C3), t), t),
            _mm512_set1_ps(C1),
        );
        let a = _mm512_add_ps(base, _mm512_mul_ps(poly, t));
        let neg = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(gy, zero);
        let a = _mm512_castsi512_ps(_mm512_mask_xor_epi32(
            _mm512_castps_si512(a),
            neg,
            _mm512_castps_si512(a),
            sign,
        ));
        // mod_2pi: one step suffices.
        let a = _mm512_mask_add_ps(a, _mm512_cmp_ps_mask::<_CMP_LT_OQ>(a, zero), a, two_pi);
        // fast_sqrt(gx² + gy²).
        let ss = _mm512_add_ps(_mm512_mul_ps(gx, gx), _mm512_mul_ps(gy, gy));
        let hs = _mm512_mul_ps(half, ss);
        let mut u = _mm512_castsi512_ps(_mm512_sub_epi32(
            _mm512_set1_epi32(0x5f37_59df),
            _mm512_srli_epi32::<1>(_mm512_castps_si512(ss)),
        ));
        for _ in 0..2 {
            u = _mm512_mul_ps(
                u,
                _mm512_sub_ps(_mm512_set1_ps(1.5), _mm512_mul_ps(_mm512_mul_ps(hs, u), u)),
            );
        }
        let tiny = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(ss, _mm512_set1_ps(1e-8));
        let modulus = _mm512_mask_blend_ps(tiny, _mm512_mul_ps(ss, u), zero);
        // The angle in bins, in f64 as the scalar code does.
        let lo = _mm512_cvtpd_ps(_mm512_mul_pd(
            _mm512_cvtps_pd(_mm512_castps512_ps256(a)),
            scale,
        ));
        let hi = _mm512_cvtpd_ps(_mm512_mul_pd(
            _mm512_cvtps_pd(_mm512_extractf32x8_ps::<1>(a)),
            scale,
        ));
        let nt = _mm512_insertf32x8::<1>(_mm512_castps256_ps512(lo), hi);
        let bint = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(nt);
        let frac = _mm512_sub_ps(nt, bint);
        let b0 = _mm512_and_si512(_mm512_cvttps_epu32(bint), seven);
        let b1 = _mm512_and_si512(_mm512_add_epi32(b0, one), seven);
        let w0 = _mm512_mul_ps(_mm512_sub_ps(_mm512_set1_ps(1.0), frac), modulus);
        let w1 = _mm512_mul_ps(frac, modulus);
        // Two pixels per register: pixel p's values spread over its 8 lanes, each lane its
        // orientation's share (the two bins differ, so the order of the two writes of the
        // scalar code does not matter).
        for (j, spread) in pairs.iter().enumerate() {
            let m0 = _mm512_cmpeq_epi32_mask(_mm512_permutexvar_epi32(*spread, b0), lane_bin);
            let m1 = _mm512_cmpeq_epi32_mask(_mm512_permutexvar_epi32(*spread, b1), lane_bin);
            let v = _mm512_mask_blend_ps(
                m1,
                _mm512_maskz_mov_ps(m0, _mm512_permutexvar_ps(*spread, w0)),
                _mm512_permutexvar_ps(*spread, w1),
            );
            // SAFETY: pixels 16g + 2j and 16g + 2j + 1 exist (out holds 16·groups).
            unsafe { _mm512_storeu_ps(out.as_mut_ptr().add(16 * g + 2 * j).cast(), v) };
        }
    }
    16 * groups
}

/// `fast_sqrt` of sixteen values at once (the same operations lane by lane).
#[inline]
#[target_feature(enable = "avx512f")]
fn fast_sqrt16(x: __m512) -> __m512 {
    let half = _mm512_mul_ps(_mm512_set1_ps(0.5), x);
    let mut u = _mm512_castsi512_ps(_mm512_sub_epi32(
        _mm512_set1_epi32(0x5f37_59df),
        _mm512_srli_epi32::<1>(_mm512_castps_si512(x)),
    ));
    for _ in 0..2 {
        u = _mm512_mul_ps(
            u,
            _mm512_sub_ps(
                _mm512_set1_ps(1.5),
                _mm512_mul_ps(_mm512_mul_ps(half, u), u),
            ),
        );
    }
    let tiny = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(x, _mm512_set1_ps(1e-8));
    _mm512_mask_blend_ps(tiny, _mm512_mul_ps(x, u), _mm512_setzero_ps())
}

/// `1 / (fast_sqrt(ss[i]) + ε)` for every i, sixteen at a time.
#[inline]
#[target_feature(enable = "avx512f")]
#[allow(unsafe_code)]
fn inverse_norms(ss: &mut [f32]) {
    let n = ss.len();
    let one = _mm512_set1_ps(1.0);
    let eps = _mm512_set1_ps(EPSILON_F);
    for i in (0..n).step_by(16) {
        let mask = crate::lanes::tail_mask(n - i);
        // SAFETY: the mask covers only values i..n of the slice.
        unsafe {
            let v = _mm512_maskz_loadu_ps(mask, ss.as_ptr().add(i));
            let r = _mm512_div_ps(one, _mm512_add_ps(fast_sqrt16(v), eps));
            _mm512_mask_storeu_ps(ss.as_mut_ptr().add(i), mask, r);
        }
    }
}

/// Loads descriptor `d` into eight registers.
#[inline]
#[target_feature(enable = "avx512f")]
#[allow(unsafe_code)]
fn load(d: &[f32; 128]) -> [__m512; 8] {
    // SAFETY: d holds 128 values.
    std::array::from_fn(|k| unsafe { _mm512_loadu_ps(d.as_ptr().add(16 * k)) })
}

/// Stores eight registers into descriptor `d`.
#[inline]
#[target_feature(enable = "avx512f")]
#[allow(unsafe_code)]
fn store(v: &[__m512; 8], d: &mut [f32; 128]) {
    for (k, x) in v.iter().enumerate() {
        // SAFETY: d holds 128 values, k < 8.
        unsafe { _mm512_storeu_ps(d.as_mut_ptr().add(16 * k), *x) };
    }
}

/// `lanes_sum` of eight registers through `f`.
#[inline]
#[target_feature(enable = "avx512f,avx512dq")]
fn sum(v: &[__m512; 8], f: impl Fn(__m512) -> __m512) -> f32 {
    let mut acc = _mm512_setzero_ps();
    for x in v {
        acc = _mm512_add_ps(acc, f(*x));
    }
    crate::lanes::reduce16(acc)
}

/// A row of descriptors from their bins' orientation values, normalised as `finish_one`
/// does: descriptor i's bin b (= bx + 4·by) at `pixels[rows[by] + cols[i][bx]]`, weighted by
/// `weights`, into `out[i]`, its mass into `mass[i]`. Each step runs over the whole row
/// before the next, so that one descriptor's chain of sums, square roots and divisions
/// overlaps the others' instead of stalling.
///
/// # Safety
/// The processor must have AVX-512F and DQ ([`available`]).
#[target_feature(enable = "avx512f,avx512dq")]
#[allow(unsafe_code)]
pub(super) unsafe fn describe_row(
    pixels: &[[f32; ORIENTATIONS]],
    rows: &[usize; 4],
    cols: &[[usize; 4]],
    weights: &[__m512; 8],
    out: &mut [[f32; 128]],
    mass: &mut Vec<f32>,
    scratch: &mut Vec<f32>,
) {
    let n = cols.len().min(out.len());
    mass.clear();
    scratch.clear();
    for (c, d) in cols.iter().zip(out.iter_mut()) {
        let v: [__m512; 8] = std::array::from_fn(|k| {
            let (b0, b1) = (2 * k, 2 * k + 1);
            let lo = &pixels[rows[b0 / 4] + c[b0 % 4]];
            let hi = &pixels[rows[b1 / 4] + c[b1 % 4]];
            // SAFETY: each pixel holds 8 values.
            let (lo, hi) = unsafe { (_mm256_loadu_ps(lo.as_ptr()), _mm256_loadu_ps(hi.as_ptr())) };
            _mm512_mul_ps(
                weights[k],
                _mm512_insertf32x8::<1>(_mm512_castps256_ps512(lo), hi),
            )
        });
        mass.push(sum(&v, |x| x));
        scratch.push(sum(&v, |x| _mm512_mul_ps(x, x)));
        store(&v, d);
    }
    inverse_norms(scratch);
    for (d, ss) in out[..n].iter_mut().zip(scratch.iter_mut()) {
        let inv = _mm512_set1_ps(*ss);
        let mut v = load(d);
        for x in &mut v {
            *x = _mm512_min_ps(_mm512_mul_ps(*x, inv), _mm512_set1_ps(0.2));
        }
        store(&v, d);
        *ss = sum(&v, |x| _mm512_mul_ps(x, x));
    }
    inverse_norms(scratch);
    for (d, &inv) in out[..n].iter_mut().zip(scratch.iter()) {
        let inv = _mm512_set1_ps(inv);
        let mut v = load(d);
        for x in &mut v {
            *x = _mm512_min_ps(
                _mm512_mul_ps(_mm512_set1_ps(512.0), _mm512_mul_ps(*x, inv)),
                _mm512_set1_ps(255.0),
            );
        }
        store(&v, d);
    }
}

/// The weights of [`describe_row`]: register k holds bin 2k's weight eight times, then bin
/// 2k + 1's.
#[target_feature(enable = "avx512f,avx512dq")]
pub(super) fn weights(w: &[f32; 16]) -> [__m512; 8] {
    std::array::from_fn(|k| {
        _mm512_insertf32x8::<1>(
            _mm512_castps256_ps512(_mm256_set1_ps(w[2 * k])),
            _mm256_set1_ps(w[2 * k + 1]),
        )
    })
}
