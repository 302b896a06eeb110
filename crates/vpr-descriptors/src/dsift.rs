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
//! A test-only `reference` module holds plain versions (direct triangular sums in f64) the optimised ones are
//! property-tested against; `tests/fixtures/dsift/` compares both with cyvlfeat.

#[cfg(target_arch = "x86_64")]
mod avx512;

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
// Used only by the reference oracle of the tests.
#[cfg(test)]
fn gradient_planes(im: &GreyImage) -> Vec<Vec<f32>> {
    let (w, h) = (im.width, im.height);
    let mut planes = vec![vec![0f32; w * h]; ORIENTATIONS];
    let mut px = [0f32; ORIENTATIONS];
    for y in 0..h {
        for x in 0..w {
            gradient_at(im, x, y, &mut px);
            for (plane, &v) in planes.iter_mut().zip(&px) {
                plane[y * w + x] = v;
            }
        }
    }
    planes
}

/// Columns of a strip binned together: 32 pixels of 8 orientations, 256 lanes of one row.
const STRIP: usize = 32;

/// The buffers of one dense SIFT pass, kept for the next pass and the next image (see
/// [`with_workspace`]): at 640×480 they are some 10 MB, which fresh allocations would fault
/// in and clear for every pass. Every buffer is written in full before it is read.
#[derive(Debug, Default)]
struct Workspace {
    /// The smoothed image of PHOW's pass and the smoothing's intermediate rows.
    smoothed: Vec<f32>,
    smooth_y: Vec<f32>,
    smooth_acc: Vec<f64>,
    smooth_line: Vec<f64>,
    /// A column strip's gradient, the running sums of the triangle filter, the rows binned
    /// along y, and the binned pixels descriptors read.
    strip: Vec<f32>,
    sums: Vec<f32>,
    ybinned: Vec<f32>,
    pixels: Vec<f32>,
    /// One row of descriptors and their sums.
    raw: Vec<f32>,
    masses: Vec<f32>,
    norms: Vec<f32>,
}

/// `v` at least `n` long (new values zero, old ones kept), its first `n` values.
fn at_least<T: Clone + Default>(v: &mut Vec<T>, n: usize) -> &mut [T] {
    if v.len() < n {
        v.resize(n, T::default());
    }
    &mut v[..n]
}

/// Runs `f` with a workspace from a small pool shared by all threads (one is made when the
/// pool is empty, and at most [`POOL`] are kept).
fn with_workspace<R>(f: impl FnOnce(&mut Workspace) -> R) -> R {
    static WORKSPACES: std::sync::Mutex<Vec<Workspace>> = std::sync::Mutex::new(Vec::new());
    let taken = WORKSPACES.lock().ok().and_then(|mut pool| pool.pop());
    let mut ws = taken.unwrap_or_default();
    let r = f(&mut ws);
    if let Ok(mut pool) = WORKSPACES.lock()
        && pool.len() < POOL
    {
        pool.push(ws);
    }
    r
}

/// Workspaces kept for reuse.
const POOL: usize = 16;

/// `vl_imconvcoltri_f` with step 1 and padding by continuity, on `L` independent lanes at
/// once: `src` holds `n` rows of `L` values and every lane is convolved along the rows by the
/// unit-sum triangle of half width `delta`. Each lane sees VLFeat's own f32 operations in
/// VLFeat's order (two running sums), so the results are VLFeat's bit for bit; the four
/// passes after the first are fused into one, which reads every value it needs before it
/// changes it. `emit(y, row)` receives output row `y` for every `y` with `needed[y]`.
#[inline(always)]
fn conv_tri_lanes<const L: usize>(
    src: &[f32],
    n: usize,
    delta: usize,
    needed: &[bool],
    buf: &mut Vec<f32>,
    mut emit: impl FnMut(usize, &[f32; L]),
) {
    let d = delta;
    let scale = (1.0 / (delta as f64 * delta as f64)) as f32;
    // Every row of the buffer is written before it is read: no need to clear it.
    if buf.len() < (n + d) * L {
        buf.resize((n + d) * L, 0.0);
    }
    // Row y of the buffer, for y in −d..n, lives at rows[y + d].
    let (rows, _) = buf[..(n + d) * L].as_chunks_mut::<L>();
    let (src_rows, _) = src.as_chunks::<L>();
    rows[n - 1 + d] = src_rows[n - 1];
    for y in (0..n - 1).rev() {
        for i in 0..L {
            rows[y + d][i] = rows[y + 1 + d][i] + src_rows[y][i];
        }
    }
    for y in (0..d).rev() {
        for i in 0..L {
            rows[y][i] = rows[y + 1][i] + src_rows[0][i];
        }
    }
    let last = rows[n - 1 + d];
    let mut out = [0f32; L];
    // Buffer index t = y + d runs over y = −d..n.
    for t in 0..n + d {
        let y = t as isize - d as isize;
        if t < n {
            // y < n − d: subtract the value d rows on, not yet changed.
            let (lo, hi) = rows.split_at_mut(t + d);
            for i in 0..L {
                lo[t][i] -= hi[0][i];
            }
        } else {
            let k = (n as isize - d as isize - y) as f32;
            for i in 0..L {
                rows[t][i] -= last[i] * k;
            }
        }
        if t > 0 {
            let (lo, hi) = rows.split_at_mut(t);
            for i in 0..L {
                hi[0][i] += lo[t - 1][i];
            }
        }
        if y >= 0 && needed[y as usize] {
            for i in 0..L {
                out[i] = scale * (rows[t][i] - rows[t - d][i]);
            }
            emit(y as usize, &out);
        }
    }
}

