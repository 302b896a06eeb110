//! Dense SIFT with VLFeat's `vl_dsift` semantics (flat window, the `fast` variant), and PHOW:
//! dense SIFT at several bin sizes on a Gaussian-smoothed image, as `vl_phow` does it.
//!
//! [`dsift`] reproduces VLFeat 0.9.21's `vl_dsift_process` with `useFlatWindow` on, as
//! `cyvlfeat.sift.dsift(image, step, size, bounds, window_size, fast=True,
//! float_descriptors=True)` returns it:
//!
//! * **Gradient** by central differences (one-sided at the borders), angle by
//!   `vl_fast_atan2_f`'s polynomial, modulus by `vl_fast_sqrt_f` (a reciprocal square root by bit
//!   trick and two Newton steps), the angle split linearly between the two nearest of 8
//!   orientation bins.
//! * **Spatial binning** by convolving each orientation plane with a triangular kernel of half
//!   width `bin_size` along y, then x (`vl_imconvcoltri_f`: two running sums, borders padded by
//!   continuity), in VLFeat's f32 operation order; each bin then weighted by the mean of a
//!   Gaussian window of σ = `window_size`·`bin_size` over it, times `bin_size`².
//! * **Frames** on a grid of `step` inside `bounds`: the top-left bin at `(x, y)`, the frame
//!   `3·bin_size + 1` pixels wide, rows of frames from the top, left to right; values ordered
//!   orientation fastest, then bin x, then bin y (VLFeat's own order; the descriptor is not
//!   transposed as MATLAB's `vl_dsift` does for its column-major images).
//! * **Normalisation** L2 (`‖h‖ + ε`), clip at 0.2, L2 again, then `min(512·h, 255)` as the
//!   float descriptors of the MATLAB and Python wrappers. The frame's `norm` is its mass before
//!   normalisation over the frame's area, the contrast `vl_phow` thresholds.
//!
//! [`phow`] follows `vl_phow` (grey, `fast`): per bin size `s`, the image smoothed by a Gaussian
//! of σ = `s`/`magnif` (scipy's `ndimage.gaussian_filter`: truncated at 4σ, `reflect` borders,
//! each axis in f64 rounded to f32, y first), frames offset by `⌊1 + 3/2·(max − s)⌋ − 1`
//! (MATLAB's 1-based offset, 0-based here) so the frames of all sizes share centres, and
//! descriptors of contrast below `contrast_threshold` set to zero.
//!
//! [`reference`] holds plain versions (direct triangular sums in f64) the optimised ones are
//! property-tested against; `tests/fixtures/dsift/` compares both with cyvlfeat.

/// Orientation bins.
pub const ORIENTATIONS: usize = 8;
/// Spatial bins per side.
pub const SPATIAL: usize = 4;
/// Values per descriptor.
pub const DIM: usize = ORIENTATIONS * SPATIAL * SPATIAL;

/// VLFeat's `VL_EPSILON_F`.
const EPSILON_F: f32 = 1.192_092_9e-7;

/// A single-channel f32 image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct GreyImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width·height` values, row after row.
    pub data: Vec<f32>,
}

impl GreyImage {
    /// An image of the given size from row-major values (`None` if the length differs).
    pub fn new(width: usize, height: usize, data: Vec<f32>) -> Option<Self> {
        (data.len() == width * height).then_some(GreyImage {
            width,
            height,
            data,
        })
    }

    /// The 8-bit luma of `image` scaled to 0..=1, as `vl_phow` expects its input.
    pub fn from_luma(image: &image::GrayImage) -> Self {
        let (w, h) = image.dimensions();
        GreyImage {
            width: w as usize,
            height: h as usize,
            data: image
                .as_raw()
                .iter()
                .map(|&v| f32::from(v) / 255.0)
                .collect(),
        }
    }
}

/// Where frames may lie: inclusive pixel bounds, as `vl_dsift_set_bounds`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bounds {
    /// Smallest x of the top-left bin.
    pub min_x: usize,
    /// Smallest y of the top-left bin.
    pub min_y: usize,
    /// Largest x a frame may cover.
    pub max_x: usize,
    /// Largest y a frame may cover.
    pub max_y: usize,
}

