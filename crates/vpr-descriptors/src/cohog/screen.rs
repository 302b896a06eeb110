//! CoHOG's pair score fast and exact: the products of query and reference regions are screened
//! on Intel AMX tiles in split bfloat16, and each query region's maximum is taken again in f32
//! over only the reference regions the screen's error bound cannot rule out, so the score is
//! [`super::match_pair`]'s to the bit.
//!
//! The screen. Each value `x` is split into two bfloat16 parts, `x_h = bf16(x)` and
//! `x_l = bf16(x − x_h)` (`x − x_h` is exact in f32), and one AMX product over 96 values,
//! `[q_h | q_h | q_l] · [r_h | r_l | r_h]`, gives `q_h·r_h + q_h·r_l + q_l·r_h`: three
//! passes of bfloat16 for about sixteen bits of each factor (one pass, eight bits, leaves so
//! many regions within its bound of the maximum that re-checking them costs more than the two
//! passes more; see `docs/benchmarks.md`). With `|x − x_h| ≤ 2⁻⁸|x|`, `|x_l| ≤ 2⁻⁸(1 + 2⁻⁸)|x|` and
//! `|x − x_h − x_l| ≤ 2⁻¹⁶|x|`, the terms left out (`q_l r_l` and the parts below both
//! splits) come to at most `3.1·2⁻¹⁶|q_t||r_t|` each; AMX multiplies bfloat16 pairs exactly
//! and accumulates in f32, within `γ₉₆ = 96·2⁻²⁴/(1 − 96·2⁻²⁴)` of the sum of the (at most
//! `1.02|q_t||r_t|`) products, and flushes subnormals (under `1e-30` for tame values, see
//! `is_tame`). By Cauchy–Schwarz the screened `s_ij` is within `A‖q_i‖‖r_j‖` of the true
//! product `t_ij`, `A = 3.2·2⁻¹⁶ + 1.02γ₉₆`.
//!
//! Why it is exact. `match_pair` takes, for each query region `i`, the maximum over `j` of the
//! f32 product `e_ij` its matrix product computes (the `gemm` crate sums the 32 terms by fused
//! multiply-adds in order, from zero, for every block of more than [`EXACT_ROWS`] query rows;
//! the property tests check it bit for bit), then the mean of those maxima in f64; and
//! `|e_ij − t_ij| ≤ γ₃₂‖q_i‖‖r_j‖`. With `B_i = (A + γ₃₂)‖q_i‖·max_j‖r_j‖` (widened by a
//! tenth for the rounding of the bound itself), the maximiser `j*` of `e_i·` has
//! `s_ij* ≥ e_ij* − B_i ≥ e_ik − B_i ≥ s_ik − 2B_i` for every `k`: it is among the `j` with
//! `s_ij ≥ maxₖ s_ik − 2B_i`, and their `e_ij`, computed as `gemm` computes them, have the same
//! maximum. The row maxima, and so their mean summed row after row in the same order, are
//! `match_pair`'s.
//!
//! The scan. The kernel keeps each 32 × 32 block of products and takes its row maxima while
//! the block is still in the first-level cache; a row's screened maximum is the largest of its
//! blocks', and only the blocks whose maximum reaches the row's threshold are read again for
//! the regions to re-check (usually one or two of the 31 at 961 regions).
//!
//! Only on x86-64 Linux with AMX-BF16 (and the kernel's permission, and unless `VPR_SIMD=scalar`
//! forces the plain paths); elsewhere, and for values the bounds do not cover (`is_tame`:
//! finite, below 1e6, and zero or at least 1e-15), the exact matrix product runs as before.

// Without AMX the screen's buffers and split are built but never read.
#![cfg_attr(
    not(all(target_arch = "x86_64", target_os = "linux")),
    allow(dead_code, unused_variables)
)]

use ndarray::{ArrayView2, s};

use crate::matching::dot_products;

/// Query rows scored together: as [`super::match_pair`] blocks them (the bits of its products
/// depend on the block's shape).
const TILE: usize = 128;

/// Blocks of at most this many query rows go through the exact matrix product, whose small
/// shapes `gemm` sums in another order.
pub const EXACT_ROWS: usize = 8;

/// Whether the screen's bound covers `v`: finite and below `1e6` (bfloat16 would round larger
/// values to infinity, and the subnormal term of the bound assumes them smaller), and zero or
/// at least `1e-15` (so that squared norms, summed in f32, neither underflow nor lose the
/// relative accuracy the bound's tenth of slack allows, and no split part is subnormal
/// unless its value is negligible beside the row's norm).
fn is_tame(v: f32) -> bool {
    let a = v.abs();
    a < 1e6 && (a == 0.0 || a >= 1e-15)
}