/// One pixel's gradient split between its two nearest orientation bins
/// (`vl_dsift_process`'s first loop), written as 8 values.
#[inline(always)]
fn gradient_at(im: &GreyImage, x: usize, y: usize, out: &mut [f32; ORIENTATIONS]) {
    let (w, h) = (im.width, im.height);
    let at = |x: usize, y: usize| im.data[y * w + x];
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
    let scale = ORIENTATIONS as f64 / std::f64::consts::TAU;
    let angle = fast_atan2(gy, gx);
    let modulus = fast_sqrt(gx * gx + gy * gy);
    let nt = (f64::from(mod_2pi(angle)) * scale) as f32;
    let bint = nt.floor();
    let r = nt - bint;
    let b = bint as usize;
    *out = [0.0; ORIENTATIONS];
    out[b % ORIENTATIONS] = (1.0 - r) * modulus;
    out[(b + 1) % ORIENTATIONS] = r * modulus;
}

/// Where the binned gradient of one pass lies in the workspace's `pixels`: for every needed
/// row `y` (`row_of[y]`) and column `x` (`col_of[x]`), the 8 orientation values side by side
/// at pixel `row_of[y]·cols + col_of[x]`.
struct Binned {
    cols: usize,
    row_of: Vec<usize>,
    col_of: Vec<usize>,
}

/// Positions of a mask's set entries, `usize::MAX` elsewhere, and their number.
fn index_of(needed: &[bool]) -> (Vec<usize>, usize) {
    let mut n = 0;
    let of = needed
        .iter()
        .map(|&b| {
            if b {
                n += 1;
                n - 1
            } else {
                usize::MAX
            }
        })
        .collect();
    (of, n)
}