impl Bounds {
    /// The whole image.
    pub fn whole(image: &GreyImage) -> Self {
        Bounds {
            min_x: 0,
            min_y: 0,
            max_x: image.width.saturating_sub(1),
            max_y: image.height.saturating_sub(1),
        }
    }
}

/// The geometry of one dense SIFT pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DsiftGeometry {
    /// Side of a spatial bin in pixels (≥ 1).
    pub bin_size: usize,
    /// Grid step in pixels (≥ 1).
    pub step: usize,
    /// σ of the Gaussian window in bins (VLFeat's default 2; `vl_phow` passes 1.5).
    pub window_size: f32,
}

/// One frame: its centre and its contrast (mass before normalisation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Centre x.
    pub x: f32,
    /// Centre y.
    pub y: f32,
    /// Mass of the unnormalised descriptor over the frame's area.
    pub norm: f32,
}

/// Frames and their descriptors (`frames.len() × DIM`, row-major).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DenseSift {
    /// The frames in VLFeat's order.
    pub frames: Vec<Frame>,
    /// One row of [`DIM`] values per frame.
    pub descriptors: Vec<f32>,
}

/// `vl_fast_atan2_f`.
fn fast_atan2(y: f32, x: f32) -> f32 {
    const C3: f32 = 0.1821;
    const C1: f32 = 0.9675;
    let abs_y = y.abs() + EPSILON_F;
    let (r, base) = if x >= 0.0 {
        (
            (x - abs_y) / (x + abs_y),
            std::f64::consts::FRAC_PI_4 as f32,
        )
    } else {
        (
            (x + abs_y) / (abs_y - x),
            (3.0 * std::f64::consts::FRAC_PI_4) as f32,
        )
    };
    let angle = base + (C3 * r * r - C1) * r;
    if y < 0.0 { -angle } else { angle }
}

/// `vl_fast_sqrt_f`: `x · resqrt(x)` with the bit-trick reciprocal square root.
fn fast_sqrt(x: f32) -> f32 {
    if x < 1e-8 {
        return 0.0;
    }
    let half = 0.5 * x;
    let mut u = f32::from_bits(0x5f37_59df_u32.wrapping_sub(x.to_bits() >> 1));
    u *= 1.5 - half * u * u;
    u *= 1.5 - half * u * u;
    x * u
}

/// `vl_mod_2pi_f`.
fn mod_2pi(mut x: f32) -> f32 {
    let two_pi = std::f64::consts::TAU as f32;
    while x > two_pi {
        x -= two_pi;
    }
    while x < 0.0 {
        x += two_pi;
    }
    x
}

/// The 8 orientation planes of an image's gradient (`vl_dsift_process`'s first loop).
fn gradient_planes(im: &GreyImage) -> Vec<Vec<f32>> {
    let (w, h) = (im.width, im.height);
    let mut planes = vec![vec![0f32; w * h]; ORIENTATIONS];
    let at = |x: usize, y: usize| im.data[y * w + x];
    let scale = ORIENTATIONS as f64 / std::f64::consts::TAU;
    for y in 0..h {
        for x in 0..w {
            let gy = if h == 1 {
                0.0
            } else if y == 0 {
                at(x, 1) - at(x, 0)
            } else if y == h - 1 {
                at(x, y) - at(x, y - 1)
            } else {
                0.5 * (at(x, y + 1) - at(x, y - 1))
            };
            let gx = if w == 1 {
                0.0
            } else if x == 0 {
                at(1, y) - at(0, y)
            } else if x == w - 1 {
                at(x, y) - at(x - 1, y)
            } else {
                0.5 * (at(x + 1, y) - at(x - 1, y))
            };
            let angle = fast_atan2(gy, gx);
            let modulus = fast_sqrt(gx * gx + gy * gy);
            let nt = (f64::from(mod_2pi(angle)) * scale) as f32;
            let bint = nt.floor();
            let r = nt - bint;
            let b = bint as usize;
            planes[b % ORIENTATIONS][y * w + x] = (1.0 - r) * modulus;
            planes[(b + 1) % ORIENTATIONS][y * w + x] = r * modulus;
        }
    }
    planes
}

