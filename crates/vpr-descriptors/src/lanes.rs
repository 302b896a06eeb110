//! Sixteen-lane sums in one fixed order, shared by the plain and the AVX-512 kernels so that
//! both round alike: sixteen running sums, then halves added pairwise (lanes i and i + 8, then
//! i and i + 4, i and i + 2, i and i + 1).

/// The sixteen running sums added by halves.
#[inline(always)]
pub(crate) fn sum_halves(mut acc: [f32; 16]) -> f32 {
    let mut n = 16;
    while n > 1 {
        n /= 2;
        for i in 0..n {
            acc[i] += acc[i + n];
        }
    }
    acc[0]
}

/// [`sum_halves`] of one AVX-512 register.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512dq")]
pub(crate) fn reduce16(acc: std::arch::x86_64::__m512) -> f32 {
    use std::arch::x86_64::*;
    let h = _mm256_add_ps(
        _mm512_castps512_ps256(acc),
        _mm512_extractf32x8_ps::<1>(acc),
    );
    let q = _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps::<1>(h));
    let p = _mm_add_ps(q, _mm_movehl_ps(q, q));
    _mm_cvtss_f32(_mm_add_ss(p, _mm_movehdup_ps(p)))
}

/// The mask of the first `min(left, 16)` lanes.
#[inline(always)]
pub(crate) fn tail_mask(left: usize) -> u16 {
    if left >= 16 {
        u16::MAX
    } else {
        ((1u32 << left) - 1) as u16
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halves_and_masks() {
        let acc: [f32; 16] = std::array::from_fn(|i| i as f32);
        assert_eq!(sum_halves(acc), 120.0);
        assert_eq!(
            (tail_mask(0), tail_mask(3), tail_mask(16), tail_mask(40)),
            (0, 7, u16::MAX, u16::MAX)
        );
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512dq") {
            // Values whose sum depends on the order of the additions.
            let acc: [f32; 16] = std::array::from_fn(|i| {
                if i % 3 == 0 {
                    1e8
                } else {
                    1.0 + i as f32 * 1e-3
                }
            });
            #[allow(unsafe_code)]
            // SAFETY: the processor has AVX-512F and DQ, checked just above.
            let simd = unsafe { reduce16(std::arch::x86_64::_mm512_loadu_ps(acc.as_ptr())) };
            assert_eq!(simd.to_bits(), sum_halves(acc).to_bits());
        }
    }
}
