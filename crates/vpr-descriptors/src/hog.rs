//! HOG as in VPR-Bench (`VPR_Techniques/HOG_VPR.py`): the BGR image resized to a square
//! working resolution with `cv2.resize` (bilinear), then OpenCV's `HOGDescriptor` with one window
//! covering the image, 16×16 blocks at stride 8, one 16×16 cell per block, 9 unsigned bins;
//! similarity = cosine.
//!
//! The output reproduces OpenCV 4.x (`modules/objdetect/src/hog.cpp`, `imgproc/src/resize.cpp`):
//!
//! * **Input** as `cv2.imread(path)` would give it: BGR 8-bit; gray is replicated, alpha dropped,
//!   16-bit samples truncated to their high byte (libpng's `strip_16`), float samples scaled by
//!   255 and rounded.
//! * **Resize** with `INTER_LINEAR`'s fixed-point arithmetic for 8-bit images: pixel-centre
//!   source coordinates, 11-bit weights rounded to nearest, and the vertical pass of the SIMD
//!   kernel (`(((r0>>4)·β0)>>16 + ((r1>>4)·β1)>>16 + 2) >> 2`), so the working image is
//!   bit-exact with `cv2.resize`.
//! * **Gradient** `[-1 0 1]` in x and y with `BORDER_REFLECT_101` (so the outermost rows and
//!   columns have a zero derivative across the border); per pixel the channel with the largest
//!   magnitude wins (ties to the lowest channel, B, as OpenCV's SIMD path does); the angle is
//!   OpenCV's `fastAtan2` polynomial, folded to [0, π) and split bilinearly between the two
//!   nearest of 9 bin centres.
//! * **Voting** with OpenCV's per-pixel block weights: a Gaussian window of σ = (16+16)/8 = 4
//!   centred on pixel 8 of the block, times the "interpolation" tent OpenCV applies even when a
//!   block holds a single cell.
//! * **Normalisation** L2-Hys: `1/(‖h‖+0.9)`, clip at 0.2, `1/(‖h‖+1e-3)`.
//! * **Order** as `HOGDescriptor.compute`: blocks down the columns first (block x outer, block y
//!   inner), 9 bins each — `(size/8−1)²·9` values, 35 721 for the default 512.
//!
//! The kernel works on 8×8 "half cells": every pixel adds its two bin votes, weighted for the
//! four blocks that contain it, into its half cell's 4-lane accumulator, and each block's
//! histogram is the sum of the matching lanes of its four half cells. A flat image has no
//! gradient and gives the all-zero descriptor (OpenCV's value too); nothing produces NaN.

use image::DynamicImage;
use ndarray::ArrayViewMut1;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::technique::{MAX_SIDE, Technique};
use crate::{DescriptorError, Result};

/// Bumped whenever HOG's output changes, so cached descriptors are recomputed.
const VERSION: u32 = 1;

/// Block side in pixels (also the cell side: one cell per block).
const BLOCK: usize = 16;
/// Block stride in pixels; the side of a half cell.
const STRIDE: usize = 8;
/// Orientation bins over [0, π).
const BINS: usize = 9;
/// Bins plus one slot for the vote of bin 8's upper neighbour (bin 0), folded in afterwards.
const SLOTS: usize = BINS + 1;

/// HOG parameters as written in a manifest, not yet checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HogParams {
    /// Side of the square working resolution the image is resized to, which is also the HOG
    /// window (VPR-Bench: 512). A multiple of the block stride 8, at least the block side 16.
    pub size: u32,
}

impl Default for HogParams {
    fn default() -> Self {
        HogParams { size: 512 }
    }
}

/// A checked HOG technique.
#[derive(Debug, Clone, PartialEq)]
pub struct Hog {
    params: HogParams,
    /// OpenCV's per-pixel block weight (Gaussian window × cell tent), indexed by the pixel's
    /// position `ry*8 + rx` in its half cell, one lane per block containing it: lane
    /// `2*yq + xq` is for the block in which the half cell is the bottom (`yq` = 1) or top
    /// half and the right (`xq` = 1) or left half.
    weights: [[f32; 4]; STRIDE * STRIDE],
}

impl HogParams {
    /// Checks that the working resolution tiles into blocks.
    pub fn validate(self) -> Result<Hog> {
        let size = self.size;
        if size < BLOCK as u32 || !size.is_multiple_of(STRIDE as u32) || size > MAX_SIDE {
            return Err(DescriptorError::Param {
                technique: "hog",
                param: "size".into(),
                reason: format!(
                    "{size} must be a multiple of the block stride {STRIDE} between the block \
                     side {BLOCK} and {MAX_SIDE}"
                ),
            });
        }
        Ok(Hog {
            params: self,
            weights: block_weights(),
        })
    }
}

/// OpenCV's weight of the pixel at `(i, j)` (row, column) of a 16×16 single-cell block:
/// `HOGCache::init`'s `gradWeight * histWeights[0]`, computed in the same f32 steps.
fn opencv_block_weight(i: usize, j: usize) -> f32 {
    let sigma = (BLOCK + BLOCK) as f64 / 8.0; // getWinSigma() for winSigma = -1
    let sigma = sigma as f32;
    let scale = 1.0 / (sigma * sigma * 2.0);
    let half = BLOCK as f32 * 0.5;
    let d = |k: usize| {
        let t = k as f32 - half;
        t * t
    };
    let gauss = (-(d(i) + d(j)) * scale).exp();
    let tent = |k: usize| {
        let c = (k as f32 + 0.5) / BLOCK as f32 - 0.5;
        let ic = c.floor();
        let c = c - ic;
        // The only cell is 0: from cell -1 (ic = -1) the weight is `c`, from cell 0 it is `1 - c`.
        if ic == 0.0 { 1.0 - c } else { c }
    };
    gauss * (tent(j) * tent(i))
}