/// Every orientation plane of `image` convolved by the triangle of half width `bs` along y,
/// then x, kept at the needed pixels. Column strips of [`STRIP`] pixels keep the y pass in
/// the cache; the x pass then runs row by row on 8 lanes.
#[inline(always)]
fn bin(
    image: &GreyImage,
    bs: usize,
    rows_needed: &[bool],
    cols_needed: &[bool],
    simd: bool,
    ws: &mut Workspace,
) -> Binned {
    let (w, h) = (image.width, image.height);
    let (row_of, nr) = index_of(rows_needed);
    let (col_of, nc) = index_of(cols_needed);
    const LANES: usize = STRIP * ORIENTATIONS;
    // Rows binned along y, full width: the input of the x pass.
    let ybinned = at_least(&mut ws.ybinned, nr * w * ORIENTATIONS);
    let strip = at_least(&mut ws.strip, h * LANES);
    let buf = &mut ws.sums;
    for x0 in (0..w).step_by(STRIP) {
        let sw = STRIP.min(w - x0);
        // Interior columns sixteen at a time; the image's first and last columns (one-sided
        // differences) one by one.
        let (inner0, inner1) = (x0.max(1), (x0 + sw).min(w.saturating_sub(1)).max(x0.max(1)));
        for y in 0..h {
            let (row, _) = strip[y * LANES..(y + 1) * LANES].as_chunks_mut::<ORIENTATIONS>();
            row[sw..]
                .iter_mut()
                .for_each(|px| *px = [0.0; ORIENTATIONS]);
            let mut done = inner0;
            #[cfg(target_arch = "x86_64")]
            if simd && inner1 > inner0 {
                let line = |y: usize| &image.data[y * w..(y + 1) * w];
                let (prev, next, ky) = if h == 1 {
                    (line(y), line(y), 0.5)
                } else if y == 0 {
                    (line(0), line(1), 1.0)
                } else if y == h - 1 {
                    (line(y - 1), line(y), 1.0)
                } else {
                    (line(y - 1), line(y + 1), 0.5)
                };
                let out = &mut row[inner0 - x0..inner1 - x0];
                // SAFETY: `simd` is set only when `avx512::available()` holds.
                #[allow(unsafe_code)]
                let n =
                    unsafe { avx512::gradient_span(prev, line(y), next, ky, inner0, inner1, out) };
                done += n;
            }
            for x in x0..x0 + sw {
                if x < inner0 || x >= done {
                    gradient_at(image, x, y, &mut row[x - x0]);
                }
            }
        }
        conv_tri_lanes::<LANES>(strip, h, bs, rows_needed, buf, |y, out| {
            let at = (row_of[y] * w + x0) * ORIENTATIONS;
            ybinned[at..at + sw * ORIENTATIONS].copy_from_slice(&out[..sw * ORIENTATIONS]);
        });
    }
    let data = at_least(&mut ws.pixels, nr * nc * ORIENTATIONS);
    for (r, src) in ybinned.chunks_exact(w * ORIENTATIONS).enumerate() {
        let dst = &mut data[r * nc * ORIENTATIONS..(r + 1) * nc * ORIENTATIONS];
        conv_tri_lanes::<ORIENTATIONS>(src, w, bs, cols_needed, buf, |x, out| {
            let at = col_of[x] * ORIENTATIONS;
            dst[at..at + ORIENTATIONS].copy_from_slice(out);
        });
    }
    Binned {
        cols: nc,
        row_of,
        col_of,
    }
}

/// Sixteen running sums of `f(v)` over a descriptor, added pairwise: a fixed order that
/// vectorises.
#[inline(always)]
fn lanes_sum(d: &[f32; DIM], f: impl Fn(f32) -> f32) -> f32 {
    let mut acc = [0f32; 16];
    for c in d.chunks_exact(16) {
        for i in 0..16 {
            acc[i] += f(c[i]);
        }
    }
    crate::lanes::sum_halves(acc)
}

/// [`finish`] of one descriptor with vectorised sums (the order of the additions differs
/// from VLFeat's sequential loops by rounding only); returns its mass.
#[inline(always)]
fn finish_one(d: &mut [f32; DIM]) -> f32 {
    let mass = lanes_sum(d, |v| v);
    let inv = 1.0 / (fast_sqrt(lanes_sum(d, |v| v * v)) + EPSILON_F);
    d.iter_mut().for_each(|v| *v = (*v * inv).min(0.2));
    let inv = 1.0 / (fast_sqrt(lanes_sum(d, |v| v * v)) + EPSILON_F);
    d.iter_mut()
        .for_each(|v| *v = (512.0 * (*v * inv)).min(255.0));
    mass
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
// Used only by the reference oracle of the tests.
#[cfg(test)]
fn normalise(h: &mut [f32]) {
    let ss: f32 = h.iter().map(|v| v * v).sum();
    let norm = fast_sqrt(ss) + EPSILON_F;
    h.iter_mut().for_each(|v| *v /= norm);
}

/// Mass, normalisation, clipping and the wrappers' `min(512·h, 255)` of raw descriptors.
// Used only by the reference oracle of the tests.
#[cfg(test)]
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
    let mut out = DenseSift::default();
    dsift_rows(image, geom, bounds, |frames, descriptors| {
        out.frames.extend_from_slice(frames);
        out.descriptors.extend_from_slice(descriptors);
    });
    out
}

/// [`dsift`] one row of frames at a time: `sink(frames, descriptors)` receives each row's
/// frames (left to right) and their descriptors (`frames.len() × DIM`), rows from the top,
/// so that a caller that aggregates never holds every descriptor at once.
pub fn dsift_rows(
    image: &GreyImage,
    geom: &DsiftGeometry,
    bounds: Bounds,
    mut sink: impl FnMut(&[Frame], &[f32]),
) {
    with_workspace(|ws| dsift_rows_in(image, geom, bounds, &mut sink, ws));
}