/// Which kernel scores a pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// The f32 matrix product of every query region with every reference region.
    Exact,
    /// The AMX screen with the exact re-check of the maxima it cannot decide.
    Amx,
}

/// A reference's regions prepared for [`match_prepared`]: their AMX tiles, when the screen can
/// be used, and their largest norm.
pub struct PreparedRegions<'a> {
    regions: ArrayView2<'a, f32>,
    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    tiles: Option<crate::nearest::amx::Tiles>,
    /// `maxⱼ ‖r_j‖`, summed as [`crate::nearest::exact_dot`] sums.
    max_norm: f32,
}

/// Values of one factor's split in a screened product.
const SPLIT: usize = 3 * super::REGION_DIM;

/// `x` split as the module docs say: its bfloat16 rounding and the rounding of the rest, both
/// as f32 (which bfloat16 holds exactly).
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn split(x: f32) -> (f32, f32) {
    let widen = |b: u16| f32::from_bits(u32::from(b) << 16);
    let high = widen(crate::nearest::amx::bf16(x));
    (high, widen(crate::nearest::amx::bf16(x - high)))
}

/// Rows of 32 values as the screen's 96: `[h | h | l]` for queries, `[h | l | h]` for
/// references, into `out` (rows × 96).
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn expand(rows: ArrayView2<'_, f32>, query: bool, out: &mut Vec<f32>) {
    const D: usize = super::REGION_DIM;
    out.clear();
    out.resize(rows.nrows() * SPLIT, 0.0);
    for (row, dst) in rows.outer_iter().zip(out.chunks_exact_mut(SPLIT)) {
        for (t, &x) in row.iter().enumerate() {
            let (high, low) = split(x);
            dst[t] = high;
            dst[D + t] = if query { high } else { low };
            dst[2 * D + t] = if query { low } else { high };
        }
    }
}

impl std::fmt::Debug for PreparedRegions<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PreparedRegions")
            .field("regions", &self.regions.dim())
            .field("kernel", &self.kernel())
            .finish_non_exhaustive()
    }
}

impl<'a> PreparedRegions<'a> {
    /// Prepares a reference's regions (`R × 32`, standard layout) for the fastest kernel here.
    pub fn new(regions: ArrayView2<'a, f32>) -> Self {
        Self::with_kernel(regions, Kernel::Amx)
    }

    /// Prepares them for `kernel`, or for the exact one where the screen cannot run.
    pub fn with_kernel(regions: ArrayView2<'a, f32>, kernel: Kernel) -> Self {
        let max_norm = regions
            .outer_iter()
            .map(|r| {
                let r = r.to_slice().unwrap_or_default();
                crate::nearest::exact_dot(r, r).sqrt()
            })
            .fold(0.0f32, f32::max);
        let usable = kernel == Kernel::Amx
            && regions.is_standard_layout()
            && regions.ncols() == super::REGION_DIM
            && regions.iter().all(|&v| is_tame(v));
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        let tiles = (usable && crate::nearest::amx_available()).then(|| {
            let mut expanded = Vec::new();
            expand(regions, false, &mut expanded);
            let expanded = ArrayView2::from_shape((regions.nrows(), SPLIT), &expanded)
                .expect("the expansion holds 96 values a region");
            crate::nearest::amx::Tiles::new(expanded)
        });
        PreparedRegions {
            regions,
            #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
            tiles,
            max_norm,
        }
    }

    /// The kernel [`match_prepared`] uses for these regions.
    pub fn kernel(&self) -> Kernel {
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        if self.tiles.is_some() {
            return Kernel::Amx;
        }
        Kernel::Exact
    }

    /// The regions.
    pub fn regions(&self) -> ArrayView2<'a, f32> {
        self.regions
    }
}

/// A query's good regions prepared for [`match_prepared`]: split for the screen once, for
/// every reference it is matched against.
#[derive(Debug)]
pub struct PreparedQuery<'a> {
    good: ArrayView2<'a, f32>,
    /// Whether the screen may score it (standard layout of 32 values a row, all finite).
    tame: bool,
    /// Whether the bound covers each row ([`is_tame`] values only); the maxima of the others are
    /// re-checked over every reference region.
    row_tame: Vec<bool>,
    /// Its rows split for the screen (`g × 96`, see the module docs) in bfloat16, padded to a
    /// multiple of 32 rows, from `bf16_at` (64-byte aligned), when tame and AMX is here.
    bf16: Vec<u16>,
    bf16_at: usize,
    /// `‖q_i‖`, each summed as [`crate::nearest::exact_dot`] sums.
    norms: Vec<f32>,
}