fn block_weights() -> [[f32; 4]; STRIDE * STRIDE] {
    let mut w = [[0.0; 4]; STRIDE * STRIDE];
    for ry in 0..STRIDE {
        for rx in 0..STRIDE {
            for yq in 0..2 {
                for xq in 0..2 {
                    w[ry * STRIDE + rx][2 * yq + xq] =
                        opencv_block_weight(ry + STRIDE * yq, rx + STRIDE * xq);
                }
            }
        }
    }
    w
}

/// An 8-bit image as separate planes in OpenCV's BGR order; a gray image keeps one plane (its
/// replicated BGR planes would give the same gradients).
struct Planes {
    width: usize,
    height: usize,
    planes: Vec<Vec<u8>>,
}

impl Planes {
    fn from_interleaved<T: Copy>(
        width: u32,
        height: u32,
        data: &[T],
        channels: usize,
        order: &[usize],
        to_u8: impl Fn(T) -> u8,
    ) -> Planes {
        let planes = order
            .iter()
            .map(|&c| data.chunks_exact(channels).map(|px| to_u8(px[c])).collect())
            .collect();
        Planes {
            width: width as usize,
            height: height as usize,
            planes,
        }
    }

    /// Packed RGB bytes as B, G and R planes (the common case, in one pass).
    fn from_rgb8(width: u32, height: u32, data: &[u8]) -> Planes {
        let n = data.len() / 3;
        let (mut b, mut g, mut r) = (vec![0u8; n], vec![0u8; n], vec![0u8; n]);
        deinterleave_rgb(data, &mut r, &mut g, &mut b);
        Planes {
            width: width as usize,
            height: height as usize,
            planes: vec![b, g, r],
        }
    }

    /// The image as `cv2.imread(path)` (`IMREAD_COLOR`) would give it.
    fn from_image(image: &DynamicImage) -> Planes {
        let (w, h) = (image.width(), image.height());
        let id = |v: u8| v;
        let high = |v: u16| (v >> 8) as u8;
        let float = |v: f32| (v * 255.0).round_ties_even().clamp(0.0, 255.0) as u8;
        const GRAY: &[usize] = &[0];
        const BGR: &[usize] = &[2, 1, 0];
        match image {
            DynamicImage::ImageLuma8(b) => Self::from_interleaved(w, h, b.as_raw(), 1, GRAY, id),
            DynamicImage::ImageLumaA8(b) => Self::from_interleaved(w, h, b.as_raw(), 2, GRAY, id),
            DynamicImage::ImageRgb8(b) => Self::from_rgb8(w, h, b.as_raw()),
            DynamicImage::ImageRgba8(b) => Self::from_interleaved(w, h, b.as_raw(), 4, BGR, id),
            DynamicImage::ImageLuma16(b) => Self::from_interleaved(w, h, b.as_raw(), 1, GRAY, high),
            DynamicImage::ImageLumaA16(b) => {
                Self::from_interleaved(w, h, b.as_raw(), 2, GRAY, high)
            }
            DynamicImage::ImageRgb16(b) => Self::from_interleaved(w, h, b.as_raw(), 3, BGR, high),
            DynamicImage::ImageRgba16(b) => Self::from_interleaved(w, h, b.as_raw(), 4, BGR, high),
            DynamicImage::ImageRgb32F(b) => Self::from_interleaved(w, h, b.as_raw(), 3, BGR, float),
            DynamicImage::ImageRgba32F(b) => {
                Self::from_interleaved(w, h, b.as_raw(), 4, BGR, float)
            }
            other => {
                let rgb = other.to_rgb8();
                Self::from_interleaved(w, h, rgb.as_raw(), 3, BGR, id)
            }
        }
    }
}

/// Splits packed RGB bytes into planes: sixteen pixels at a time by byte shuffles where the
/// CPU has SSSE3, the rest (and every pixel elsewhere) one at a time.
fn deinterleave_rgb(data: &[u8], r: &mut [u8], g: &mut [u8], b: &mut [u8]) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if crate::simd::detected!("ssse3") {
        // SAFETY: the CPU supports SSSE3, the only requirement of the function.
        #[allow(unsafe_code)]
        {
            done = unsafe { deinterleave_rgb_ssse3(data, r, g, b) };
        }
    }
    for (((px, r), g), b) in data[3 * done..]
        .chunks_exact(3)
        .zip(&mut r[done..])
        .zip(&mut g[done..])
        .zip(&mut b[done..])
    {
        (*r, *g, *b) = (px[0], px[1], px[2]);
    }
}

