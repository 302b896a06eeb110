//! CoHOG's HOG stage, VPR-Bench's `Hog_feature/hog.pyx` (`initialize` + `extract`): gamma
//! `sqrt(img / max) · 255`, 5×5 Sobel in float64, magnitude `|0.5·gx + 0.5·gy|`, angle by
//! OpenCV's `fastAtan2`, 8 orientation bins over 360° with linear vote splitting into 16×16
//! cells, and 2×2-cell blocks at a one-cell stride, each L2-normalised.
//!
//! Every step reproduces the original's arithmetic, because bin assignment is discontinuous at
//! 360° (an angle of exactly 360 votes into bin 7, one just below into bin 0): a gradient that is
//! `-1e-14` instead of `0` moves a whole vote.
//! * Sobel is OpenCV's separable `FilterEngine` in double: the row pass sums taps left to right
//!   (`s = k₀·S₀; s += kᵢ·Sᵢ`), and OpenCV's AVX2 build contracts those into fused multiply-adds
//!   (only the `6·S` tap of the smoothing kernel is affected, the others are exact); the column
//!   pass is `SymmColumnFilter`: `6·R₀ + 4·(R₁+R₋₁) + (R₂+R₋₂)` or `2·(R₁−R₋₁) + (R₂−R₋₂)`.
//!   Borders are `BORDER_REFLECT_101`.
//! * The votes follow the Cython types: C `float` strength, angle, `mod = angle % 45` and
//!   `mod / 45`; the high vote `strength · (mod/45)` in float, the low vote
//!   `strength · (1.0 − mod/45)` in double (Cython writes the literal `1` as `1.0`); both added
//!   in pixel order into float64 cells. `angle_unit = 360/8` is C int division (45).
//! * The block norm is `sqrt(Σ v²)` in double, stored in a `cdef float`, then divides in double.

use super::opencv::fast_atan2_deg;
use super::{BINS, CELL};

/// Writes the `(n−1)²` blocks × 32 values of the HOG of a row-major 8-bit `size`×`size` image
/// into `out`, where `n = size / 16` (integer division, as hog.pyx: pixels past the last whole
/// cell are ignored).
pub fn hog_blocks(gray: &[u8], size: usize, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if crate::simd::detected!("avx2", "fma") {
            // SAFETY: the CPU supports the features `hog_blocks_fma` is compiled for.
            #[allow(unsafe_code)]
            unsafe {
                hog_blocks_fma(gray, size, out)
            };
            return;
        }
    }
    hog_blocks_impl(gray, size, out);
}

/// [`hog_blocks_impl`] compiled with hardware FMA (same results: `mul_add` is always fused).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn hog_blocks_fma(gray: &[u8], size: usize, out: &mut [f32]) {
    hog_blocks_impl(gray, size, out)
}

#[inline(always)]
fn reflect101(i: i64, n: usize) -> usize {
    let n = n as i64;
    let mut i = i;
    // A working size is at least 32 pixels, so one reflection suffices for a 2-pixel border.
    if i < 0 {
        i = -i;
    }
    if i >= n {
        i = 2 * n - 2 - i;
    }
    i as usize
}

/// The row pass of both Sobel kernels on source row `y`: derivative `[-1,-2,0,2,1]` into `d`
/// and smoothing `[1,4,6,4,1]` into `s`.
#[inline(always)]
fn row_pass(src: &[f64], size: usize, d: &mut [f64], s: &mut [f64]) {
    let at = |x: i64| src[reflect101(x, size)];
    let mut one = |x: usize, p: [f64; 5]| {
        let mut dv = -p[0];
        dv += -2.0 * p[1];
        dv += 0.0 * p[2];
        dv += 2.0 * p[3];
        dv += p[4];
        d[x] = dv;
        let mut sv = p[0];
        sv += 4.0 * p[1];
        sv = 6.0f64.mul_add(p[2], sv);
        sv += 4.0 * p[3];
        sv += p[4];
        s[x] = sv;
    };
    for x in 0..2.min(size) {
        let xi = x as i64;
        one(x, [at(xi - 2), at(xi - 1), at(xi), at(xi + 1), at(xi + 2)]);
    }
    for x in 2..size.saturating_sub(2) {
        one(x, [src[x - 2], src[x - 1], src[x], src[x + 1], src[x + 2]]);
    }
    for x in size.saturating_sub(2).max(2)..size {
        let xi = x as i64;
        one(x, [at(xi - 2), at(xi - 1), at(xi), at(xi + 1), at(xi + 2)]);
    }
}