/// [`dsift_rows`] with the buffers of `ws`, in AVX-512 where the processor has it.
fn dsift_rows_in(
    image: &GreyImage,
    geom: &DsiftGeometry,
    bounds: Bounds,
    sink: &mut dyn FnMut(&[Frame], &[f32]),
    ws: &mut Workspace,
) {
    #[cfg(target_arch = "x86_64")]
    if avx512::available() {
        // SAFETY: the processor has AVX-512F and DQ, checked just above.
        #[allow(unsafe_code)]
        unsafe {
            dsift_rows_avx512(image, geom, bounds, sink, ws)
        };
        return;
    }
    dsift_rows_body(image, geom, bounds, sink, false, ws);
}

/// [`dsift_rows_body`] compiled for AVX-512 (the same operations on wider registers).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq")]
fn dsift_rows_avx512(
    image: &GreyImage,
    geom: &DsiftGeometry,
    bounds: Bounds,
    sink: &mut dyn FnMut(&[Frame], &[f32]),
    ws: &mut Workspace,
) {
    dsift_rows_body(image, geom, bounds, sink, true, ws);
}

/// The work of [`dsift_rows`].
#[inline(always)]
fn dsift_rows_body(
    image: &GreyImage,
    geom: &DsiftGeometry,
    bounds: Bounds,
    sink: &mut dyn FnMut(&[Frame], &[f32]),
    simd: bool,
    ws: &mut Workspace,
) {
    let (w, h) = (image.width, image.height);
    let (xs, ys) = frame_corners(geom, bounds);
    if w == 0 || h == 0 || xs.is_empty() || ys.is_empty() || bounds.max_x >= w || bounds.max_y >= h
    {
        return;
    }
    let bs = geom.bin_size;
    let weights: Vec<f32> = (0..SPATIAL)
        .map(|b| bin_window_mean(bs, b, geom.window_size) * bs as f32)
        .collect();
    let mut wgt = [0f32; SPATIAL * SPATIAL];
    for by in 0..SPATIAL {
        for bx in 0..SPATIAL {
            wgt[bx + by * SPATIAL] = weights[bx] * weights[by];
        }
    }
    // Descriptors read the binned planes only at the bins' pixels.
    let mut rows_needed = vec![false; h];
    let mut cols_needed = vec![false; w];
    for b in 0..SPATIAL {
        ys.iter().for_each(|&y| rows_needed[y + b * bs] = true);
        xs.iter().for_each(|&x| cols_needed[x + b * bs] = true);
    }
    let binned = bin(image, bs, &rows_needed, &cols_needed, simd, ws);
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `simd` is set only when `avx512::available()` holds.
    #[allow(unsafe_code)]
    let weights512 = simd.then(|| unsafe { avx512::weights(&wgt) });
    let half = 0.5 * (bs * (SPATIAL - 1)) as f32;
    let side = (bs * (SPATIAL - 1) + 1) as f32;
    let area = side * side;
    let mut frames = Vec::with_capacity(xs.len());
    let raw = at_least(&mut ws.raw, xs.len() * DIM);
    // Where each frame column's four bins lie in a row of the binned pixels.
    let cols_at: Vec<[usize; SPATIAL]> = xs
        .iter()
        .map(|&fx| std::array::from_fn(|bx| binned.col_of[fx + bx * bs]))
        .collect();
    let (pixels, _) = ws.pixels.as_chunks::<ORIENTATIONS>();
    let (masses, scratch) = (&mut ws.masses, &mut ws.norms);
    for &fy in &ys {
        frames.clear();
        let rows_at: [usize; SPATIAL] =
            std::array::from_fn(|by| binned.row_of[fy + by * bs] * binned.cols);
        let (descriptors, _) = raw.as_chunks_mut::<DIM>();
        #[cfg(target_arch = "x86_64")]
        if let Some(w512) = &weights512 {
            // SAFETY: `weights512` exists only when `avx512::available()` holds.
            #[allow(unsafe_code)]
            unsafe {
                avx512::describe_row(
                    pixels,
                    &rows_at,
                    &cols_at,
                    w512,
                    descriptors,
                    masses,
                    scratch,
                )
            };
            frames.extend(xs.iter().zip(masses.iter()).map(|(&fx, &mass)| Frame {
                x: fx as f32 + half,
                y: fy as f32 + half,
                norm: mass / area,
            }));
            sink(&frames, raw);
            continue;
        }
        for ((&fx, cols), d) in xs.iter().zip(&cols_at).zip(descriptors) {
            for by in 0..SPATIAL {
                for bx in 0..SPATIAL {
                    let bin = bx + by * SPATIAL;
                    let src = &pixels[rows_at[by] + cols[bx]];
                    let slots = &mut d[bin * ORIENTATIONS..(bin + 1) * ORIENTATIONS];
                    for (slot, &v) in slots.iter_mut().zip(src) {
                        *slot = wgt[bin] * v;
                    }
                }
            }
            let mass = finish_one(d);
            frames.push(Frame {
                x: fx as f32 + half,
                y: fy as f32 + half,
                norm: mass / area,
            });
        }
        sink(&frames, raw);
    }
}