/// [`deinterleave_rgb`]'s shuffles: the pixels of whole groups of sixteen; returns how many.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "ssse3")]
fn deinterleave_rgb_ssse3(data: &[u8], r: &mut [u8], g: &mut [u8], b: &mut [u8]) -> usize {
    use std::arch::x86_64::{
        __m128i, _mm_loadu_si128, _mm_or_si128, _mm_shuffle_epi8, _mm_storeu_si128,
    };
    // For channel c, the mask that takes from each 16-byte third of a 48-byte group the bytes
    // 3k + c falling in it to output position k (-1, i.e. 0x80, gives zero).
    const fn mask(channel: usize, third: usize) -> [i8; 16] {
        let mut m = [-1i8; 16];
        let mut k = 0;
        while k < 16 {
            let at = 3 * k + channel;
            if at / 16 == third {
                m[k] = (at % 16) as i8;
            }
            k += 1;
        }
        m
    }
    const MASKS: [[[i8; 16]; 3]; 3] = {
        let mut all = [[[0i8; 16]; 3]; 3];
        let mut c = 0;
        while c < 3 {
            let mut t = 0;
            while t < 3 {
                all[c][t] = mask(c, t);
                t += 1;
            }
            c += 1;
        }
        all
    };
    let groups = (data.len() / 48)
        .min(r.len() / 16)
        .min(g.len() / 16)
        .min(b.len() / 16);
    // SAFETY: every load reads 16 bytes inside `data[48 i..48 (i + 1)]` and every store writes
    // 16 bytes inside the planes' `[16 i..16 (i + 1)]`, both in bounds for `i < groups`.
    #[allow(unsafe_code)]
    unsafe {
        let m: [[__m128i; 3]; 3] = MASKS.map(|c| c.map(|t| _mm_loadu_si128(t.as_ptr().cast())));
        for i in 0..groups {
            let src = data.as_ptr().add(48 * i);
            let parts = [
                _mm_loadu_si128(src.cast()),
                _mm_loadu_si128(src.add(16).cast()),
                _mm_loadu_si128(src.add(32).cast()),
            ];
            for (c, plane) in [&mut *r, &mut *g, &mut *b].into_iter().enumerate() {
                let v = _mm_or_si128(
                    _mm_or_si128(
                        _mm_shuffle_epi8(parts[0], m[c][0]),
                        _mm_shuffle_epi8(parts[1], m[c][1]),
                    ),
                    _mm_shuffle_epi8(parts[2], m[c][2]),
                );
                _mm_storeu_si128(plane.as_mut_ptr().add(16 * i).cast(), v);
            }
        }
    }
    groups * 16
}

/// One destination coordinate of `INTER_LINEAR`: the two source indices and their 11-bit
/// fixed-point weights.
#[derive(Debug, Clone, Copy)]
struct Tap {
    s0: usize,
    s1: usize,
    w0: i32,
    w1: i32,
}

/// `resizeGeneric`'s coefficients: `f = (d+0.5)·src/dst − 0.5` in double rounded to float,
/// split into floor and fraction; along x a coordinate outside the image is clamped with a
/// zero fraction, along y only the source rows are clamped (the fraction stays).
fn taps(src: usize, dst: usize, clamp_fraction: bool) -> Vec<Tap> {
    let scale = 1.0 / (dst as f64 / src as f64);
    let last = src as i64 - 1;
    (0..dst)
        .map(|d| {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let mut s = f.floor() as i64;
            let mut f = f - s as f32;
            if clamp_fraction {
                if s < 0 {
                    (f, s) = (0.0, 0);
                }
                if s >= last {
                    (f, s) = (0.0, last);
                }
            }
            let q = |v: f32| (v * 2048.0).round_ties_even() as i32;
            Tap {
                s0: s.clamp(0, last) as usize,
                s1: (s + 1).clamp(0, last) as usize,
                w0: q(1.0 - f),
                w1: q(f),
            }
        })
        .collect()
}

/// `cv2.resize(plane, (size, size))` of one 8-bit plane, bit-exact.
#[inline(always)]
fn resize_plane(src: &[u8], width: usize, xtaps: &[Tap], ytaps: &[Tap], out: &mut [u8]) {
    let size = xtaps.len();
    let height = src.len() / width;
    // Horizontal pass (exact in integers), kept as the SIMD kernel keeps it: shifted by 4 to
    // fit 16 bits.
    let mut rows: Vec<Option<Vec<i32>>> = vec![None; height];
    let hrow = |r: usize, rows: &mut Vec<Option<Vec<i32>>>| {
        if rows[r].is_none() {
            let s = &src[r * width..(r + 1) * width];
            rows[r] = Some(
                xtaps
                    .iter()
                    .map(|t| (s[t.s0] as i32 * t.w0 + s[t.s1] as i32 * t.w1) >> 4)
                    .collect(),
            );
        }
    };
    for (dy, t) in ytaps.iter().enumerate() {
        hrow(t.s0, &mut rows);
        hrow(t.s1, &mut rows);
        let (r0, r1) = (rows[t.s0].as_deref(), rows[t.s1].as_deref());
        let (r0, r1) = (r0.unwrap_or_default(), r1.unwrap_or_default());
        let o = &mut out[dy * size..(dy + 1) * size];
        for ((o, &a), &b) in o.iter_mut().zip(r0).zip(r1) {
            let v = (((a * t.w0) >> 16) + ((b * t.w1) >> 16) + 2) >> 2;
            *o = v.clamp(0, 255) as u8;
        }
    }
}