/// `vl_imconvcoltri_f` with step 1, padding by continuity and a transposed output: each column
/// `x` of `src` (`width × height`, row-major) convolved by the unit-sum triangle of half width
/// `delta`, written as row `x` of `dst` (`height × width`). `buf` is scratch.
fn conv_tri_transposed(
    src: &[f32],
    width: usize,
    height: usize,
    delta: usize,
    dst: &mut [f32],
    buf: &mut Vec<f32>,
) {
    let (hh, d) = (height as isize, delta as isize);
    let scale = (1.0 / (delta as f64 * delta as f64)) as f32;
    buf.clear();
    buf.resize(height + delta, 0.0);
    // buffer[y] for y in -delta..height lives at buf[y + delta].
    let o = d;
    for x in 0..width {
        let col = |y: isize| src[y as usize * width + x];
        let b = &mut buf[..];
        b[(hh - 1 + o) as usize] = col(hh - 1);
        let mut y = hh - 2;
        while y >= 0 {
            b[(y + o) as usize] = b[(y + 1 + o) as usize] + col(y);
            y -= 1;
        }
        let first = col(0);
        while y >= -d {
            b[(y + o) as usize] = b[(y + 1 + o) as usize] + first;
            y -= 1;
        }
        for y in -d..hh - d {
            b[(y + o) as usize] -= b[(y + d + o) as usize];
        }
        for y in (hh - d).max(-d)..hh {
            let last = b[(hh - 1 + o) as usize];
            b[(y + o) as usize] -= last * (hh - d - y) as f32;
        }
        for y in (-d + 1)..hh {
            b[(y + o) as usize] += b[(y - 1 + o) as usize];
        }
        let row = &mut dst[x * height..(x + 1) * height];
        for (y, out) in row.iter_mut().enumerate() {
            let y = y as isize;
            *out = scale * (b[(y + o) as usize] - b[(y - d + o) as usize]);
        }
    }
}

/// `_vl_dsift_get_bin_window_mean`.
fn bin_window_mean(bin_size: usize, bin: usize, window_size: f32) -> f32 {
    let delta = bin_size as f32 * (bin as f32 - 0.5 * (SPATIAL as f32 - 1.0));
    let sigma = bin_size as f32 * window_size;
    let b = bin_size as isize;
    let mut acc = 0f32;
    for x in (-b + 1)..b {
        let z = (x as f32 - delta) / sigma;
        acc += (-0.5 * z * z).exp();
    }
    acc / (2 * bin_size - 1) as f32
}

/// The top-left corners of the frames, rows first.
fn frame_corners(geom: &DsiftGeometry, bounds: Bounds) -> (Vec<usize>, Vec<usize>) {
    let frame = geom.bin_size * (SPATIAL - 1) + 1;
    let axis = |min: usize, max: usize| -> Vec<usize> {
        if max + 1 < min + frame {
            return Vec::new();
        }
        (min..=max + 1 - frame).step_by(geom.step).collect()
    };
    (
        axis(bounds.min_x, bounds.max_x),
        axis(bounds.min_y, bounds.max_y),
    )
}

/// VLFeat's histogram normalisation: divide by `fast_sqrt(Σh²) + ε`.
fn normalise(h: &mut [f32]) {
    let ss: f32 = h.iter().map(|v| v * v).sum();
    let norm = fast_sqrt(ss) + EPSILON_F;
    h.iter_mut().for_each(|v| *v /= norm);
}

/// Mass, normalisation, clipping and the wrappers' `min(512·h, 255)` of raw descriptors.
fn finish(raw: &mut [f32], frames: &mut [Frame], norm_constant: f32) {
    for (d, f) in raw.chunks_exact_mut(DIM).zip(frames.iter_mut()) {
        let mass: f32 = d.iter().sum();
        f.norm = mass / norm_constant;
        normalise(d);
        d.iter_mut().for_each(|v| *v = v.min(0.2));
        normalise(d);
        d.iter_mut().for_each(|v| *v = (512.0 * *v).min(255.0));
    }
}

