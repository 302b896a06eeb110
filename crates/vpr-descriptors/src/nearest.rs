//! Hard assignment of many rows to their nearest centre, fast and exact: every row's scores
//! against all centres are screened by a matrix product of lower precision (Intel AMX in
//! bfloat16 where the processor has it, an f32 GEMM elsewhere), and only the centres that the
//! screen's proven error bound cannot rule out are scored again exactly.
//!
//! The answer is defined by the exact scores alone: row `x` goes to the lowest `j` minimising
//! `‖c_j‖² − 2·x·c_j` (the squared distance less `‖x‖²`, which every centre shares), the dot
//! product summed in a fixed order ([`exact_dot`]). A centre `j` stays a candidate while its
//! screened score less its error bound `M_j` is at most the smallest screened score plus that
//! centre's bound; the exact minimiser always stays (proof in the comments of
//! [`NearestCentre::with_kernel`]), so the screen only decides how many centres are re-scored,
//! never the answer. The kernels therefore agree label for label, on every machine.
//!
//! Bounds, for `d`-long rows with `γ = d·2⁻²⁴/(1 − d·2⁻²⁴)` (any f32 summation order, with or
//! without fused multiply-adds) and Cauchy–Schwarz `Σ|x_i c_i| ≤ ‖x‖‖c‖`: the f32 GEMM is within
//! `γ‖x‖‖c‖` of the true dot product; bfloat16 rounds each factor to 8 significant bits, so
//! AMX is within `(2⁻⁷ + 2⁻¹⁶ + γ(1 + 2⁻⁷))‖x‖‖c‖` plus flushed subnormals; the exact
//! score is within `γ‖x‖‖c‖`, and the subtraction rounds both by at most
//! `2⁻²⁴(‖c‖² + 2‖x‖‖c‖)`. The bounds used are widened by a tenth for the rounding of the
//! bounds themselves.

use ndarray::{Array2, ArrayView2, Axis};

/// Rows screened together: a block of scores stays in the L2 cache.
const BLOCK: usize = 256;

/// Which screen computes the first scores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// An f32 matrix product (`gemm`), on any processor.
    Portable,
    /// Intel AMX tiles in bfloat16 (x86-64 Linux with AMX-BF16 and the kernel's permission).
    Amx,
}

/// Centres prepared for assigning rows to the nearest.
#[derive(Debug, Clone)]
pub struct NearestCentre {
    centres: Array2<f32>,
    /// `‖c_j‖²`, summed by [`exact_dot`].
    norms_sq: Vec<f32>,
    /// Bound coefficients: for a row `x`, centre j's screened score and its exact score are
    /// together within `‖x‖·alpha_j + beta_j` of the true score (the sum of their errors).
    alpha: Vec<f32>,
    beta: Vec<f32>,
    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    amx: Option<amx::Tiles>,
}

/// `a·b` summed in a fixed order (sixteen running sums, then halves added pairwise), the same
/// on every processor: Rust never fuses the multiply into the add, and the AVX-512 build of
/// the same sums rounds identically.
pub fn exact_dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::detected!("avx512f", "avx512dq") {
        // SAFETY: the processor has AVX-512F and DQ, checked just above.
        #[allow(unsafe_code)]
        return unsafe { exact_dot_avx512(a, b) };
    }
    exact_dot_body(a, b)
}

/// [`exact_dot_body`] in AVX-512: the sixteen sums in one register (a masked load for the
/// last partial chunk adds zeros, which changes no sum), halves added as the body does.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq")]
#[allow(unsafe_code)]
fn exact_dot_avx512(a: &[f32], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let n = a.len().min(b.len());
    let mut acc = _mm512_setzero_ps();
    let mut i = 0;
    while i + 16 <= n {
        // SAFETY: i + 16 ≤ n, within both slices.
        let (x, y) = unsafe {
            (
                _mm512_loadu_ps(a.as_ptr().add(i)),
                _mm512_loadu_ps(b.as_ptr().add(i)),
            )
        };
        acc = _mm512_add_ps(acc, _mm512_mul_ps(x, y));
        i += 16;
    }
    if i < n {
        let mask = crate::lanes::tail_mask(n - i);
        // SAFETY: the mask loads only the n − i < 16 values left in both slices.
        let (x, y) = unsafe {
            (
                _mm512_maskz_loadu_ps(mask, a.as_ptr().add(i)),
                _mm512_maskz_loadu_ps(mask, b.as_ptr().add(i)),
            )
        };
        acc = _mm512_mask_add_ps(acc, mask, acc, _mm512_mul_ps(x, y));
    }
    crate::lanes::reduce16(acc)
}

/// The sums of [`exact_dot`].
#[inline(always)]
fn exact_dot_body(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 16];
    let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..16 {
            acc[i] += x[i] * y[i];
        }
    }
    for (i, (x, y)) in ra.iter().zip(rb).enumerate() {
        acc[i] += x * y;
    }
    crate::lanes::sum_halves(acc)
}

/// The unit roundoff of f32.
const U: f32 = 1.0 / (1u32 << 24) as f32;

/// `γ_d`: the relative error bound of an f32 sum of `d` products in any order.
fn gamma(d: usize) -> f32 {
    let nu = d as f32 * U;
    nu / (1.0 - nu).max(0.5)
}

impl NearestCentre {
    /// Prepares `centres` (rows, every value finite) with the fastest screen available.
    pub fn new(centres: ArrayView2<'_, f32>) -> Self {
        let kernel = if amx_available() {
            Kernel::Amx
        } else {
            Kernel::Portable
        };
        Self::with_kernel(centres, kernel)
    }