impl Planes {
    /// The planes resized to `size`×`size` as `cv2.resize` does (a copy when already so).
    #[inline(always)]
    fn resized(self, size: usize) -> Planes {
        if self.width == size && self.height == size {
            return self;
        }
        let xt = taps(self.width, size, true);
        let yt = taps(self.height, size, false);
        let planes = self
            .planes
            .iter()
            .map(|p| {
                let mut out = vec![0u8; size * size];
                resize_plane(p, self.width, &xt, &yt, &mut out);
                out
            })
            .collect();
        Planes {
            width: size,
            height: size,
            planes,
        }
    }
}

// OpenCV's fastAtan2 polynomial (mathfuncs_core), in degrees: each coefficient is a C float
// literal times `(float)(180/CV_PI)`.
const ATAN_P1: f32 = (0.999_787_841_279_480_7_f64 as f32) * (180.0 / std::f64::consts::PI) as f32;
const ATAN_P3: f32 = (-0.325_808_397_464_097_5_f64 as f32) * (180.0 / std::f64::consts::PI) as f32;
const ATAN_P5: f32 = (0.155_578_651_846_328_1_f64 as f32) * (180.0 / std::f64::consts::PI) as f32;
const ATAN_P7: f32 = (-0.044_326_555_547_921_28_f64 as f32) * (180.0 / std::f64::consts::PI) as f32;

/// `cv::fastAtan2(y, x)` in radians, in [0, 2π]: OpenCV's polynomial approximation.
#[inline(always)]
fn fast_atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let c = ax.min(ay) / (ax.max(ay) + f64::EPSILON as f32);
    let cc = c * c;
    let mut a = (((ATAN_P7 * cc + ATAN_P5) * cc + ATAN_P3) * cc + ATAN_P1) * c;
    if ax < ay {
        a = 90.0 - a;
    }
    if x < 0.0 {
        a = 180.0 - a;
    }
    if y < 0.0 {
        a = 360.0 - a;
    }
    a * (std::f64::consts::PI / 180.0) as f32
}

/// Splits a gradient into its two bin votes as `computeGradient` does: the lower bin index and
/// the magnitudes for it and for the next bin (cyclically).
#[inline(always)]
fn bin_votes(dx: f32, dy: f32) -> (usize, f32, f32) {
    let mag = (dx * dx + dy * dy).sqrt();
    let angle_scale = (BINS as f64 / std::f64::consts::PI) as f32;
    let t = fast_atan2(dy, dx) * angle_scale - 0.5;
    // floor(t) for t in [-0.5, 18], in operations that vectorise (a float-to-int `as` cast
    // does not): adding 1.5·2^23 rounds t to an integer held in the low mantissa bits.
    const MAGIC: f32 = 12_582_912.0;
    let mut h = (t + MAGIC).to_bits() as i32 - MAGIC.to_bits() as i32;
    h -= i32::from(h as f32 > t);
    let frac = t - h as f32;
    if h < 0 {
        h += BINS as i32;
    } else if h >= BINS as i32 {
        h -= BINS as i32;
    }
    (h as usize, mag * (1.0 - frac), mag * frac)
}

/// L2-Hys as `HOGCache::normalizeBlockHistogram`.
#[inline(always)]
fn normalise_l2hys(hist: &mut [f32; BINS]) {
    let sum: f32 = hist.iter().map(|v| v * v).sum();
    let scale = 1.0 / (sum.sqrt() + BINS as f32 * 0.1);
    let mut sum2 = 0.0f32;
    for v in hist.iter_mut() {
        *v = (*v * scale).min(0.2);
        sum2 += *v * *v;
    }
    let scale = 1.0 / (sum2.sqrt() + 1e-3);
    for v in hist.iter_mut() {
        *v *= scale;
    }
}

impl Hog {
    /// The validated parameters.
    pub fn params(&self) -> HogParams {
        self.params
    }

    /// Blocks along each side of the window: `size/8 − 1`.
    pub fn blocks_per_side(&self) -> usize {
        self.params.size as usize / STRIDE - 1
    }

    fn check_image(width: u32, height: u32) -> Result<()> {
        if width == 0 || height == 0 {
            return Err(DescriptorError::Image {
                technique: "hog",
                width,
                height,
                reason: "the image is empty".into(),
            });
        }
        Ok(())
    }

    /// The working image: `cv2.resize(bgr, (size, size))` of the image as `cv2.imread` gives
    /// it, as interleaved BGR bytes (`size·size·3`, row-major). For checks against OpenCV.
    pub fn resized_bgr(&self, image: &DynamicImage) -> Result<Vec<u8>> {
        Self::check_image(image.width(), image.height())?;
        let size = self.params.size as usize;
        let p = Planes::from_image(image).resized(size);
        let n = p.planes.len();
        Ok((0..size * size)
            .flat_map(|i| (0..3).map(move |c| (i, c.min(n - 1))))
            .map(|(i, c)| p.planes[c][i])
            .collect())
    }

    /// Describes an interleaved 8-bit BGR image (`height` rows of `width·3` bytes, as a
    /// `cv2.imread` array) into `out` (of length [`dim`](Technique::dim)).
    pub fn describe_bgr(&self, bgr: &[u8], width: u32, height: u32, out: &mut [f32]) -> Result<()> {
        Self::check_image(width, height)?;
        if out.len() != self.dim() {
            return Err(DescriptorError::Dim {
                technique: "hog",
                found: out.len(),
                expected: self.dim(),
            });
        }
        let n = width as usize * height as usize * 3;
        if bgr.len() != n {
            return Err(DescriptorError::Image {
                technique: "hog",
                width,
                height,
                reason: format!("{} bytes given, a BGR image needs {n}", bgr.len()),
            });
        }
        let planes = Planes::from_interleaved(width, height, bgr, 3, &[0, 1, 2], |v| v);
        self.describe_planes(planes, out);
        Ok(())
    }