/// Dense SIFT of `image` inside `bounds` (see the module docs). Images smaller than a frame,
/// or bounds that hold none, give no frames.
pub fn dsift(image: &GreyImage, geom: &DsiftGeometry, bounds: Bounds) -> DenseSift {
    let (w, h) = (image.width, image.height);
    let (xs, ys) = frame_corners(geom, bounds);
    if w == 0 || h == 0 || xs.is_empty() || ys.is_empty() || bounds.max_x >= w || bounds.max_y >= h
    {
        return DenseSift::default();
    }
    let bs = geom.bin_size;
    let planes = gradient_planes(image);
    let weights: Vec<f32> = (0..SPATIAL)
        .map(|b| bin_window_mean(bs, b, geom.window_size) * bs as f32)
        .collect();
    let n = xs.len() * ys.len();
    // Every orientation plane binned first, so that each descriptor is then written in one
    // go (its 128 values side by side) rather than one value per pass over all of them.
    let mut tmp = vec![0f32; w * h];
    let mut buf = Vec::new();
    let convs: Vec<Vec<f32>> = planes
        .into_iter()
        .map(|plane| {
            let mut conv = vec![0f32; w * h];
            conv_tri_transposed(&plane, w, h, bs, &mut tmp, &mut buf);
            conv_tri_transposed(&tmp, h, w, bs, &mut conv, &mut buf);
            conv
        })
        .collect();
    let mut raw = vec![0f32; n * DIM];
    let mut descriptors = raw.chunks_exact_mut(DIM);
    for &fy in &ys {
        for &fx in &xs {
            let d = descriptors.next().expect("one descriptor per frame");
            for by in 0..SPATIAL {
                let row = (fy + by * bs) * w + fx;
                for bx in 0..SPATIAL {
                    let wgt = weights[bx] * weights[by];
                    let at = row + bx * bs;
                    let slots = &mut d[(bx + by * SPATIAL) * ORIENTATIONS..][..ORIENTATIONS];
                    for (slot, conv) in slots.iter_mut().zip(&convs) {
                        *slot = wgt * conv[at];
                    }
                }
            }
        }
    }
    let half = 0.5 * (bs * (SPATIAL - 1)) as f32;
    let mut frames: Vec<Frame> = ys
        .iter()
        .flat_map(|&fy| {
            xs.iter().map(move |&fx| Frame {
                x: fx as f32 + half,
                y: fy as f32 + half,
                norm: 0.0,
            })
        })
        .collect();
    let side = (bs * (SPATIAL - 1) + 1) as f32;
    finish(&mut raw, &mut frames, side * side);
    DenseSift {
        frames,
        descriptors: raw,
    }
}

/// scipy's `ndimage.gaussian_filter(image, sigma)` for an f32 image: a kernel of radius
/// `⌊4σ + 0.5⌋` normalised in f64, `reflect` borders, along y then x, each pass summed in f64
/// as scipy's symmetric correlation does and rounded to f32.
pub fn gaussian_smooth(image: &GreyImage, sigma: f64) -> GreyImage {
    let (w, h) = (image.width, image.height);
    if sigma <= 0.0 || w == 0 || h == 0 {
        return image.clone();
    }
    let radius = (4.0 * sigma + 0.5) as usize;
    let mut k: Vec<f64> = (0..=radius)
        .map(|i| (-0.5 / (sigma * sigma) * (i * i) as f64).exp())
        .collect();
    let sum = k[0] + 2.0 * k[1..].iter().sum::<f64>();
    k.iter_mut().for_each(|v| *v /= sum);
    let reflect = |i: isize, n: usize| -> usize {
        let n = n as isize;
        let period = 2 * n;
        let mut m = i.rem_euclid(period);
        if m >= n {
            m = period - 1 - m;
        }
        m as usize
    };
    let pass = |src: &[f32], len: usize, lines: usize, stride_line: usize, stride_el: usize| {
        let mut out = vec![0f32; src.len()];
        let mut line = vec![0f64; len + 2 * radius];
        for l in 0..lines {
            for (j, v) in line.iter_mut().enumerate() {
                let i = reflect(j as isize - radius as isize, len);
                *v = f64::from(src[l * stride_line + i * stride_el]);
            }
            for i in 0..len {
                let c = i + radius;
                let mut acc = line[c] * k[0];
                for (j, kj) in k.iter().enumerate().skip(1) {
                    acc += (line[c + j] + line[c - j]) * kj;
                }
                out[l * stride_line + i * stride_el] = acc as f32;
            }
        }
        out
    };
    let ys = pass(&image.data, h, w, 1, w);
    let xs = pass(&ys, w, h, w, 1);
    GreyImage {
        width: w,
        height: h,
        data: xs,
    }
}

