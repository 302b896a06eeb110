//! Which instruction-set paths the kernels take: what the processor has, unless the environment
//! variable `VPR_SIMD=scalar` forces the plain paths everywhere. CI runs this crate's tests a
//! second time that way, so the scalar code every kernel falls back to on an older processor is
//! tested on this one too (the `gemm` crate's matrix products dispatch on their own and are not
//! affected).

use std::sync::OnceLock;

/// Whether `VPR_SIMD=scalar` is set, read once per process: a kernel must not switch paths
/// between two calls of one run, since the paths round differently in places.
pub(crate) fn scalar_forced() -> bool {
    static FORCED: OnceLock<bool> = OnceLock::new();
    *FORCED.get_or_init(|| std::env::var_os("VPR_SIMD").is_some_and(|v| v == "scalar"))
}

/// `detected!("avx512f", "avx512dq")`: whether every named x86 feature is present and the
/// scalar paths are not forced. Every kernel dispatch goes through it, so that `VPR_SIMD`
/// reaches them all.
macro_rules! detected {
    ($($feature:tt),+ $(,)?) => {
        !$crate::simd::scalar_forced() $(&& std::arch::is_x86_feature_detected!($feature))+
    };
}

pub(crate) use detected;

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn detection_follows_the_processor_unless_scalar_is_forced() {
        let sse2 = detected!("sse2");
        // Every x86-64 processor has SSE2, so only the switch can turn it off.
        assert_eq!(sse2, !super::scalar_forced());
        assert_eq!(
            super::scalar_forced(),
            std::env::var_os("VPR_SIMD").is_some_and(|v| v == "scalar")
        );
    }
}