    /// Resizes and describes, compiled for AVX2 when the CPU has it: the project builds for the
    /// baseline x86-64, whose 4-lane SSE leaves the gradient and voting loops compute-bound.
    /// Rust never fuses or reorders float operations, so both paths give the same bits.
    fn describe_planes(&self, planes: Planes, out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if crate::simd::detected!("avx2") {
            // SAFETY: the CPU supports AVX2, the only requirement of the function.
            #[allow(unsafe_code)]
            return unsafe { describe_planes_avx2(self, planes, out) };
        }
        describe_planes_generic(self, planes, out);
    }
}

/// [`describe_planes_generic`] compiled with AVX2 enabled.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn describe_planes_avx2(hog: &Hog, planes: Planes, out: &mut [f32]) {
    describe_planes_generic(hog, planes, out);
}

#[inline(always)]
fn describe_planes_generic(hog: &Hog, planes: Planes, out: &mut [f32]) {
    let size = hog.params.size as usize;
    let planes = planes.resized(size);
    let refs: Vec<&[u8]> = planes.planes.iter().map(|p| &p[..]).collect();
    hog_kernel(&refs, size, &hog.weights, out);
}

/// Per-row scratch of the kernel.
struct RowBuffers {
    dx: Vec<f32>,
    dy: Vec<f32>,
    mag2: Vec<f32>,
    bin: Vec<u32>,
    vote0: Vec<f32>,
    vote1: Vec<f32>,
}

/// The gradient of row `y` of `size`-wide planes into `b.dx`, `b.dy`: per pixel the channel
/// of largest magnitude, ties to the lowest.
#[inline(always)]
fn row_gradient(planes: &[&[u8]], size: usize, y: usize, b: &mut RowBuffers) {
    // BORDER_REFLECT_101: row -1 is row 1 and row `size` is row `size-2`, so the derivative
    // across the top and bottom rows is zero (likewise the first and last columns).
    let ym = if y == 0 { 1 } else { y - 1 };
    let yp = if y + 1 == size { size - 2 } else { y + 1 };
    let inner = 1..size - 1;
    for (c, p) in planes.iter().enumerate() {
        let cur = &p[y * size..(y + 1) * size];
        let up = &p[ym * size + 1..(ym + 1) * size - 1];
        let dn = &p[yp * size + 1..(yp + 1) * size - 1];
        let left = &cur[..size - 2];
        let right = &cur[2..];
        let dxs = &mut b.dx[inner.clone()];
        let dys = &mut b.dy[inner.clone()];
        let m2s = &mut b.mag2[inner.clone()];
        let it = dxs
            .iter_mut()
            .zip(dys.iter_mut())
            .zip(m2s.iter_mut())
            .zip(left.iter().zip(right))
            .zip(up.iter().zip(dn));
        if c == 0 {
            for ((((dx, dy), m2), (&l, &r)), (&u, &d)) in it {
                let gx = r as f32 - l as f32;
                let gy = d as f32 - u as f32;
                *dx = gx;
                *dy = gy;
                *m2 = gx * gx + gy * gy;
            }
        } else {
            for ((((dx, dy), m2), (&l, &r)), (&u, &d)) in it {
                let gx = r as f32 - l as f32;
                let gy = d as f32 - u as f32;
                let m = gx * gx + gy * gy;
                // Branch-free select (the loop vectorises; random content would defeat a
                // branch predictor). Exact: everything here is a small integer.
                let k = f32::from(u8::from(m > *m2));
                *dx += k * (gx - *dx);
                *dy += k * (gy - *dy);
                *m2 += k * (m - *m2);
            }
        }
    }
    // Columns 0 and size-1: no x derivative; the y derivative of the best channel.
    for x in [0, size - 1] {
        let mut best = (0.0f32, -1.0f32);
        for p in planes {
            let gy = p[yp * size + x] as f32 - p[ym * size + x] as f32;
            if gy * gy > best.1 {
                best = (gy, gy * gy);
            }
        }
        b.dx[x] = 0.0;
        b.dy[x] = best.0;
    }
}