impl<'a> PreparedQuery<'a> {
    /// Prepares the query's good regions (`g × 32`, see [`super::good_regions`]).
    pub fn new(good: ArrayView2<'a, f32>) -> Self {
        let tame = good.is_standard_layout()
            && good.ncols() == super::REGION_DIM
            && good.iter().all(|v| v.is_finite());
        let row_tame = good
            .outer_iter()
            .map(|row| row.iter().all(|&v| is_tame(v)))
            .collect();
        let mut bf16 = Vec::new();
        let mut bf16_at = 0;
        let mut norms = Vec::new();
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        if tame && crate::nearest::amx_available() {
            let mut expanded = Vec::new();
            expand(good, true, &mut expanded);
            let expanded = ArrayView2::from_shape((good.nrows(), SPLIT), &expanded)
                .expect("the expansion holds 96 values a row");
            let rows = crate::nearest::amx::rows_bf16(expanded, SPLIT, &mut bf16, &mut norms);
            bf16_at = (rows.as_ptr() as usize - bf16.as_ptr() as usize) / 2;
            norms.clear();
            norms.extend(good.outer_iter().map(|q| {
                let q = q.to_slice().expect("standard layout");
                crate::nearest::exact_dot(q, q).sqrt()
            }));
        }
        PreparedQuery {
            good,
            tame,
            row_tame,
            bf16,
            bf16_at,
            norms,
        }
    }

    /// The good regions.
    pub fn good(&self) -> ArrayView2<'a, f32> {
        self.good
    }
}

/// Whether `gemm` sums a block of `m` query rows against `n` reference regions by fused
/// multiply-adds in order (its main kernel), as the screen's re-check does: not for products
/// of one row or column, nor for small ones (up to 256 values, measured with `gemm` 0.19 and
/// kept by the property tests), which it computes otherwise. Twice that margin is kept.
fn screens(m: usize, n: usize) -> bool {
    m > EXACT_ROWS && n >= 16 && m * n > 512
}

/// Reusable buffers of [`match_prepared`].
#[derive(Debug, Default)]
pub struct Scratch {
    /// Screened products of a block, 32 × 32 at a time.
    scores: Vec<f32>,
    /// Each 32 × 32 block's row maxima.
    maxima: Vec<f32>,
    /// Twice each row's bound (the slack below its screened maximum).
    slack: Vec<f32>,
    /// The block's undecided pairs: the row, and the reference region.
    pair_rows: Vec<u32>,
    pair_refs: Vec<u32>,
    /// Each row's maximum over its undecided pairs.
    best: Vec<f32>,
}

/// [`super::match_pair`] of a prepared query against a prepared reference, to the bit, by
/// the screen where both allow it (else by the exact product).
pub fn match_prepared(
    query: &PreparedQuery<'_>,
    reference: &PreparedRegions<'_>,
    scratch: &mut Scratch,
) -> f32 {
    let (good, regions) = (query.good, reference.regions);
    let g = good.nrows();
    if g == 0 || regions.nrows() == 0 {
        return 0.0;
    }
    let screened = reference.kernel() == Kernel::Amx && query.tame && query.norms.len() == g;
    let mut total = 0f64;
    for start in (0..g).step_by(TILE) {
        let end = (start + TILE).min(g);
        let tile = good.slice(s![start..end, ..]);
        if !screened || !screens(tile.nrows(), regions.nrows()) {
            for row in dot_products(tile, regions).outer_iter() {
                total += f64::from(super::row_max(row.as_slice().expect("standard layout")));
            }
            continue;
        }
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        {
            screened_block(query, start..end, reference, scratch, &mut total);
        }
    }
    (total / g as f64) as f32
}