/// PHOW settings (`vl_phow`'s options for the grey, fast variant).
#[derive(Debug, Clone, PartialEq)]
pub struct PhowOptions {
    /// Bin sizes in pixels, one dense SIFT pass each.
    pub sizes: Vec<usize>,
    /// Grid step in pixels.
    pub step: usize,
    /// Bin size over smoothing σ.
    pub magnif: f64,
    /// σ of the Gaussian window in bins.
    pub window_size: f32,
    /// Descriptors of lower contrast (frame norm, image in 0..=1) are set to zero.
    pub contrast_threshold: f32,
}

/// Dense SIFT at every size of `options` (see the module docs): the passes' frames and
/// descriptors one after another, smallest size index first.
pub fn phow(image: &GreyImage, options: &PhowOptions) -> Vec<DenseSift> {
    let max = options.sizes.iter().copied().max().unwrap_or(0);
    options
        .sizes
        .iter()
        .map(|&s| {
            let off = phow_offset(max, s);
            let smoothed = gaussian_smooth(image, s as f64 / options.magnif);
            let mut bounds = Bounds::whole(image);
            bounds.min_x = off;
            bounds.min_y = off;
            let geom = DsiftGeometry {
                bin_size: s,
                step: options.step,
                window_size: options.window_size,
            };
            let mut out = dsift(&smoothed, &geom, bounds);
            for (f, d) in out.frames.iter().zip(out.descriptors.chunks_exact_mut(DIM)) {
                if f.norm < options.contrast_threshold {
                    d.iter_mut().for_each(|v| *v = 0.0);
                }
            }
            out
        })
        .collect()
}

/// `vl_phow`'s frame offset for bin size `s` when the largest is `max`, 0-based.
pub fn phow_offset(max: usize, s: usize) -> usize {
    // MATLAB: off = floor(1 + 3/2 * (max - s)), 1-based.
    (3 * (max - s)) / 2
}

/// Plain versions of the kernels: the triangular convolution as direct sums in f64 with
/// clamped indices, the gradient and normalisation as in the optimised path.
pub mod reference {
    use super::*;