    /// Prepares `centres` for the given screen, or the portable one when this machine has no
    /// AMX.
    pub fn with_kernel(centres: ArrayView2<'_, f32>, kernel: Kernel) -> Self {
        let centres = centres.as_standard_layout().to_owned();
        let norms_sq: Vec<f32> = centres
            .outer_iter()
            .map(|c| {
                let c = c.as_slice().expect("standard layout");
                exact_dot(c, c)
            })
            .collect();
        // bfloat16 keeps f32's exponent range, but values this large would round to infinity.
        let tame = centres.iter().all(|v| v.abs() < 1e30);
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        let amx = (kernel == Kernel::Amx && tame && amx_available())
            .then(|| amx::Tiles::new(centres.view()));
        #[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
        let _ = (kernel, tame);
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        let screen = if amx.is_some() {
            Kernel::Amx
        } else {
            Kernel::Portable
        };
        #[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
        let screen = Kernel::Portable;
        let d = centres.ncols();
        let eta = gamma(d)
            + match screen {
                Kernel::Portable => gamma(d),
                Kernel::Amx => 2f32.powi(-7) + 2f32.powi(-16) + gamma(d) * (1.0 + 2f32.powi(-7)),
            };
        // |screened − true| ≤ A_j and |exact − true| ≤ B_j, so with M_j = A_j + B_j the exact
        // minimiser j* satisfies s_j* − M_j* ≤ s_i + M_i for every i: it is never ruled out.
        // M_j = ‖x‖·alpha_j + beta_j, widened by a tenth for the rounding of the bounds.
        let alpha = norms_sq
            .iter()
            .map(|&n| 1.1 * (2.0 * eta + 4.0 * U) * n.sqrt())
            .collect();
        let beta = norms_sq
            .iter()
            .map(|&n| 1.1 * 2.0 * U * n + 1e-30)
            .collect();
        NearestCentre {
            centres,
            norms_sq,
            alpha,
            beta,
            #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
            amx,
        }
    }

    /// The screen in use.
    pub fn kernel(&self) -> Kernel {
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        if self.amx.is_some() {
            return Kernel::Amx;
        }
        Kernel::Portable
    }

    /// Number of centres.
    pub fn len(&self) -> usize {
        self.centres.nrows()
    }

    /// Whether there are no centres.
    pub fn is_empty(&self) -> bool {
        self.centres.nrows() == 0
    }

    /// Length of a row.
    pub fn dim(&self) -> usize {
        self.centres.ncols()
    }

    /// The exact score `‖c_j‖² − 2·x·c_j` of row `x` against centre `j`.
    pub fn exact_score(&self, x: &[f32], j: usize) -> f32 {
        let c = self.centres.row(j);
        self.norms_sq[j] - 2.0 * exact_dot(x, c.as_slice().expect("standard layout"))
    }

    /// The nearest centre of every row of `rows` (`dim` columns, finite values), appended to
    /// `labels`; no centres leave every row unlabelled (nothing appended).
    pub fn assign(&self, rows: ArrayView2<'_, f32>, labels: &mut Vec<usize>) {
        self.assign_with(rows, labels, &mut Scratch::default());
    }

    /// [`assign`](Self::assign) reusing `scratch`'s buffers, for callers that assign many
    /// small batches.
    pub fn assign_with(
        &self,
        rows: ArrayView2<'_, f32>,
        labels: &mut Vec<usize>,
        scratch: &mut Scratch,
    ) {
        assert_eq!(rows.ncols(), self.dim(), "row and centre lengths differ");
        if self.is_empty() {
            return;
        }
        let k = self.len();
        let Scratch {
            scores,
            candidates,
            tiles,
            norms_sq,
        } = scratch;
        // Room for a whole register of candidates past the last centre.
        candidates.resize(k + LANES, 0);
        for block in rows.axis_chunks_iter(Axis(0), BLOCK) {
            let block = block.as_standard_layout();
            let (screened, stride) = self.screen(block.view(), scores, tiles, norms_sq);
            for ((x, s), &xx) in block
                .outer_iter()
                .zip(screened.chunks_exact(stride))
                .zip(norms_sq.iter())
            {
                let x = x.as_slice().expect("standard layout");
                let s = &s[..k];
                let xn = xx.sqrt();
                // A row too large for the bounds is scored exactly against every centre.
                let n = if xn.is_finite() && xn < 1e18 {
                    select(s, &self.norms_sq, &self.alpha, &self.beta, xn, candidates)
                } else {
                    candidates.iter_mut().zip(0..).for_each(|(c, j)| *c = j);
                    k
                };
                let label = if n == 1 {
                    candidates[0] as usize
                } else {
                    let mut best = (f32::INFINITY, usize::MAX);
                    for &j in &candidates[..n] {
                        let v = self.exact_score(x, j as usize);
                        if v < best.0 || best.1 == usize::MAX {
                            best = (v, j as usize);
                        }
                    }
                    best.1
                };
                labels.push(label);
            }
        }
    }

    /// Screened dot products `x·c_j` of every row of `block` (standard layout), row after row,
    /// and the row stride (at least the number of centres).
    /// Also the rows' squared norms ([`exact_dot`]) into `norms_sq`.
    fn screen<'s>(
        &self,
        block: ArrayView2<'_, f32>,
        scores: &'s mut Vec<f32>,
        rows_bf16: &mut Vec<u16>,
        norms_sq: &mut Vec<f32>,
    ) -> (&'s [f32], usize) {
        let k = self.len();
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        if let Some(tiles) = &self.amx {
            let (out, stride) = tiles.dots(block, scores, rows_bf16, norms_sq);
            return (out, stride);
        }
        let _ = rows_bf16;
        norms_sq.clear();
        norms_sq.extend(block.outer_iter().map(|x| {
            let x = x.to_slice().expect("standard layout");
            exact_dot(x, x)
        }));
        // The product is a fresh standard-layout array: its buffer is the scores, row by row.
        *scores = crate::matching::dot_products(block, self.centres.view())
            .into_raw_vec_and_offset()
            .0;
        (scores, k)
    }
}

/// Reusable buffers of [`NearestCentre::assign_with`].
#[derive(Debug, Default)]
pub struct Scratch {
    scores: Vec<f32>,
    /// The centres a row's screen cannot rule out, in increasing order.
    candidates: Vec<u32>,
    /// Rows in bfloat16 for AMX.
    tiles: Vec<u16>,
    /// The block's rows' squared norms.
    norms_sq: Vec<f32>,
}