/// Adds to `total`, row after row, the row maxima of the query's rows `rows` (a block that
/// [`screens`]) by the screen and the exact re-check of the undecided pairs.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn screened_block(
    query: &PreparedQuery<'_>,
    rows: std::ops::Range<usize>,
    reference: &PreparedRegions<'_>,
    scratch: &mut Scratch,
    total: &mut f64,
) {
    let tiles = reference.tiles.as_ref().expect("the screen has tiles");
    let n_refs = reference.regions.nrows();
    let m = rows.len();
    let Scratch {
        scores,
        maxima,
        slack,
        pair_rows,
        pair_refs,
        best,
    } = scratch;
    let block = &query.bf16[query.bf16_at + rows.start * SPLIT..];
    let (scores, maxima, nb) = tiles.block_maxima_bf16(block, m, n_refs, scores, maxima);
    let u = 2f32.powi(-24);
    let gamma = |n: f32| n * u / (1.0 - n * u);
    let screen = 3.2 * 2f32.powi(-16) + 1.02 * gamma(96.0);
    let eta = 1.1 * (screen + gamma(32.0));
    pair_rows.clear();
    pair_refs.clear();
    slack.clear();
    slack.resize(m.div_ceil(32) * 32, 0.0);
    let mut tame = [0u16; TILE / 16];
    for i in 0..m {
        if query.row_tame[rows.start + i] {
            let bound = eta * query.norms[rows.start + i] * reference.max_norm + 1e-30;
            slack[i] = 2.0 * bound;
            tame[i / 16] |= 1 << (i % 16);
        } else {
            // Outside the bound: every region is a candidate.
            pair_refs.extend(0..n_refs as u32);
            pair_rows.extend(std::iter::repeat_n(i as u32, n_refs));
        }
    }
    for (group, &rows_kept) in tame.iter().enumerate().take(m.div_ceil(16)) {
        // SAFETY: the screen exists only where AMX does, which implies AVX-512F; the group's
        // 16 rows are inside the blocks `block_maxima_bf16` returned and inside `slack`.
        #[allow(unsafe_code)]
        unsafe {
            undecided_avx512(
                Blocks {
                    scores,
                    maxima,
                    nb,
                    n_refs,
                },
                group,
                rows_kept,
                &slack[16 * group..16 * group + 16],
                pair_rows,
                pair_refs,
            )
        };
    }
    best.clear();
    best.resize(m, f32::NEG_INFINITY);
    let good = query.good.slice(s![rows.clone(), ..]);
    let good = good.as_slice().expect("standard layout");
    let refs = reference
        .regions
        .as_slice()
        .expect("prepared regions are in standard layout");
    // SAFETY: as above; every pair names a row of `good` and a region of `refs`.
    #[allow(unsafe_code)]
    unsafe {
        exact_max_avx512(good, refs, pair_rows, pair_refs, best)
    };
    // Row after row into the running total, as `match_pair` adds them.
    for &b in best.iter() {
        *total += f64::from(b);
    }
}

/// A block's screened products as [`crate::nearest::amx::Tiles::block_maxima_bf16`] lays them
/// out.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[derive(Clone, Copy)]
struct Blocks<'a> {
    scores: &'a [f32],
    maxima: &'a [f32],
    /// Blocks of 32 reference regions.
    nb: usize,
    /// Reference regions (the rest of the last block is padding).
    n_refs: usize,
}