/// HOG of `size`×`size` planes (BGR or one gray plane) into `out`, in OpenCV's order.
#[inline(always)]
fn hog_kernel(
    planes: &[&[u8]],
    size: usize,
    weights: &[[f32; 4]; STRIDE * STRIDE],
    out: &mut [f32],
) {
    let halves = size / STRIDE;
    let nb = halves - 1;
    debug_assert_eq!(out.len(), nb * nb * BINS);
    let mut b = RowBuffers {
        dx: vec![0.0; size],
        dy: vec![0.0; size],
        mag2: vec![0.0; size],
        bin: vec![0; size],
        vote0: vec![0.0; size],
        vote1: vec![0.0; size],
    };
    // Half-cell accumulators of the previous and the current band of 8 rows:
    // [half cell][slot][lane].
    let mut prev = vec![[[0.0f32; 4]; SLOTS]; halves];
    let mut cur = vec![[[0.0f32; 4]; SLOTS]; halves];
    for y in 0..size {
        row_gradient(planes, size, y, &mut b);
        for ((((&dx, &dy), bin), v0), v1) in
            b.dx.iter()
                .zip(&b.dy)
                .zip(b.bin.iter_mut())
                .zip(b.vote0.iter_mut())
                .zip(b.vote1.iter_mut())
        {
            let (h, m0, m1) = bin_votes(dx, dy);
            *bin = h as u32;
            *v0 = m0;
            *v1 = m1;
        }
        let ry = y % STRIDE;
        let wrow = &weights[ry * STRIDE..(ry + 1) * STRIDE];
        for (((acc, bins), v0), v1) in cur
            .iter_mut()
            .zip(b.bin.chunks_exact(STRIDE))
            .zip(b.vote0.chunks_exact(STRIDE))
            .zip(b.vote1.chunks_exact(STRIDE))
        {
            for ((&h, (&m0, &m1)), w) in bins.iter().zip(v0.iter().zip(v1)).zip(wrow) {
                let h = h as usize;
                let (lo, hi) = acc.split_at_mut(h + 1);
                let (lo, hi) = (&mut lo[h], &mut hi[0]);
                for ((lo, hi), &w) in lo.iter_mut().zip(hi.iter_mut()).zip(w) {
                    *lo += m0 * w;
                    *hi += m1 * w;
                }
            }
        }
        if ry + 1 < STRIDE {
            continue;
        }
        for acc in cur.iter_mut() {
            let wrap = acc[BINS];
            for (a, w) in acc[0].iter_mut().zip(wrap) {
                *a += w;
            }
            acc[BINS] = [0.0; 4];
        }
        let hy = y / STRIDE;
        if hy >= 1 {
            let by = hy - 1;
            for bx in 0..nb {
                let mut hist = [0.0f32; BINS];
                for (k, v) in hist.iter_mut().enumerate() {
                    *v = prev[bx][k][0] + prev[bx + 1][k][1] + cur[bx][k][2] + cur[bx + 1][k][3];
                }
                normalise_l2hys(&mut hist);
                let o = (bx * nb + by) * BINS;
                out[o..o + BINS].copy_from_slice(&hist);
            }
        }
        std::mem::swap(&mut prev, &mut cur);
        for acc in cur.iter_mut() {
            *acc = [[0.0; 4]; SLOTS];
        }
    }
}