/// Sixteen lanes, the width of one AVX-512 register of f32.
const LANES: usize = 16;

/// One row's screen: with its screened scores `s_j = ‖c_j‖² − 2·dots_j`, the centres `j` with
/// `s_j − M_j ≤ min_i(s_i + M_i)` (`M_j = xn·alpha_j + beta_j`) written in increasing order
/// to `candidates` (one slot per centre); returns how many. The plain version of
/// [`select_avx512`].
#[inline(always)]
fn select_body(
    dots: &[f32],
    norms_sq: &[f32],
    alpha: &[f32],
    beta: &[f32],
    xn: f32,
    candidates: &mut [u32],
) -> usize {
    let k = dots.len();
    let score = |j: usize| norms_sq[j] - 2.0 * dots[j];
    let bound = |j: usize| xn * alpha[j] + beta[j];
    let mut best = [f32::INFINITY; LANES];
    for j in 0..k {
        let up = score(j) + bound(j);
        let i = j % LANES;
        best[i] = if up < best[i] { up } else { best[i] };
    }
    let upper = best
        .iter()
        .fold(f32::INFINITY, |m, &v| if v < m { v } else { m });
    let mut n = 0;
    for j in 0..k {
        if score(j) - bound(j) <= upper {
            candidates[n] = j as u32;
            n += 1;
        }
    }
    n
}

/// [`select_body`] in AVX-512 (every processor with AMX has it), for `k` a multiple of 16:
/// the same f32 operations, the candidates read off comparison masks.
///
/// # Safety
/// The processor must have AVX-512F; `alpha` and `beta` at least as long as `s`, `candidates`
/// 16 longer.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(unsafe_code)]
unsafe fn select_avx512(
    dots: &[f32],
    norms_sq: &[f32],
    alpha: &[f32],
    beta: &[f32],
    xn: f32,
    candidates: &mut [u32],
) -> usize {
    use std::arch::x86_64::*;
    let k = dots.len();
    assert!(
        k.is_multiple_of(LANES)
            && norms_sq.len() >= k
            && alpha.len() >= k
            && beta.len() >= k
            && candidates.len() >= k + 16
    );
    let xnv = _mm512_set1_ps(xn);
    let two = _mm512_set1_ps(2.0);
    // SAFETY (the caller's lengths): j + 16 ≤ k.
    let score = |j: usize| unsafe {
        _mm512_sub_ps(
            _mm512_loadu_ps(norms_sq.as_ptr().add(j)),
            _mm512_mul_ps(two, _mm512_loadu_ps(dots.as_ptr().add(j))),
        )
    };
    // Up to 128 centres stay in eight registers: lower bounds kept, upper bounds reduced by
    // a tree of minima, candidates read off the comparison masks.
    const MAX: usize = 8;
    let chunks = k / LANES;
    if chunks <= MAX {
        let mut lower = [_mm512_set1_ps(f32::INFINITY); MAX];
        let mut upper = [_mm512_set1_ps(f32::INFINITY); MAX];
        for c in 0..chunks {
            // SAFETY: 16c + 16 ≤ k, within every slice.
            let (sv, m) = unsafe {
                let m = _mm512_add_ps(
                    _mm512_mul_ps(xnv, _mm512_loadu_ps(alpha.as_ptr().add(LANES * c))),
                    _mm512_loadu_ps(beta.as_ptr().add(LANES * c)),
                );
                (score(LANES * c), m)
            };
            lower[c] = _mm512_sub_ps(sv, m);
            upper[c] = _mm512_add_ps(sv, m);
        }
        for half in [4, 2, 1] {
            for c in 0..half {
                upper[c] = _mm512_min_ps(upper[c], upper[c + half]);
            }
        }
        let upv = _mm512_set1_ps(_mm512_reduce_min_ps(upper[0]));
        let mut bits = [0u64; 2];
        for c in 0..chunks {
            let keep = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(lower[c], upv);
            bits[c / 4] |= u64::from(keep) << (16 * (c % 4));
        }
        let mut n = 0;
        for (w, mut b) in bits.into_iter().enumerate() {
            while b != 0 {
                candidates[n] = (64 * w) as u32 + b.trailing_zeros();
                n += 1;
                b &= b - 1;
            }
        }
        return n;
    }
    // SAFETY (all loads and stores below): j + 16 ≤ k, within every slice.
    let bound = |j: usize| unsafe {
        let m = _mm512_add_ps(
            _mm512_mul_ps(xnv, _mm512_loadu_ps(alpha.as_ptr().add(j))),
            _mm512_loadu_ps(beta.as_ptr().add(j)),
        );
        (score(j), m)
    };
    let mut best = _mm512_set1_ps(f32::INFINITY);
    for j in (0..k).step_by(LANES) {
        let (sv, m) = bound(j);
        best = _mm512_min_ps(best, _mm512_add_ps(sv, m));
    }
    let upv = _mm512_set1_ps(_mm512_reduce_min_ps(best));
    let mut index = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let step = _mm512_set1_epi32(LANES as i32);
    let mut n = 0;
    for j in (0..k).step_by(LANES) {
        let (sv, m) = bound(j);
        let keep = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(_mm512_sub_ps(sv, m), upv);
        // Most chunks hold no candidate; a compressed store to memory is slow, so the
        // candidates are packed in a register and written whole (the slice has room).
        if keep != 0 {
            // SAFETY: n ≤ j, so n + 16 ≤ k + 16 ≤ candidates.len().
            unsafe {
                _mm512_storeu_si512(
                    candidates.as_mut_ptr().add(n).cast(),
                    _mm512_maskz_compress_epi32(keep, index),
                )
            };
            n += keep.count_ones() as usize;
        }
        index = _mm512_add_epi32(index, step);
    }
    n
}