/// For the 16 rows of `group` whose bits `rows_kept` sets, the reference regions `j` whose
/// screened product is at least the row's screened maximum less its `slack`, appended to
/// `refs` with the row beside each in `rows`. The maxima of 32 regions at a time come from
/// the kernel, so only blocks holding a kept region are read.
///
/// # Safety
/// The processor must have AVX-512F; the group's rows are inside `blocks`, `slack` holds 16
/// values.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[allow(unsafe_code)]
#[target_feature(enable = "avx512f")]
unsafe fn undecided_avx512(
    blocks: Blocks<'_>,
    group: usize,
    rows_kept: u16,
    slack: &[f32],
    rows: &mut Vec<u32>,
    refs: &mut Vec<u32>,
) {
    use std::arch::x86_64::*;
    if rows_kept == 0 {
        return;
    }
    let Blocks {
        scores,
        maxima,
        nb,
        n_refs,
    } = blocks;
    let (row_block, half) = (group / 2, group % 2);
    let maxima_at = |b: usize| (row_block * nb + b) * 32 + 16 * half;
    assert!(maxima_at(nb - 1) + 16 <= maxima.len() && slack.len() == 16);
    assert!((row_block * nb + nb) * 1024 <= scores.len());
    // SAFETY (every load below): the offsets stay inside `maxima`, `slack` and `scores`, as
    // the assertions above check.
    let mut top = _mm512_set1_ps(f32::NEG_INFINITY);
    for b in 0..nb {
        top = _mm512_max_ps(top, unsafe {
            _mm512_loadu_ps(maxima.as_ptr().add(maxima_at(b)))
        });
    }
    let threshold = _mm512_sub_ps(top, unsafe { _mm512_loadu_ps(slack.as_ptr()) });
    let mut thresholds = [0f32; 16];
    unsafe { _mm512_storeu_ps(thresholds.as_mut_ptr(), threshold) };
    let lanes = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    for b in 0..nb {
        let block_max = unsafe { _mm512_loadu_ps(maxima.as_ptr().add(maxima_at(b))) };
        let mut hit = _mm512_mask_cmp_ps_mask::<_CMP_GE_OQ>(rows_kept, block_max, threshold);
        while hit != 0 {
            let r = hit.trailing_zeros() as usize;
            hit &= hit - 1;
            let line = (row_block * nb + b) * 1024 + (16 * half + r) * 32;
            let at_least = _mm512_set1_ps(thresholds[r]);
            for part in 0..2 {
                let first = 32 * b + 16 * part;
                let valid = crate::lanes::tail_mask(n_refs.saturating_sub(first));
                let v = unsafe { _mm512_loadu_ps(scores.as_ptr().add(line + 16 * part)) };
                let keep = _mm512_mask_cmp_ps_mask::<_CMP_GE_OQ>(valid, v, at_least);
                if keep == 0 {
                    continue;
                }
                let at = _mm512_add_epi32(lanes, _mm512_set1_epi32(first as i32));
                let kept = keep.count_ones() as usize;
                refs.reserve(16);
                // SAFETY: the store writes `kept` ≤ 16 indices past the end, inside the room
                // just reserved, and the length then counts exactly the indices written.
                unsafe {
                    _mm512_mask_compressstoreu_epi32(
                        refs.as_mut_ptr().add(refs.len()).cast(),
                        keep,
                        at,
                    );
                    refs.set_len(refs.len() + kept);
                }
                rows.extend(std::iter::repeat_n((16 * group + r) as u32, kept));
            }
        }
    }
}