impl Technique for Hog {
    fn kind(&self) -> &'static str {
        "hog"
    }

    fn dim(&self) -> usize {
        let nb = self.blocks_per_side();
        nb * nb * BINS
    }

    fn fingerprint(&self) -> Value {
        json!({ "kind": "hog", "version": VERSION, "params": self.params })
    }

    fn describe_into(&self, image: &DynamicImage, mut out: ArrayViewMut1<'_, f32>) -> Result<()> {
        Self::check_image(image.width(), image.height())?;
        if out.len() != self.dim() {
            return Err(DescriptorError::Dim {
                technique: "hog",
                found: out.len(),
                expected: self.dim(),
            });
        }
        let planes = Planes::from_image(image);
        match out.as_slice_mut() {
            Some(slice) => self.describe_planes(planes, slice),
            None => {
                let mut row = vec![0.0; self.dim()];
                self.describe_planes(planes, &mut row);
                out.assign(&ndarray::ArrayView1::from(&row[..]));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageBuffer, Luma, LumaA, Rgb, RgbImage, Rgba};
    use ndarray::Array2;
    use proptest::prelude::*;

    fn hog(size: u32) -> Hog {
        HogParams { size }.validate().unwrap()
    }

    /// `cv2.resize(bgr, (size, size))` straight from the definition, one output sample at a
    /// time (`bgr` is `height` rows of `width` pixels).
    fn reference_resize(bgr: &[[u8; 3]], width: usize, height: usize, size: usize) -> Vec<[u8; 3]> {
        if width == size && height == size {
            return bgr.to_vec();
        }
        // (index, fraction) along one axis as resizeGeneric computes it.
        let coord = |d: usize, src: usize, clamp: bool| -> (i64, f32) {
            let f = ((d as f64 + 0.5) * (src as f64 / size as f64) - 0.5) as f32;
            let s = f.floor();
            let (s, f) = (s as i64, f - s);
            if clamp && s < 0 {
                (0, 0.0)
            } else if clamp && s >= src as i64 - 1 {
                (src as i64 - 1, 0.0)
            } else {
                (s, f)
            }
        };
        let fixed = |v: f32| (v * 2048.0).round_ties_even() as i32;
        let at = |i: i64, n: usize| i.clamp(0, n as i64 - 1) as usize;
        let mut out = vec![[0u8; 3]; size * size];
        for dy in 0..size {
            let (sy, fy) = coord(dy, height, false);
            for dx in 0..size {
                let (sx, fx) = coord(dx, width, true);
                for c in 0..3 {
                    let row = |y: i64| {
                        let p = |x: i64| bgr[at(y, height) * width + at(x, width)][c] as i32;
                        (p(sx) * fixed(1.0 - fx) + p(sx + 1) * fixed(fx)) >> 4
                    };
                    let v = ((row(sy) * fixed(1.0 - fy)) >> 16) + ((row(sy + 1) * fixed(fy)) >> 16);
                    out[dy * size + dx][c] = ((v + 2) >> 2).clamp(0, 255) as u8;
                }
            }
        }
        out
    }

    /// OpenCV's HOG of a `size`×`size` BGR image by the direct formula: every block visits its
    /// 256 pixels, recomputing their gradients, bins and weights.
    fn reference_hog(img: &[[u8; 3]], size: usize) -> Vec<f32> {
        let reflect = |v: i64| -> usize {
            let n = size as i64;
            (if v < 0 {
                -v
            } else if v >= n {
                2 * n - 2 - v
            } else {
                v
            }) as usize
        };
        let px = |x: i64, y: i64, c: usize| img[reflect(y) * size + reflect(x)][c] as f32;
        let tent = |k: usize| 1.0 - ((k as f32 + 0.5) / 16.0 - 0.5).abs();
        let nb = size / 8 - 1;
        let mut out = vec![0.0f32; nb * nb * 9];
        for bx in 0..nb {
            for by in 0..nb {
                let mut hist = [0.0f32; 9];
                for i in 0..16 {
                    for j in 0..16 {
                        let (x, y) = ((bx * 8 + j) as i64, (by * 8 + i) as i64);
                        let mut best = (0.0f32, 0.0f32, -1.0f32);
                        for c in 0..3 {
                            let dx = px(x + 1, y, c) - px(x - 1, y, c);
                            let dy = px(x, y + 1, c) - px(x, y - 1, c);
                            if dx * dx + dy * dy > best.2 {
                                best = (dx, dy, dx * dx + dy * dy);
                            }
                        }
                        let mag = best.2.sqrt();
                        let t = fast_atan2(best.1, best.0) * (9.0 / std::f32::consts::PI) - 0.5;
                        let h = t.floor();
                        let frac = t - h;
                        let h0 = (h as i64).rem_euclid(9) as usize;
                        let d2 = (i as f32 - 8.0).powi(2) + (j as f32 - 8.0).powi(2);
                        let w = (-d2 / 32.0).exp() * tent(i) * tent(j);
                        hist[h0] += mag * (1.0 - frac) * w;
                        hist[(h0 + 1) % 9] += mag * frac * w;
                    }
                }
                let norm = hist.iter().map(|v| v * v).sum::<f32>().sqrt();
                let clipped = hist.map(|v| (v / (norm + 0.9)).min(0.2));
                let norm = clipped.iter().map(|v| v * v).sum::<f32>().sqrt();
                let o = (bx * nb + by) * 9;
                for (k, v) in clipped.iter().enumerate() {
                    out[o + k] = v / (norm + 1e-3);
                }
            }
        }
        out
    }

    fn rgb_to_bgr(img: &RgbImage) -> Vec<[u8; 3]> {
        img.pixels().map(|p| [p[2], p[1], p[0]]).collect()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn fast_kernel_equals_the_reference(
            (w, h, pixels) in (1usize..40, 1usize..40)
                .prop_flat_map(|(w, h)| (Just(w), Just(h), prop::collection::vec(any::<u8>(), w * h * 3))),
            size in prop::sample::select(vec![16u32, 24, 32, 64]),
            smooth in any::<bool>(),
        ) {
            // Half the cases are blurred along x, so that small gradients (and ties) occur.
            let mut pixels = pixels;
            if smooth {
                for i in (3..pixels.len()).rev() {
                    pixels[i] = ((pixels[i] as u32 + pixels[i - 3] as u32) / 2) as u8;
                }
            }
            let img = RgbImage::from_raw(w as u32, h as u32, pixels).unwrap();
            let t = hog(size);
            let s = size as usize;
            let resized = reference_resize(&rgb_to_bgr(&img), w, h, s);
            let ours = t.resized_bgr(&DynamicImage::ImageRgb8(img.clone())).unwrap();
            prop_assert_eq!(ours, resized.iter().flatten().copied().collect::<Vec<u8>>());
            let fast = t.describe(&DynamicImage::ImageRgb8(img)).unwrap();
            let reference = reference_hog(&resized, s);
            let d = max_diff(&fast, &reference);
            prop_assert!(d <= 1e-4, "max diff {}", d);
        }
    }

    #[test]
    fn the_default_matches_vpr_bench() {
        let t = HogParams::default().validate().unwrap();
        assert_eq!(t.dim(), 63 * 63 * 9);
        assert_eq!(t.blocks_per_side(), 63);
        assert_eq!(t.fingerprint()["params"]["size"], 512);
        assert_eq!(t.fingerprint()["version"], VERSION);
    }

    #[test]
    fn bad_sizes_and_empty_images_are_errors() {
        for size in [0, 8, 20, 513, 8192] {
            let err = HogParams { size }.validate().unwrap_err().to_string();
            assert!(
                err.starts_with("technique `hog`: parameter `size`: "),
                "{err}"
            );
        }
        let t = hog(32);
        for (w, h) in [(0, 0), (0, 5), (5, 0)] {
            let msg = t
                .describe(&DynamicImage::new_rgb8(w, h))
                .unwrap_err()
                .to_string();
            assert_eq!(
                msg,
                format!("technique `hog`: cannot describe a {w}x{h} image: the image is empty")
            );
        }
        let mut short = vec![0.0; t.dim() - 1];
        assert!(t.describe_bgr(&[0; 12], 2, 2, &mut short).is_err());
        let mut out = vec![0.0; t.dim()];
        assert!(t.describe_bgr(&[0; 11], 2, 2, &mut out).is_err());
    }

    #[test]
    fn every_pixel_format_gives_a_finite_descriptor_like_cv2_imread() {
        let t = hog(64);
        let rgb = RgbImage::from_fn(37, 23, |x, y| {
            Rgb([
                (x * 7 % 256) as u8,
                (y * 11 % 256) as u8,
                ((x * y) % 256) as u8,
            ])
        });
        let gray = ImageBuffer::from_fn(37, 23, |x, y| Luma([((x * 9 + y * 4) % 256) as u8]));
        let base = t.describe(&DynamicImage::ImageRgb8(rgb.clone())).unwrap();
        let describe = |img: DynamicImage| {
            let d = t.describe(&img).unwrap();
            assert!(d.iter().all(|v| v.is_finite()));
            d
        };
        // RGBA drops alpha; 16-bit keeps the high byte; float scales by 255.
        let rgba = ImageBuffer::from_fn(37, 23, |x, y| {
            let p = rgb.get_pixel(x, y);
            Rgba([p[0], p[1], p[2], (x * 3) as u8])
        });
        assert_eq!(describe(DynamicImage::ImageRgba8(rgba)), base);
        let rgb16 = ImageBuffer::from_fn(37, 23, |x, y| {
            let p = rgb.get_pixel(x, y);
            Rgb(p.0.map(|v| v as u16 * 256 + (x as u16 * 37 % 256)))
        });
        assert_eq!(describe(DynamicImage::ImageRgb16(rgb16)), base);
        let rgbf = ImageBuffer::from_fn(37, 23, |x, y| {
            Rgb(rgb.get_pixel(x, y).0.map(|v| v as f32 / 255.0))
        });
        assert_eq!(describe(DynamicImage::ImageRgb32F(rgbf)), base);
        // Gray is replicated into B, G and R.
        let replicated = RgbImage::from_fn(37, 23, |x, y| Rgb([gray.get_pixel(x, y)[0]; 3]));
        let g = describe(DynamicImage::ImageRgb8(replicated));
        assert_eq!(describe(DynamicImage::ImageLuma8(gray.clone())), g);
        let gray_alpha = ImageBuffer::from_fn(37, 23, |x, y| LumaA([gray.get_pixel(x, y)[0], 9]));
        assert_eq!(describe(DynamicImage::ImageLumaA8(gray_alpha)), g);
        let gray16 =
            ImageBuffer::from_fn(37, 23, |x, y| Luma([gray.get_pixel(x, y)[0] as u16 * 257]));
        assert_eq!(describe(DynamicImage::ImageLuma16(gray16)), g);
        // A palette image arrives decoded to RGB: a few colours.
        let palette = [[200, 10, 10], [10, 200, 10], [10, 10, 200], [250, 250, 250]];
        let indexed =
            RgbImage::from_fn(50, 40, |x, y| Rgb(palette[((x / 5 + y / 7) % 4) as usize]));
        assert!(
            describe(DynamicImage::ImageRgb8(indexed))
                .iter()
                .any(|&v| v > 0.0)
        );
        // A 1×1 image is flat once resized.
        let one = describe(DynamicImage::ImageRgb8(RgbImage::from_pixel(
            1,
            1,
            Rgb([3, 99, 250]),
        )));
        assert!(one.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn flat_images_give_zeros_and_cosine_is_defined() {
        let t = hog(32);
        let flat = t
            .describe(&DynamicImage::ImageLuma8(ImageBuffer::from_pixel(
                40,
                30,
                Luma([77]),
            )))
            .unwrap();
        assert!(flat.iter().all(|&v| v == 0.0));
        let img = RgbImage::from_fn(40, 30, |x, y| Rgb([(x * 5) as u8, (y * 8) as u8, 0]));
        let d = t.describe(&DynamicImage::ImageRgb8(img)).unwrap();
        let m = Array2::from_shape_vec((2, t.dim()), [d, flat].concat()).unwrap();
        let s = t.similarity(m.view(), m.view()).unwrap();
        assert!((s[[0, 0]] - 1.0).abs() < 1e-5);
        assert_eq!(s[[0, 1]], 0.0);
        assert_eq!(s[[1, 1]], 0.0);
        let wrong = Array2::<f32>::zeros((1, 5));
        assert!(t.similarity(wrong.view(), m.view()).is_err());
    }

    #[test]
    fn shuffled_deinterleave_equals_the_plain_one() {
        for n in [0usize, 1, 15, 16, 17, 47, 160, 1001] {
            let data: Vec<u8> = (0..3 * n).map(|i| (i * 37 % 251) as u8).collect();
            let (mut r, mut g, mut b) = (vec![0u8; n], vec![0u8; n], vec![0u8; n]);
            deinterleave_rgb(&data, &mut r, &mut g, &mut b);
            for (k, px) in data.chunks_exact(3).enumerate() {
                assert_eq!(
                    [r[k], g[k], b[k]],
                    [px[0], px[1], px[2]],
                    "n {n}, pixel {k}"
                );
            }
        }
    }

    #[test]
    fn block_weights_follow_opencvs_window() {
        let w = block_weights();
        // Peak at pixel (8, 8) of the block: the Gaussian is 1 there and the tent 0.96875².
        assert!((w[0][3] - 0.968_75f32 * 0.968_75).abs() < 1e-6);
        // The tent is symmetric about 7.5/8, the Gaussian about 8.
        assert!(w.iter().flatten().all(|&v| v > 0.0 && v <= 1.0));
    }
}