/// [`select_body`] with the widest vectors this processor has.
fn select(
    dots: &[f32],
    norms_sq: &[f32],
    alpha: &[f32],
    beta: &[f32],
    xn: f32,
    candidates: &mut [u32],
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if dots.len().is_multiple_of(LANES) && crate::simd::detected!("avx512f") {
        // SAFETY: the processor has AVX-512F, checked just above; the caller's slices all
        // have one value per centre, and `candidates` 16 more.
        #[allow(unsafe_code)]
        return unsafe { select_avx512(dots, norms_sq, alpha, beta, xn, candidates) };
    }
    select_body(dots, norms_sq, alpha, beta, xn, candidates)
}

/// Whether this process can use AMX tiles in bfloat16 (asking the kernel once).
pub fn amx_available() -> bool {
    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    {
        amx::available()
    }
    #[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
    {
        false
    }
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[allow(unsafe_code)]
pub(crate) mod amx {
    //! The AMX screen: centres in bfloat16 tiles, rows 32 at a time against 32 centres at a
    //! time (four 16 × 16 accumulators).

    use std::arch::asm;
    use std::sync::OnceLock;

    use ndarray::ArrayView2;

    /// Rows of every tile used, and f32 accumulators in a row of one (64 bytes).
    const TILE: usize = 16;
    /// bfloat16 values in a tile row.
    const PAIRS: usize = 32;

    /// `arch_prctl` request for permission to use an extended state component.
    const ARCH_REQ_XCOMP_PERM: libc::c_int = 0x1023;
    /// The AMX tile data state component.
    const XFEATURE_XTILEDATA: libc::c_ulong = 18;

    /// Whether the processor has AMX-TILE and AMX-BF16 and Linux lets this process use them.
    pub(super) fn available() -> bool {
        static AVAILABLE: OnceLock<bool> = OnceLock::new();
        *AVAILABLE.get_or_init(|| {
            // CPUID leaf 7 reports AMX-BF16 in EDX bit 22 and AMX-TILE in bit 24.
            if std::arch::x86_64::__cpuid(0).eax < 7 {
                return false;
            }
            let edx = std::arch::x86_64::__cpuid_count(7, 0).edx;
            if edx & (1 << 22) == 0
                || edx & (1 << 24) == 0
                || !crate::simd::detected!("avx512f", "avx512bw", "avx512dq")
            {
                return false;
            }
            // SAFETY: the request takes an integer and touches no memory.
            let r = unsafe {
                libc::syscall(
                    libc::SYS_arch_prctl,
                    ARCH_REQ_XCOMP_PERM,
                    XFEATURE_XTILEDATA,
                )
            };
            r == 0
        })
    }

    /// The 64-byte-aligned run of `n` values inside `v`, which grows to hold it (tile rows
    /// that straddle cache lines load several times slower). What the run held before is
    /// kept unless `v` had to grow.
    fn aligned<T: Clone + Default>(v: &mut Vec<T>, n: usize) -> &mut [T] {
        let slack = 64 / std::mem::size_of::<T>();
        if v.len() < n + slack {
            v.resize(n + slack, T::default());
        }
        let off = offset(v.as_ptr(), slack);
        &mut v[off..off + n]
    }

    /// Elements from `ptr` to the next 64-byte boundary, or 0 where that is not within
    /// `slack` (`align_offset` may decline to say; alignment only changes the speed).
    fn offset<T>(ptr: *const T, slack: usize) -> usize {
        let off = ptr.align_offset(64);
        if off < slack { off } else { 0 }
    }

    /// f32 to bfloat16, rounding to nearest even (inputs finite).
    pub(crate) fn bf16(v: f32) -> u16 {
        let bits = v.to_bits();
        let round = 0x7fff + ((bits >> 16) & 1);
        (bits.wrapping_add(round) >> 16) as u16
    }

    /// [`bf16`] of every value of `src` into `dst` (same length), sixteen at a time; returns
    /// `exact_dot(src, src)`, summed on the way in the same order (the same bits).
    ///
    /// # Safety
    /// The processor must have AVX-512F, BW and DQ.
    #[target_feature(enable = "avx512f,avx512bw,avx512dq")]
    unsafe fn bf16_row(src: &[f32], dst: &mut [u16]) -> f32 {
        use std::arch::x86_64::*;
        let n = src.len().min(dst.len());
        let one = _mm512_set1_epi32(1);
        let bias = _mm512_set1_epi32(0x7fff);
        let mut acc = _mm512_setzero_ps();
        let mut i = 0;
        while i < n {
            let mask = crate::lanes::tail_mask(n - i);
            // SAFETY: the mask covers only values i..n of both slices.
            unsafe {
                let x = _mm512_maskz_loadu_ps(mask, src.as_ptr().add(i));
                acc = _mm512_mask_add_ps(acc, mask, acc, _mm512_mul_ps(x, x));
                let bits = _mm512_castps_si512(x);
                let odd = _mm512_and_si512(_mm512_srli_epi32::<16>(bits), one);
                let r =
                    _mm512_srli_epi32::<16>(_mm512_add_epi32(bits, _mm512_add_epi32(bias, odd)));
                _mm256_mask_storeu_epi16(
                    dst.as_mut_ptr().add(i).cast(),
                    mask,
                    _mm512_cvtepi32_epi16(r),
                );
            }
            i += 16;
        }
        crate::lanes::reduce16(acc)
    }

    /// Rows in bfloat16 as [`Tiles::dots_bf16`] reads them: `block`'s rows converted, each
    /// padded with zeros to `dp` values (a multiple of 32, at least the rows' length), and zero
    /// rows up to a multiple of 32 rows, in a 64-byte-aligned run of `buffer`; also their
    /// squared norms ([`super::exact_dot`]) into `norms_sq`.
    pub(crate) fn rows_bf16<'b>(
        block: ArrayView2<'_, f32>,
        dp: usize,
        buffer: &'b mut Vec<u16>,
        norms_sq: &mut Vec<f32>,
    ) -> &'b [u16] {
        let (n, d) = block.dim();
        assert!(
            dp.is_multiple_of(PAIRS) && dp >= d,
            "rows pad to a multiple of 32 values"
        );
        let np = n.div_ceil(2 * TILE) * 2 * TILE;
        let a = aligned(buffer, np * dp);
        norms_sq.clear();
        for (dst, row) in a.chunks_exact_mut(dp).zip(block.outer_iter()) {
            let row = row.to_slice().expect("standard layout");
            // SAFETY: AMX implies AVX-512F, BW and DQ (checked with it in `available`), and
            // bfloat16 rows are made only where AMX is.
            norms_sq.push(unsafe { bf16_row(row, &mut dst[..d]) });
            dst[d..].fill(0);
        }
        a[n * dp..].fill(0);
        a
    }

    /// The tile configuration: palette 1, tiles 0–3 accumulators (16 rows of 16 f32), 4–5 rows
    /// of two row blocks, 6–7 centres of two centre blocks (16 rows of 32 bfloat16 each).
    #[repr(C, align(64))]
    struct Config([u8; 64]);

    impl Config {
        fn new() -> Self {
            let mut c = [0u8; 64];
            c[0] = 1;
            for t in 0..8 {
                c[16 + 2 * t] = 64;
                c[48 + t] = TILE as u8;
            }
            Config(c)
        }
    }

    /// Centres in AMX's pair-interleaved layout, padded with zeros to multiples of 32 values
    /// and 32 centres.
    #[derive(Debug, Clone)]
    pub(crate) struct Tiles {
        /// Padded row length.
        dp: usize,
        /// Padded number of centres.
        kp: usize,
        /// Tile (centre block b, chunk q) at `at + (b·chunks + q)·512`: row r holds, for each
        /// of the block's 16 centres n, values `32q + 2r` and `32q + 2r + 1` of centre
        /// `16b + n`; `at` puts the tiles on 64-byte boundaries.
        data: Vec<u16>,
        at: usize,
    }

    impl Tiles {
        pub(crate) fn new(centres: ArrayView2<'_, f32>) -> Self {
            let (k, d) = centres.dim();
            let dp = d.div_ceil(PAIRS) * PAIRS;
            let kp = k.div_ceil(2 * TILE) * 2 * TILE;
            let chunks = dp / PAIRS;
            let mut data = Vec::new();
            let tiles = aligned(&mut data, kp * dp);
            for b in 0..kp / TILE {
                for q in 0..chunks {
                    let tile = &mut tiles[(b * chunks + q) * TILE * PAIRS..][..TILE * PAIRS];
                    for r in 0..TILE {
                        for n in 0..TILE {
                            for p in 0..2 {
                                let (j, i) = (b * TILE + n, q * PAIRS + 2 * r + p);
                                if j < k && i < d {
                                    tile[r * PAIRS + 2 * n + p] = bf16(centres[[j, i]]);
                                }
                            }
                        }
                    }
                }
            }
            let at = offset(data.as_ptr(), 64 / std::mem::size_of::<u16>());
            Tiles { dp, kp, data, at }
        }

        /// [`rows_bf16`] for these centres' padded row length.
        pub(crate) fn rows_bf16<'b>(
            &self,
            block: ArrayView2<'_, f32>,
            buffer: &'b mut Vec<u16>,
            norms_sq: &mut Vec<f32>,
        ) -> &'b [u16] {
            rows_bf16(block, self.dp, buffer, norms_sq)
        }

        /// Screened dot products of every row of `block` with every centre into `c`, row
        /// after row; returns the row stride (the padded number of centres, the first k
        /// meaningful). Also the rows' squared norms into `norms_sq`.
        pub(super) fn dots<'c>(
            &self,
            block: ArrayView2<'_, f32>,
            c: &'c mut Vec<f32>,
            a: &mut Vec<u16>,
            norms_sq: &mut Vec<f32>,
        ) -> (&'c mut [f32], usize) {
            let n = block.nrows();
            let a = self.rows_bf16(block, a, norms_sq);
            self.dots_bf16(a, n, c)
        }

        /// Tiles 0–3 set to the products of rows `a..a + 32` (bfloat16, padded rows of `dp`)
        /// with centre block `b` (centres `32b..32b + 32`): 0 and 1 the first 16 rows with the
        /// two halves of the block, 2 and 3 the next 16.
        ///
        /// # Safety
        /// The tile configuration of [`Config`] is loaded; `a` points at 32 padded rows, and
        /// `b` is below `kp / 32`.
        #[inline(always)]
        unsafe fn multiply_block(&self, a: *const u16, b: usize) {
            let (dp, chunks) = (self.dp, self.dp / PAIRS);
            // SAFETY: every load reads 16 rows of 64 bytes inside the 32 rows at `a` or inside
            // one 1 KiB tile of `self.data` (block `b` is a tile of it, by the contract).
            unsafe {
                asm!(
                    "tilezero tmm0",
                    "tilezero tmm1",
                    "tilezero tmm2",
                    "tilezero tmm3",
                    options(nostack, nomem)
                );
                for q in 0..chunks {
                    let a0 = a.add(q * PAIRS);
                    let a1 = a0.add(TILE * dp);
                    let b0 = self
                        .data
                        .as_ptr()
                        .add(self.at + (2 * b * chunks + q) * TILE * PAIRS);
                    let b1 = b0.add(chunks * TILE * PAIRS);
                    asm!(
                        "tileloadd tmm4, [{a0} + {sa}*1]",
                        "tileloadd tmm5, [{a1} + {sa}*1]",
                        "tileloadd tmm6, [{b0} + {sb}*1]",
                        "tileloadd tmm7, [{b1} + {sb}*1]",
                        "tdpbf16ps tmm0, tmm4, tmm6",
                        "tdpbf16ps tmm1, tmm4, tmm7",
                        "tdpbf16ps tmm2, tmm5, tmm6",
                        "tdpbf16ps tmm3, tmm5, tmm7",
                        a0 = in(reg) a0,
                        a1 = in(reg) a1,
                        b0 = in(reg) b0,
                        b1 = in(reg) b1,
                        sa = in(reg) dp * 2,
                        sb = in(reg) 64usize,
                        options(nostack, readonly)
                    );
                }
            }
        }

        /// [`dots`](Self::dots) of `n` rows already in bfloat16 as
        /// [`rows_bf16`](Self::rows_bf16) gives them: `a` 64-byte aligned, holding the padded
        /// rows (`n` rounded up to 32, each of the padded row length).
        pub(crate) fn dots_bf16<'c>(
            &self,
            a: &[u16],
            n: usize,
            c: &'c mut Vec<f32>,
        ) -> (&'c mut [f32], usize) {
            let (dp, kp) = (self.dp, self.kp);
            let np = n.div_ceil(2 * TILE) * 2 * TILE;
            assert!(
                a.len() >= np * dp,
                "the bfloat16 rows are padded to 32 rows"
            );
            assert_eq!(
                a.as_ptr().align_offset(64),
                0,
                "the bfloat16 rows are aligned"
            );
            let c = aligned(c, np * kp);
            let config = Config::new();
            // SAFETY: `available` holds (a `Tiles` exists only then), so the processor has
            // AMX-TILE and AMX-BF16 and Linux saves this thread's tile state. Every load reads
            // 16 rows of 64 bytes inside `a` (rows r0..r0+32 ≤ np, bytes 64q..64q+64 ≤ 2dp) or
            // inside one 1 KiB tile of `self.data`; every store writes 16 rows of 64 bytes
            // inside `c` (rows ≤ np, bytes 64b..64b+64 ≤ 4kp). The tile registers are not
            // touched by compiled code between the blocks, and are released at the end.
            unsafe {
                asm!("ldtilecfg [{}]", in(reg) config.0.as_ptr(), options(nostack));
                for r0 in (0..np).step_by(2 * TILE) {
                    for b0 in (0..kp / TILE).step_by(2) {
                        self.multiply_block(a.as_ptr().add(r0 * dp), b0 / 2);
                        store_block(c.as_mut_ptr().add(r0 * kp + b0 * TILE), kp);
                    }
                }
                asm!("tilerelease", options(nostack, nomem));
            }
            (&mut c[..n * kp], kp)
        }

        /// The products of [`dots_bf16`](Self::dots_bf16) in blocks of 32 rows × 32 centres,
        /// and each block's row maxima over its centres below `k` (`1 ≤ k` ≤ the centres).
        /// Block `(rb, b)` (rows `32rb..`, centres `32b..`) is at `(rb·nb + b)·1024` of the
        /// first slice, row after row, and its 32 maxima at `(rb·nb + b)·32` of the second;
        /// returns `nb`, the blocks of centres. A block's maxima are taken while its products
        /// are still in the first-level cache; centre blocks are the outer loop, so each
        /// centre tile comes from the second-level cache once per call.
        pub(crate) fn block_maxima_bf16<'c>(
            &self,
            a: &[u16],
            n: usize,
            k: usize,
            scores: &'c mut Vec<f32>,
            maxima: &'c mut Vec<f32>,
        ) -> (&'c [f32], &'c [f32], usize) {
            const BLOCK: usize = 2 * TILE;
            let (dp, kp) = (self.dp, self.kp);
            let (nr, nb) = (n.div_ceil(BLOCK), kp / BLOCK);
            assert!(
                a.len() >= nr * BLOCK * dp,
                "the bfloat16 rows are padded to 32 rows"
            );
            assert_eq!(
                a.as_ptr().align_offset(64),
                0,
                "the bfloat16 rows are aligned"
            );
            assert!(
                (1..=kp).contains(&k) && kp - k < BLOCK,
                "k names the centres"
            );
            let scores = aligned(scores, nr * nb * BLOCK * BLOCK);
            let maxima = aligned(maxima, nr * nb * BLOCK);
            let config = Config::new();
            // SAFETY: as in `dots_bf16` for the loads; every store writes 16 rows of 64 bytes
            // at stride 128 inside one 4 KiB block of `scores`, and `block_row_maxima` reads
            // one stored block (its safety: AVX-512F, which AMX implies).
            unsafe {
                asm!("ldtilecfg [{}]", in(reg) config.0.as_ptr(), options(nostack));
                for b in 0..nb {
                    for r0 in 0..nr {
                        self.multiply_block(a.as_ptr().add(r0 * BLOCK * dp), b);
                        let at = r0 * nb + b;
                        let c0 = scores.as_mut_ptr().add(at * BLOCK * BLOCK);
                        store_block(c0, BLOCK);
                        // Read back at once, from the first-level cache (measured faster
                        // than a block later, behind the next block's products).
                        block_row_maxima(
                            c0,
                            (k - b * BLOCK).min(BLOCK),
                            maxima.as_mut_ptr().add(at * BLOCK),
                        );
                    }
                }
                asm!("tilerelease", options(nostack, nomem));
            }
            (scores, maxima, nb)
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use ndarray::Array2;

        /// The blocked products are `dots_bf16`'s to the bit, and each block's maxima the
        /// largest of its row's products over the first `k` centres, for shapes that leave
        /// partial row and centre blocks (and a last block of one centre).
        #[test]
        fn block_maxima_are_the_maxima_of_the_products() {
            if !available() {
                // Where the processor lacks AMX or `VPR_SIMD=scalar` forces the plain paths
                // this kernel cannot run. CI's machines are not all of one kind (some are AVX2
                // only), so the absence is said, not failed; `VPR_REQUIRE_AMX=1` makes it a
                // failure on a machine known to have AMX.
                assert!(
                    crate::simd::scalar_forced() || std::env::var_os("VPR_REQUIRE_AMX").is_none(),
                    "VPR_REQUIRE_AMX is set but this processor has no AMX"
                );
                eprintln!("note: the AMX block-maxima kernel is not checked here: no AMX");
                return;
            }
            for (n, k, d) in [(45, 65, 96), (128, 961, 96), (7, 33, 32), (64, 32, 64)] {
                let value = |i: usize, t: usize, s: usize| {
                    let x = ((i * 31 + t * 17 + s * 7) % 97) as f32 / 97.0;
                    if (i + t).is_multiple_of(5) { -x } else { x }
                };
                let rows = Array2::from_shape_fn((n, d), |(i, t)| value(i, t, 1));
                let centres = Array2::from_shape_fn((k, d), |(j, t)| value(j, t, 2));
                let tiles = Tiles::new(centres.view());
                let (mut buffer, mut norms) = (Vec::new(), Vec::new());
                let a = tiles.rows_bf16(rows.view(), &mut buffer, &mut norms);
                let mut c = Vec::new();
                let (flat, stride) = tiles.dots_bf16(a, n, &mut c);
                let flat = flat.to_vec();
                let (mut scores, mut maxima) = (Vec::new(), Vec::new());
                let (blocked, block_max, nb) =
                    tiles.block_maxima_bf16(a, n, k, &mut scores, &mut maxima);
                assert_eq!(nb, k.div_ceil(32));
                for i in 0..n {
                    for b in 0..nb {
                        let block = (i / 32) * nb + b;
                        let mut top = f32::NEG_INFINITY;
                        for col in 0..32 {
                            let j = 32 * b + col;
                            let v = blocked[block * 1024 + (i % 32) * 32 + col];
                            if j < k {
                                assert_eq!(v.to_bits(), flat[i * stride + j].to_bits());
                                top = top.max(v);
                            }
                        }
                        assert_eq!(
                            block_max[block * 32 + i % 32].to_bits(),
                            top.to_bits(),
                            "row {i}, block {b} of {n} x {k}"
                        );
                    }
                }
            }
        }
    }

    /// Stores tiles 0–3 ([`Tiles::multiply_block`]'s 32 × 32 products) at `c`, rows `stride`
    /// values apart: 0 and 1 side by side in the first 16 rows, 2 and 3 in the next 16.
    ///
    /// # Safety
    /// The tile configuration of [`Config`] is loaded, and `c` has room for 32 rows of 32
    /// values at that stride.
    #[inline(always)]
    unsafe fn store_block(c: *mut f32, stride: usize) {
        // SAFETY: every store writes 16 rows of 64 bytes inside the room the caller gives.
        unsafe {
            asm!(
                "tilestored [{c0} + {s}*1], tmm0",
                "tilestored [{c0} + {s}*1 + 64], tmm1",
                "tilestored [{c1} + {s}*1], tmm2",
                "tilestored [{c1} + {s}*1 + 64], tmm3",
                c0 = in(reg) c,
                c1 = in(reg) c.add(TILE * stride),
                s = in(reg) stride * 4,
                options(nostack)
            );
        }
    }

    /// The maxima of a 32 × 32 block's rows (row after row from `block`) over their first
    /// `cols` values (1 ≤ `cols` ≤ 32), into `out[0..32]`.
    ///
    /// # Safety
    /// The processor must have AVX-512F; `block` holds 1024 values and `out` 32.
    #[target_feature(enable = "avx512f")]
    unsafe fn block_row_maxima(block: *const f32, cols: usize, out: *mut f32) {
        use std::arch::x86_64::*;
        let low = crate::lanes::tail_mask(cols);
        let high = crate::lanes::tail_mask(cols.saturating_sub(TILE));
        let floor = _mm512_set1_ps(f32::NEG_INFINITY);
        for half in 0..2 {
            // SAFETY: rows 16·half..16·half + 16 of the block, and 16 values of `out`.
            unsafe {
                let rows: [__m512; 16] = std::array::from_fn(|r| {
                    let p = block.add((TILE * half + r) * 2 * TILE);
                    _mm512_max_ps(
                        _mm512_mask_loadu_ps(floor, low, p),
                        _mm512_mask_loadu_ps(floor, high, p.add(TILE)),
                    )
                });
                _mm512_storeu_ps(out.add(TILE * half), max_across16(rows));
            }
        }
    }

    /// Lane `r` of the result is the largest lane of `v[r]`: four halvings, each a shuffle
    /// pairing the halves of two vectors and a maximum (46 instructions for 16 reductions).
    #[target_feature(enable = "avx512f")]
    fn max_across16(v: [std::arch::x86_64::__m512; 16]) -> std::arch::x86_64::__m512 {
        use std::arch::x86_64::*;
        // Row 2k in quarters 0–1 of w[k], row 2k + 1 in quarters 2–3.
        let w: [__m512; 8] = std::array::from_fn(|k| {
            let (a, b) = (v[2 * k], v[2 * k + 1]);
            _mm512_max_ps(
                _mm512_shuffle_f32x4::<0x44>(a, b),
                _mm512_shuffle_f32x4::<0xEE>(a, b),
            )
        });
        // Row 4k + j in quarter j of x[k].
        let x: [__m512; 4] = std::array::from_fn(|k| {
            let (a, b) = (w[2 * k], w[2 * k + 1]);
            _mm512_max_ps(
                _mm512_shuffle_f32x4::<0x88>(a, b),
                _mm512_shuffle_f32x4::<0xDD>(a, b),
            )
        });
        // Rows 8k + j in lanes 0–1 and 8k + 4 + j in lanes 2–3 of quarter j of y[k].
        let y: [__m512; 2] = std::array::from_fn(|k| {
            let (a, b) = (x[2 * k], x[2 * k + 1]);
            _mm512_max_ps(
                _mm512_shuffle_ps::<0x44>(a, b),
                _mm512_shuffle_ps::<0xEE>(a, b),
            )
        });
        // Row 4t + j in lane 4j + t.
        let z = _mm512_max_ps(
            _mm512_shuffle_ps::<0x88>(y[0], y[1]),
            _mm512_shuffle_ps::<0xDD>(y[0], y[1]),
        );
        let order = _mm512_setr_epi32(0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15);
        _mm512_permutexvar_ps(order, z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The definition: lowest index of the smallest exact score, over every centre.
    fn brute_force(nc: &NearestCentre, rows: ArrayView2<'_, f32>) -> Vec<usize> {
        rows.outer_iter()
            .map(|x| {
                let x = x.to_vec();
                let mut best = (f32::INFINITY, 0);
                for j in 0..nc.len() {
                    let v = nc.exact_score(&x, j);
                    if v < best.0 {
                        best = (v, j);
                    }
                }
                best.1
            })
            .collect()
    }

    fn random(n: usize, d: usize, seed: u64) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Array2::from_shape_fn((n, d), |_| rng.random_range(0.0f32..1.0))
    }

    #[test]
    fn exact_dot_is_the_same_in_every_build() {
        let a: Vec<f32> = (0..133).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..133).map(|i| (i as f32 * 0.11).cos()).collect();
        for n in [0, 1, 2, 7, 15, 16, 17, 31, 32, 33, 128, 133] {
            let (x, y) = (&a[..n], &b[..n]);
            assert_eq!(
                exact_dot(x, y).to_bits(),
                exact_dot_body(x, y).to_bits(),
                "{n}"
            );
        }
    }

    #[test]
    fn exact_dot_sums_in_a_fixed_order() {
        let a: Vec<f32> = (0..37).map(|i| i as f32 * 0.5).collect();
        let b: Vec<f32> = (0..37).map(|i| 1.0 - i as f32 * 0.01).collect();
        let want: f64 = a.iter().zip(&b).map(|(x, y)| f64::from(x * y)).sum();
        assert!((f64::from(exact_dot(&a, &b)) - want).abs() < 1e-3);
        assert_eq!(exact_dot(&[], &[]), 0.0);
    }

    #[test]
    fn near_ties_follow_the_exact_scores() {
        // Rows halfway between two centres, and a duplicated centre, stress the bounds; 40
        // centres take the lane-by-lane screen, 128 the AVX-512 one.
        for k in [40, 128] {
            let mut c = random(k, 128, 1);
            let dup = c.row(3).to_owned();
            c.row_mut(17).assign(&dup);
            let mut rows = random(300, 128, 2);
            for (i, mut r) in rows.outer_iter_mut().enumerate().take(100) {
                let (p, q) = (i % k, (i * 7 + 1) % k);
                let mid = (&c.row(p) + &c.row(q)) * 0.5;
                r.assign(&mid);
            }
            for kernel in [Kernel::Portable, Kernel::Amx] {
                let nc = NearestCentre::with_kernel(c.view(), kernel);
                let mut labels = Vec::new();
                nc.assign(rows.view(), &mut labels);
                assert_eq!(labels, brute_force(&nc, rows.view()), "{kernel:?} k={k}");
                assert!(!labels.contains(&17), "the lower of two equal centres wins");
            }
        }
    }

    #[test]
    fn both_selections_keep_the_same_candidates() {
        // 64 centres take the registers-only AVX-512 path, 256 the general one.
        for k in [64, 256] {
            let c = random(k, 32, 5);
            let nc = NearestCentre::with_kernel(c.view(), Kernel::Portable);
            let rows = random(50, 32, 6);
            let mut scores = Vec::new();
            let (screened, stride) =
                nc.screen(rows.view(), &mut scores, &mut Vec::new(), &mut Vec::new());
            let (mut a, mut b) = (vec![0u32; k + LANES], vec![0u32; k + LANES]);
            let mut several = 0;
            for (x, s) in rows.outer_iter().zip(screened.chunks_exact(stride)) {
                let xn = x.dot(&x).sqrt();
                // Widened bounds give several candidates per row.
                let alpha: Vec<f32> = nc.alpha.iter().map(|v| v * 1e4).collect();
                let n = select_body(&s[..k], &nc.norms_sq, &alpha, &nc.beta, xn, &mut a);
                let m = select(&s[..k], &nc.norms_sq, &alpha, &nc.beta, xn, &mut b);
                assert_eq!(a[..n], b[..m]);
                assert!(n >= 1);
                several += usize::from(n > 1);
            }
            assert!(several > 10, "{several} rows with several candidates");
        }
    }

    #[test]
    fn screens_give_the_exact_squared_norms() {
        for d in [37, 128] {
            let rows = random(40, d, 8);
            for kernel in [Kernel::Portable, Kernel::Amx] {
                let nc = NearestCentre::with_kernel(random(20, d, 7).view(), kernel);
                let mut norms = Vec::new();
                nc.screen(rows.view(), &mut Vec::new(), &mut Vec::new(), &mut norms);
                for (x, n) in rows.outer_iter().zip(&norms) {
                    let x = x.to_vec();
                    assert_eq!(n.to_bits(), exact_dot(&x, &x).to_bits(), "{kernel:?} d={d}");
                }
            }
        }
    }

    #[test]
    fn amx_is_used_where_the_processor_has_it() {
        let nc = NearestCentre::new(random(8, 16, 3).view());
        assert_eq!(nc.kernel() == Kernel::Amx, amx_available());
        let nc = NearestCentre::with_kernel(random(8, 16, 3).view(), Kernel::Portable);
        assert_eq!(nc.kernel(), Kernel::Portable);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        #[test]
        fn both_screens_give_the_exact_labels(
            n in 1usize..80, d in 1usize..70, k in 1usize..50, seed in 0u64..1000,
            scale in prop_oneof![Just(1e-3f32), Just(1.0f32), Just(1e3f32)],
        ) {
            let c = random(k, d, seed) * scale;
            let mut rows = random(n, d, seed + 1) * scale;
            // Some rows are centres themselves, the closest possible ties.
            for i in (0..n).step_by(5) {
                let src = c.row(i % k).to_owned();
                rows.row_mut(i).assign(&src);
            }
            for kernel in [Kernel::Portable, Kernel::Amx] {
                let nc = NearestCentre::with_kernel(c.view(), kernel);
                let mut labels = Vec::new();
                nc.assign(rows.view(), &mut labels);
                prop_assert_eq!(&labels, &brute_force(&nc, rows.view()));
            }
        }
    }
}