/// scipy's `ndimage.gaussian_filter(image, sigma)` for an f32 image: a kernel of radius
/// `⌊4σ + 0.5⌋` normalised in f64, `reflect` borders, along y then x, each pass summed in f64
/// as scipy's symmetric correlation does and rounded to f32.
pub fn gaussian_smooth(image: &GreyImage, sigma: f64) -> GreyImage {
    let mut ws = Workspace::default();
    let data = smooth_in(image, sigma, &mut ws).to_vec();
    GreyImage {
        width: image.width,
        height: image.height,
        data,
    }
}

/// The kernel half (centre first) of [`gaussian_smooth`]: radius `⌊4σ + 0.5⌋`, normalised
/// in f64.
fn gaussian_kernel(sigma: f64) -> Vec<f64> {
    let radius = (4.0 * sigma + 0.5) as usize;
    let mut k: Vec<f64> = (0..=radius)
        .map(|i| (-0.5 / (sigma * sigma) * (i * i) as f64).exp())
        .collect();
    let sum = k[0] + 2.0 * k[1..].iter().sum::<f64>();
    k.iter_mut().for_each(|v| *v /= sum);
    k
}

/// [`gaussian_smooth`] into the workspace's `smoothed` buffer (returned).
fn smooth_in<'w>(image: &GreyImage, sigma: f64, ws: &'w mut Workspace) -> &'w [f32] {
    let (w, h) = (image.width, image.height);
    if sigma <= 0.0 || w == 0 || h == 0 {
        let out = at_least(&mut ws.smoothed, w * h);
        out.copy_from_slice(&image.data);
        return out;
    }
    let k = gaussian_kernel(sigma);
    #[cfg(target_arch = "x86_64")]
    if crate::simd::detected!("avx512f") {
        // SAFETY: the processor has AVX-512F, checked just above.
        #[allow(unsafe_code)]
        unsafe {
            smooth_avx512(image, &k, ws)
        };
        return &ws.smoothed[..w * h];
    }
    smooth_body(image, &k, ws);
    &ws.smoothed[..w * h]
}

/// [`smooth_body`] compiled for AVX-512.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn smooth_avx512(image: &GreyImage, k: &[f64], ws: &mut Workspace) {
    smooth_body(image, k, ws)
}