#[inline(always)]
fn hog_blocks_impl(gray: &[u8], size: usize, out: &mut [f32]) {
    let max = gray.iter().copied().max().unwrap_or(0);
    // `np.sqrt(img / float(np.max(img))) * 255`; a black image (0/0 = NaN in the original) is
    // defined here as all zeros.
    let lut: Vec<f64> = (0..256)
        .map(|p| {
            if max == 0 {
                0.0
            } else {
                (p as f64 / f64::from(max)).sqrt() * 255.0
            }
        })
        .collect();
    let img: Vec<f64> = gray.iter().map(|&p| lut[p as usize]).collect();

    let n = size / CELL;
    let mut cells = vec![0f64; n * n * BINS];
    // Ring of the row-pass outputs of source rows y-2..=y+2 (slot = row mod 5).
    let mut rd = vec![0f64; 5 * size];
    let mut rs = vec![0f64; 5 * size];
    let mut filled = [i64::MIN; 5];
    let mut ensure = |r: i64, rd: &mut [f64], rs: &mut [f64]| {
        let slot = r.rem_euclid(5) as usize;
        if filled[slot] != r {
            let sr = reflect101(r, size);
            let (d, s) = (
                &mut rd[slot * size..(slot + 1) * size],
                &mut rs[slot * size..(slot + 1) * size],
            );
            row_pass(&img[sr * size..(sr + 1) * size], size, d, s);
            filled[slot] = r;
        }
        slot
    };
    for y in 0..n * CELL {
        let yi = y as i64;
        let slots = [
            ensure(yi - 2, &mut rd, &mut rs),
            ensure(yi - 1, &mut rd, &mut rs),
            ensure(yi, &mut rd, &mut rs),
            ensure(yi + 1, &mut rd, &mut rs),
            ensure(yi + 2, &mut rd, &mut rs),
        ];
        fn row(buf: &[f64], slots: [usize; 5], k: usize, size: usize, len: usize) -> &[f64] {
            &buf[slots[k] * size..slots[k] * size + len]
        }
        let len = n * CELL;
        let row = |buf, k| row(buf, slots, k, size, len);
        let (dm2, dm1, d0, dp1, dp2) = (
            row(&rd, 0),
            row(&rd, 1),
            row(&rd, 2),
            row(&rd, 3),
            row(&rd, 4),
        );
        let (sm2, sm1, sp1, sp2) = (row(&rs, 0), row(&rs, 1), row(&rs, 3), row(&rs, 4));
        let cell_row = &mut cells[(y / CELL) * n * BINS..(y / CELL + 1) * n * BINS];
        for x in 0..n * CELL {
            let mut gx = 6.0 * d0[x] + 0.0;
            gx += 4.0 * (dp1[x] + dm1[x]);
            gx += dp2[x] + dm2[x];
            let mut gy = 0.0 + 2.0 * (sp1[x] - sm1[x]);
            gy += sp2[x] - sm2[x];
            // cv2.addWeighted(gx, 0.5, gy, 0.5, 0), then abs(); hog.pyx reads it as a float.
            let strength = (gx * 0.5 + gy * 0.5 + 0.0).abs() as f32;
            // cv2.phase on float64 casts to float32 and runs fastAtan2.
            let angle = fast_atan2_deg(gy as f32, gx as f32);
            // get_closest_bins: idx = int(angle / 45) in float; mod = fmodf(angle, 45), exact
            // (computed in double: angle - 45·floor(angle/45) is exactly representable).
            let idx = (angle / 45.0) as usize;
            let a = f64::from(angle);
            let m = (a - 45.0 * (a / 45.0).floor()) as f32;
            let (lo, hi) = if idx == BINS {
                (idx - 1, idx % BINS)
            } else {
                (idx, (idx + 1) % BINS)
            };
            let q = m / 45.0;
            let base = (x / CELL) * BINS;
            cell_row[base + lo] += f64::from(strength) * (1.0 - f64::from(q));
            cell_row[base + hi] += f64::from(strength * q);
        }
    }

    let nb = n.saturating_sub(1);
    for i in 0..nb {
        for j in 0..nb {
            let region = &mut out[(i * nb + j) * 4 * BINS..(i * nb + j + 1) * 4 * BINS];
            let parts = [(i, j), (i, j + 1), (i + 1, j), (i + 1, j + 1)];
            let mut v = [0f64; 4 * BINS];
            for (k, &(ci, cj)) in parts.iter().enumerate() {
                let c = (ci * n + cj) * BINS;
                v[k * BINS..(k + 1) * BINS].copy_from_slice(&cells[c..c + BINS]);
            }
            let mut sq = 0f64;
            for e in v {
                sq += e * e;
            }
            let norm = sq.sqrt() as f32;
            for (o, e) in region.iter_mut().zip(v) {
                *o = if norm != 0.0 {
                    (e / f64::from(norm)) as f32
                } else {
                    e as f32
                };
            }
        }
    }
}