    /// Dense SIFT as [`dsift`](super::dsift), binning by direct triangular sums.
    pub fn dsift(image: &GreyImage, geom: &DsiftGeometry, bounds: Bounds) -> DenseSift {
        let (w, h) = (image.width, image.height);
        let (xs, ys) = frame_corners(geom, bounds);
        if w == 0 || h == 0 || xs.is_empty() || ys.is_empty() {
            return DenseSift::default();
        }
        let bs = geom.bin_size as isize;
        let planes = gradient_planes(image);
        let tri = |t: isize| (bs - t.abs()).max(0) as f64 / (bs * bs) as f64;
        let conv_at = |plane: &[f32], cx: usize, cy: usize| -> f64 {
            let mut acc = 0f64;
            for dy in -bs + 1..bs {
                let y = (cy as isize + dy).clamp(0, h as isize - 1) as usize;
                for dx in -bs + 1..bs {
                    let x = (cx as isize + dx).clamp(0, w as isize - 1) as usize;
                    acc += tri(dx) * tri(dy) * f64::from(plane[y * w + x]);
                }
            }
            acc
        };
        let mut frames = Vec::new();
        let mut raw = Vec::new();
        let half = 0.5 * (geom.bin_size * (SPATIAL - 1)) as f32;
        for &fy in &ys {
            for &fx in &xs {
                frames.push(Frame {
                    x: fx as f32 + half,
                    y: fy as f32 + half,
                    norm: 0.0,
                });
                let mut d = [0f32; DIM];
                for by in 0..SPATIAL {
                    let wy = bin_window_mean(geom.bin_size, by, geom.window_size);
                    for bx in 0..SPATIAL {
                        let wx = bin_window_mean(geom.bin_size, bx, geom.window_size);
                        for (t, plane) in planes.iter().enumerate() {
                            let v =
                                conv_at(plane, fx + bx * geom.bin_size, fy + by * geom.bin_size);
                            d[t + bx * ORIENTATIONS + by * ORIENTATIONS * SPATIAL] =
                                (v * f64::from(wx * wy) * (bs * bs) as f64) as f32;
                        }
                    }
                }
                raw.extend_from_slice(&d);
            }
        }
        let side = (geom.bin_size * (SPATIAL - 1) + 1) as f32;
        finish(&mut raw, &mut frames, side * side);
        DenseSift {
            frames,
            descriptors: raw,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn random_image(w: usize, h: usize, seed: u64) -> GreyImage {
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        let data = (0..w * h)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32) / (1u64 << 24) as f32
            })
            .collect();
        GreyImage::new(w, h, data).unwrap()
    }

    #[test]
    fn fast_math_matches_the_exact_functions_closely() {
        for &(y, x) in &[(1.0f32, 1.0f32), (-2.0, 0.5), (0.3, -4.0), (0.0, 1.0)] {
            assert!((fast_atan2(y, x) - y.atan2(x)).abs() < 0.01, "{y} {x}");
        }
        for &v in &[1e-6f32, 0.25, 2.0, 1e4] {
            assert!((fast_sqrt(v) - v.sqrt()).abs() <= 1e-5 * v.sqrt().max(1.0));
        }
        assert_eq!(fast_sqrt(1e-9), 0.0);
    }

    #[test]
    fn frame_grid_follows_vlfeat() {
        let im = random_image(40, 30, 1);
        let g = DsiftGeometry {
            bin_size: 4,
            step: 2,
            window_size: 2.0,
        };
        let out = dsift(&im, &g, Bounds::whole(&im));
        // Frames are 13 pixels wide: x corners 0..=27 step 2 (14), y 0..=17 (9).
        assert_eq!(out.frames.len(), 14 * 9);
        assert_eq!(out.descriptors.len(), 14 * 9 * DIM);
        assert_eq!((out.frames[0].x, out.frames[0].y), (6.0, 6.0));
        assert_eq!((out.frames[1].x, out.frames[14].y), (8.0, 8.0));
    }

    #[test]
    fn flat_image_gives_zero_descriptors_and_no_nan() {
        let im = GreyImage::new(32, 32, vec![0.5; 1024]).unwrap();
        let opts = PhowOptions {
            sizes: vec![4, 6],
            step: 2,
            magnif: 6.0,
            window_size: 1.5,
            contrast_threshold: 0.005,
        };
        for pass in phow(&im, &opts) {
            assert!(!pass.frames.is_empty());
            assert!(pass.descriptors.iter().all(|&v| v == 0.0));
        }
    }

    #[test]
    fn too_small_images_give_no_frames() {
        let im = random_image(8, 8, 2);
        let g = DsiftGeometry {
            bin_size: 4,
            step: 2,
            window_size: 2.0,
        };
        assert!(dsift(&im, &g, Bounds::whole(&im)).frames.is_empty());
        let empty = GreyImage::new(0, 0, Vec::new()).unwrap();
        assert!(dsift(&empty, &g, Bounds::whole(&empty)).frames.is_empty());
    }

    #[test]
    fn smoothing_keeps_a_constant_and_the_mean() {
        let flat = GreyImage::new(9, 7, vec![0.25; 63]).unwrap();
        let s = gaussian_smooth(&flat, 1.3);
        assert!(s.data.iter().all(|&v| (v - 0.25).abs() < 1e-7));
        // Reflect borders preserve the sum of a line exactly for a symmetric kernel.
        let im = random_image(20, 15, 3);
        let s = gaussian_smooth(&im, 0.8);
        let (a, b): (f32, f32) = (im.data.iter().sum(), s.data.iter().sum());
        assert!((a - b).abs() < 1e-3, "{a} {b}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        #[test]
        fn optimised_dsift_matches_the_reference(
            w in 14usize..48, h in 14usize..40, seed in 0u64..1000,
            bin in 1usize..5, step in 1usize..4, window in 1.0f32..2.5,
        ) {
            let im = random_image(w, h, seed);
            let g = DsiftGeometry { bin_size: bin, step, window_size: window };
            let b = Bounds { min_x: seed as usize % 3, min_y: seed as usize % 2, max_x: w - 1, max_y: h - 1 };
            let fast = dsift(&im, &g, b);
            let slow = reference::dsift(&im, &g, b);
            prop_assert_eq!(fast.frames.len(), slow.frames.len());
            for (f, s) in fast.frames.iter().zip(&slow.frames) {
                prop_assert_eq!((f.x, f.y), (s.x, s.y));
                prop_assert!((f.norm - s.norm).abs() <= 1e-4 * s.norm.abs().max(1e-3));
            }
            for (f, s) in fast.descriptors.iter().zip(&slow.descriptors) {
                prop_assert!((f - s).abs() < 0.05, "{} vs {}", f, s);
            }
        }
    }
}