/// The two passes of [`gaussian_smooth`] with kernel half `k` (centre first), into
/// `ws.smoothed`. Each output value is summed exactly as scipy sums it (centre times `k[0]`,
/// then each symmetric pair's sum times `k[j]`, j rising); the loops run across pixels so
/// that they vectorise.
#[inline(always)]
fn smooth_body(image: &GreyImage, k: &[f64], ws: &mut Workspace) {
    let (w, h) = (image.width, image.height);
    let radius = k.len() - 1;
    let reflect = |i: isize, n: usize| -> usize {
        let n = n as isize;
        let period = 2 * n;
        let mut m = i.rem_euclid(period);
        if m >= n {
            m = period - 1 - m;
        }
        m as usize
    };
    // Along y: whole rows at a time.
    let row = |y: usize| &image.data[y * w..(y + 1) * w];
    let ys = at_least(&mut ws.smooth_y, w * h);
    let acc = at_least(&mut ws.smooth_acc, w);
    for y in 0..h {
        for (a, &v) in acc.iter_mut().zip(row(y)) {
            *a = f64::from(v) * k[0];
        }
        for (j, &kj) in k.iter().enumerate().skip(1) {
            let up = row(reflect(y as isize - j as isize, h));
            let down = row(reflect((y + j) as isize, h));
            for ((a, &u), &d) in acc.iter_mut().zip(up).zip(down) {
                *a += (f64::from(d) + f64::from(u)) * kj;
            }
        }
        for (o, &a) in ys[y * w..(y + 1) * w].iter_mut().zip(acc.iter()) {
            *o = a as f32;
        }
    }
    // Along x: each row padded by reflection, then every output at once per tap.
    let xs = at_least(&mut ws.smoothed, w * h);
    let line = at_least(&mut ws.smooth_line, w + 2 * radius);
    for y in 0..h {
        let src = &ys[y * w..(y + 1) * w];
        for (j, v) in line.iter_mut().enumerate() {
            *v = f64::from(src[reflect(j as isize - radius as isize, w)]);
        }
        for (a, &v) in acc.iter_mut().zip(&line[radius..radius + w]) {
            *a = v * k[0];
        }
        for (j, &kj) in k.iter().enumerate().skip(1) {
            let right = &line[radius + j..radius + j + w];
            let left = &line[radius - j..radius - j + w];
            for ((a, &r), &l) in acc.iter_mut().zip(right).zip(left) {
                *a += (r + l) * kj;
            }
        }
        for (o, &a) in xs[y * w..(y + 1) * w].iter_mut().zip(acc.iter()) {
            *o = a as f32;
        }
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
    let mut passes = vec![DenseSift::default(); options.sizes.len()];
    phow_rows(image, options, |pass, frames, descriptors| {
        let out = &mut passes[pass];
        out.frames.extend_from_slice(frames);
        let at = out.descriptors.len();
        out.descriptors.extend_from_slice(descriptors);
        for (f, d) in frames
            .iter()
            .zip(out.descriptors[at..].chunks_exact_mut(DIM))
        {
            if f.norm < options.contrast_threshold {
                d.iter_mut().for_each(|v| *v = 0.0);
            }
        }
    });
    passes
}

/// [`phow`] one row of frames at a time, as [`dsift_rows`]: `sink(pass, frames, descriptors)`
/// with the pass's index in `options.sizes`. Descriptors of contrast below the threshold are
/// passed as computed (their frames' `norm` tells them apart).
pub fn phow_rows(
    image: &GreyImage,
    options: &PhowOptions,
    mut sink: impl FnMut(usize, &[Frame], &[f32]),
) {
    let max = options.sizes.iter().copied().max().unwrap_or(0);
    with_workspace(|ws| {
        for (pass, &s) in options.sizes.iter().enumerate() {
            let off = phow_offset(max, s);
            smooth_in(image, s as f64 / options.magnif, ws);
            // The smoothed image leaves the workspace while dense SIFT uses the rest of it.
            let mut data = std::mem::take(&mut ws.smoothed);
            data.truncate(image.width * image.height);
            let smoothed = GreyImage {
                width: image.width,
                height: image.height,
                data,
            };
            let mut bounds = Bounds::whole(image);
            bounds.min_x = off;
            bounds.min_y = off;
            let geom = DsiftGeometry {
                bin_size: s,
                step: options.step,
                window_size: options.window_size,
            };
            dsift_rows_in(
                &smoothed,
                &geom,
                bounds,
                &mut |frames, descriptors| sink(pass, frames, descriptors),
                ws,
            );
            ws.smoothed = smoothed.data;
        }
    });
}

/// `vl_phow`'s frame offset for bin size `s` when the largest is `max`, 0-based.
pub fn phow_offset(max: usize, s: usize) -> usize {
    // MATLAB: off = floor(1 + 3/2 * (max - s)), 1-based.
    (3 * (max - s)) / 2
}

/// Plain versions of the kernels: the triangular convolution as direct sums in f64 with
/// clamped indices, the gradient and normalisation as in the optimised path. The oracle of
/// this module's tests, compiled for them alone.
#[cfg(test)]
mod reference {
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
    fn simd_kernels_give_the_scalar_bits() {
        // Borders, a width that is not a multiple of 16 and every bin size of PHOW.
        let im = random_image(71, 45, 9);
        for bin_size in [1, 4, 6, 8, 10] {
            let g = DsiftGeometry {
                bin_size,
                step: 2,
                window_size: 1.5,
            };
            let b = Bounds::whole(&im);
            let fast = dsift(&im, &g, b);
            let mut plain = DenseSift::default();
            dsift_rows_body(
                &im,
                &g,
                b,
                &mut |f: &[Frame], d: &[f32]| {
                    plain.frames.extend_from_slice(f);
                    plain.descriptors.extend_from_slice(d);
                },
                false,
                &mut Workspace::default(),
            );
            assert!(!fast.frames.is_empty());
            assert_eq!(fast, plain, "bin size {bin_size}");
        }
        let sm = gaussian_smooth(&im, 1.3);
        let mut ws = Workspace::default();
        smooth_body(&im, &gaussian_kernel(1.3), &mut ws);
        assert_eq!(sm.data, ws.smoothed);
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