/// For every pair `(rows[p], refs[p])`, `good_i · r_j` summed as `gemm` sums it (fused
/// multiply-adds over the 32 values in order, from zero), and each row's largest into `best`.
/// Sixteen pairs at a time, each lane one pair's chain over gathered values.
///
/// # Safety
/// The processor must have AVX-512F; `good` and `refs` hold 32 values a region, every pair
/// names one of each, and `best` has a slot for every row.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[allow(unsafe_code)]
#[target_feature(enable = "avx512f")]
unsafe fn exact_max_avx512(
    good: &[f32],
    refs: &[f32],
    rows: &[u32],
    regions: &[u32],
    best: &mut [f32],
) {
    use std::arch::x86_64::*;
    debug_assert!(rows.iter().all(|&i| (i as usize + 1) * 32 <= good.len()));
    debug_assert!(regions.iter().all(|&j| (j as usize + 1) * 32 <= refs.len()));
    let mut values = [0f32; 16];
    for (chunk_rows, chunk_refs) in rows.chunks(16).zip(regions.chunks(16)) {
        let mask = crate::lanes::tail_mask(chunk_rows.len());
        // SAFETY: the mask covers only the chunk's pairs; every gathered index is a value of
        // a named row or region, inside `good` or `refs`.
        unsafe {
            let qi =
                _mm512_slli_epi32::<5>(_mm512_maskz_loadu_epi32(mask, chunk_rows.as_ptr().cast()));
            let rj =
                _mm512_slli_epi32::<5>(_mm512_maskz_loadu_epi32(mask, chunk_refs.as_ptr().cast()));
            let zero = _mm512_setzero_ps();
            let mut acc = zero;
            for t in 0..32 {
                let q = _mm512_mask_i32gather_ps::<4>(zero, mask, qi, good.as_ptr().add(t));
                let r = _mm512_mask_i32gather_ps::<4>(zero, mask, rj, refs.as_ptr().add(t));
                acc = _mm512_fmadd_ps(q, r, acc);
            }
            _mm512_storeu_ps(values.as_mut_ptr(), acc);
        }
        for (&i, &v) in chunk_rows.iter().zip(&values) {
            let b = &mut best[i as usize];
            if v > *b {
                *b = v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cohog::{REGION_DIM, match_pair};
    use ndarray::Array2;
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `n` regions as CoHOG makes them: non-negative, L2-normalised, some all zero (flat
    /// regions); with `tiny`, also rows of subnormal values and rows of values near 1e-23,
    /// which the screen's bound does not cover.
    fn regions_with(n: usize, seed: u64, tiny: bool) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Array2::<f32>::zeros((n, REGION_DIM));
        for mut row in out.outer_iter_mut() {
            match rng.random_range(0..10) {
                0 => continue,
                // Left as they are, not normalised.
                1 if tiny => {
                    row.iter_mut()
                        .for_each(|v| *v = rng.random::<f32>() * 1e-39);
                    continue;
                }
                2 if tiny => {
                    row.iter_mut()
                        .for_each(|v| *v = rng.random::<f32>() * 1e-23);
                    continue;
                }
                _ => row
                    .iter_mut()
                    .for_each(|v| *v = rng.random::<f32>().powi(3)),
            }
            let norm = row.dot(&row).sqrt();
            if norm > 1e-30 {
                row.mapv_inplace(|v| v / norm);
            }
        }
        out
    }

    /// [`regions_with`] without the tiny rows (for references: one such row sends the whole
    /// reference to the exact product).
    fn regions(n: usize, seed: u64) -> Array2<f32> {
        regions_with(n, seed, false)
    }

    /// Near ties, the screen's hard case: reference regions that are the query's regions with
    /// one value nudged by a few units in the last place.
    fn near_copies(query: &Array2<f32>, n: usize, seed: u64) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Array2::<f32>::zeros((n, REGION_DIM));
        for mut row in out.outer_iter_mut() {
            row.assign(&query.row(rng.random_range(0..query.nrows())));
            let at = rng.random_range(0..REGION_DIM);
            row[at] = f32::from_bits(row[at].to_bits().wrapping_add(rng.random_range(0..4)));
        }
        out
    }

    fn same_bits(good: &Array2<f32>, reference: &Array2<f32>) {
        let exact = match_pair(good.view(), reference.view());
        let mut scratch = Scratch::default();
        for kernel in [Kernel::Exact, Kernel::Amx] {
            let prepared = PreparedRegions::with_kernel(reference.view(), kernel);
            let fast = match_prepared(&PreparedQuery::new(good.view()), &prepared, &mut scratch);
            assert_eq!(
                fast.to_bits(),
                exact.to_bits(),
                "{kernel:?} ({:?} here): {fast} vs {exact} for {} x {}",
                prepared.kernel(),
                good.nrows(),
                reference.nrows()
            );
        }
    }

    #[test]
    fn the_screen_runs_where_the_processor_has_amx() {
        let r = regions(49, 1);
        let prepared = PreparedRegions::new(r.view());
        assert_eq!(
            prepared.kernel() == Kernel::Amx,
            crate::nearest::amx_available()
        );
        assert_eq!(
            PreparedRegions::with_kernel(r.view(), Kernel::Exact).kernel(),
            Kernel::Exact
        );
    }

    #[test]
    fn the_full_grid_scores_as_the_exact_product() {
        // 961 regions (CoHOG at 512): eight blocks of 128 query rows and one of 65.
        let q = regions(961, 2);
        same_bits(&q, &regions(961, 3));
        same_bits(&q, &near_copies(&q, 961, 4));
        // A last block of a few rows goes through the exact product.
        same_bits(&regions(130, 5), &regions(961, 6));
    }

    #[test]
    fn a_reference_with_tiny_values_takes_the_exact_product() {
        let r = regions_with(200, 9, true);
        assert!(r.iter().any(|&v| v != 0.0 && !is_tame(v)));
        assert_eq!(PreparedRegions::new(r.view()).kernel(), Kernel::Exact);
        same_bits(&regions_with(100, 10, true), &r);
    }

    #[test]
    fn values_too_large_for_the_bounds_take_the_exact_product() {
        let mut r = regions(49, 7);
        r[[3, 5]] = 2e6;
        let prepared = PreparedRegions::new(r.view());
        assert_eq!(prepared.kernel(), Kernel::Exact);
        same_bits(&regions(49, 8), &r);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn screened_scores_are_the_exact_ones_to_the_bit(
            g in 0usize..300,
            n_refs in 1usize..100,
            seed in any::<u64>(),
            ties in any::<bool>(),
        ) {
            // Queries with rows outside the bound: those rows are re-checked in full.
            let good = regions_with(g, seed, true);
            let reference = if ties && g > 0 {
                near_copies(&good, n_refs, seed ^ 1)
            } else {
                regions(n_refs, seed ^ 1)
            };
            same_bits(&good, &reference);
        }
    }
}
