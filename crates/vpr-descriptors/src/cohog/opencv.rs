//! Bit-faithful ports of the few OpenCV 4 routines that CoHOG's Python pipeline calls:
//! `cvtColor(BGR2GRAY)`, `resize(INTER_LINEAR)` on 8-bit and float64 images, and the
//! `fastAtan2` approximation behind `cv2.phase`.

/// OpenCV's fixed-point BGR→gray of 8-bit pixels: `(4899·R + 9617·G + 1868·B + 2¹³) >> 14`.
pub fn gray_from_rgb(r: u8, g: u8, b: u8) -> u8 {
    ((u32::from(r) * 4899 + u32::from(g) * 9617 + u32::from(b) * 1868 + (1 << 13)) >> 14) as u8
}

/// `INTER_RESIZE_COEF_BITS` of OpenCV's fixed-point linear resize.
const COEF_BITS: u32 = 11;
const COEF_SCALE: f32 = (1 << COEF_BITS) as f32;

/// One axis of OpenCV's linear-resize tables: for each destination index the two source
/// indices and the weight `f` of the second, computed as `resize()` does (in float, from
/// `scale = 1 / (dst / src)`). Horizontally (`clamp_weight`) a tap left of the first or right
/// of the last pixel is clamped to that pixel with weight 0; vertically OpenCV keeps the weight
/// and only clamps the row indices, so both taps read the border row.
fn linear_taps(src: usize, dst: usize, clamp_weight: bool) -> Vec<(usize, usize, f32)> {
    let inv_scale = dst as f64 / src as f64;
    let scale = 1.0 / inv_scale;
    let last = src as i64 - 1;
    (0..dst)
        .map(|d| {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let s = f.floor();
            let (mut sx, mut fx) = (s as i64, f - s);
            if clamp_weight {
                if sx < 0 {
                    sx = 0;
                    fx = 0.0;
                }
                if sx >= last {
                    sx = last;
                    fx = 0.0;
                }
            }
            (
                sx.clamp(0, last) as usize,
                (sx + 1).clamp(0, last) as usize,
                fx,
            )
        })
        .collect()
}

/// `saturate_cast<short>(v * INTER_RESIZE_COEF_SCALE)`: round half to even.
fn fixed_coef(v: f32) -> i32 {
    (v * COEF_SCALE).round_ties_even() as i32
}

/// `cv2.resize(src, (dw, dh))` (INTER_LINEAR) of a row-major 8-bit `sw`×`sh` image.
///
/// Reproduces OpenCV's fixed-point arithmetic: 11-bit weights, an exact integer horizontal pass,
/// and the vertical pass of `VResizeLinearVec_32s8u` (`((S0>>4)·b0>>16) + ((S1>>4)·b1>>16)`,
/// rounded by 2 bits; OpenCV covers row tails with the same vector arithmetic — checked
/// against cv2 on 100- and 512-wide rows). An exact 2× downscale is INTER_AREA, as in OpenCV, and an
/// unchanged size is a copy.
pub fn resize_u8(src: &[u8], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<u8> {
    assert_eq!(src.len(), sw * sh);
    if (sw, sh) == (dw, dh) {
        return src.to_vec();
    }
    if sw == 2 * dw && sh == 2 * dh {
        // `is_area_fast` with integer scale 2: OpenCV switches INTER_LINEAR to INTER_AREA.
        let mut out = vec![0u8; dw * dh];
        for y in 0..dh {
            let (r0, r1) = (&src[2 * y * sw..], &src[(2 * y + 1) * sw..]);
            for x in 0..dw {
                let s = u32::from(r0[2 * x])
                    + u32::from(r0[2 * x + 1])
                    + u32::from(r1[2 * x])
                    + u32::from(r1[2 * x + 1]);
                out[y * dw + x] = ((s + 2) >> 2) as u8;
            }
        }
        return out;
    }
    let xt: Vec<(usize, usize, i32, i32)> = linear_taps(sw, dw, true)
        .into_iter()
        .map(|(s0, s1, f)| (s0, s1, fixed_coef(1.0 - f), fixed_coef(f)))
        .collect();
    let yt = linear_taps(sh, dh, false);
    let hresize = |row: &[u8], out: &mut [i32]| {
        for (o, &(s0, s1, a0, a1)) in out.iter_mut().zip(&xt) {
            *o = i32::from(row[s0]) * a0 + i32::from(row[s1]) * a1;
        }
    };
    let mut out = vec![0u8; dw * dh];
    let (mut h0, mut h1) = (vec![0i32; dw], vec![0i32; dw]);
    let mut cached = (usize::MAX, usize::MAX);
    for (y, &(sy, sy1, fy)) in yt.iter().enumerate() {
        if cached != (sy, sy1) {
            hresize(&src[sy * sw..(sy + 1) * sw], &mut h0);
            hresize(&src[sy1 * sw..(sy1 + 1) * sw], &mut h1);
            cached = (sy, sy1);
        }
        let (b0, b1) = (fixed_coef(1.0 - fy), fixed_coef(fy));
        let row = &mut out[y * dw..(y + 1) * dw];
        for x in 0..dw {
            let t = (((h0[x] >> 4) * b0) >> 16) + (((h1[x] >> 4) * b1) >> 16);
            row[x] = ((t + 2) >> 2).clamp(0, 255) as u8;
        }
    }
    out
}

/// `cv2.resize(src, (dw, dh))` (INTER_LINEAR) of a row-major float64 image: float weights,
/// `S0·a0 + S1·a1` horizontally then vertically, in double.
pub fn resize_f64(src: &[f64], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<f64> {
    assert_eq!(src.len(), sw * sh);
    if (sw, sh) == (dw, dh) {
        return src.to_vec();
    }
    let xt = linear_taps(sw, dw, true);
    let yt = linear_taps(sh, dh, false);
    let mut horiz = vec![0f64; sh * dw];
    for y in 0..sh {
        let row = &src[y * sw..(y + 1) * sw];
        for (o, &(s0, s1, f)) in horiz[y * dw..(y + 1) * dw].iter_mut().zip(&xt) {
            *o = row[s0] * f64::from(1.0 - f) + row[s1] * f64::from(f);
        }
    }
    let mut out = vec![0f64; dw * dh];
    for (y, &(sy, sy1, fy)) in yt.iter().enumerate() {
        let (b0, b1) = (f64::from(1.0 - fy), f64::from(fy));
        let (r0, r1) = (
            &horiz[sy * dw..(sy + 1) * dw],
            &horiz[sy1 * dw..(sy1 + 1) * dw],
        );
        for ((o, &a), &b) in out[y * dw..(y + 1) * dw].iter_mut().zip(r0).zip(r1) {
            *o = a * b0 + b * b1;
        }
    }
    out
}

const RAD2DEG: f32 = (180.0 / std::f64::consts::PI) as f32;
const P1: f32 = 0.999_787_87_f32 * RAD2DEG;
const P3: f32 = -0.325_808_4_f32 * RAD2DEG;
const P5: f32 = 0.155_578_65_f32 * RAD2DEG;
const P7: f32 = -0.044_326_556_f32 * RAD2DEG;

/// OpenCV's `fastAtan2(y, x)` in degrees, [0, 360], as its SIMD path (`v_atan_f32`) computes
/// it: a degree-7 odd polynomial evaluated with fused multiply-adds (`v_fma` on AVX2), about
/// 0.3° accurate. `cv2.phase` on float64 input casts to float32 and calls this. (OpenCV runs a
/// scalar, unfused version on inputs shorter than two vectors, never the case here.)
#[inline(always)]
pub fn fast_atan2_deg(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let c = ax.min(ay) / (ax.max(ay) + f64::EPSILON as f32);
    let cc = c * c;
    let mut a = cc.mul_add(P7, P5).mul_add(cc, P3).mul_add(cc, P1) * c;
    if ax < ay {
        a = 90.0 - a;
    }
    if x < 0.0 {
        a = 180.0 - a;
    }
    if y < 0.0 {
        a = 360.0 - a;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coefficients_are_opencvs_float_products() {
        // The constants are `0.9997878412794807f * (float)(180/CV_PI)` etc., float products.
        assert_eq!(
            P1,
            (0.9997878412794807_f64 as f32) * (180.0 / std::f64::consts::PI) as f32
        );
        assert_eq!(P7, (-0.04432655554792128_f64 as f32) * RAD2DEG);
    }

    #[test]
    fn fast_atan_is_close_to_atan2_and_wraps_at_360() {
        for i in 0..3600 {
            let t = (i as f64 / 10.0).to_radians();
            let (y, x) = (t.sin() as f32 * 7.0, t.cos() as f32 * 7.0);
            let a = fast_atan2_deg(y, x) as f64;
            let d = (a - i as f64 / 10.0).rem_euclid(360.0);
            assert!(d.min(360.0 - d) < 0.02, "{i}: {a}");
        }
        assert_eq!(fast_atan2_deg(0.0, 0.0), 0.0);
        assert_eq!(fast_atan2_deg(-1e-9, 5.0), 360.0);
    }

    #[test]
    fn resize_keeps_flat_images_flat_and_copies_same_size() {
        let flat = vec![77u8; 13 * 7];
        assert!(resize_u8(&flat, 13, 7, 40, 31).iter().all(|&v| v == 77));
        assert!(resize_u8(&flat, 13, 7, 5, 3).iter().all(|&v| v == 77));
        let f = vec![1.5f64; 10 * 10];
        // Float weights `1 - f` and `f` need not sum to exactly 1, in OpenCV too.
        assert!(
            resize_f64(&f, 10, 10, 37, 23)
                .iter()
                .all(|&v| (v - 1.5).abs() < 1e-6)
        );
        let img: Vec<u8> = (0..64u8).collect();
        assert_eq!(resize_u8(&img, 8, 8, 8, 8), img);
        assert_eq!(gray_from_rgb(10, 10, 10), 10);
        assert_eq!(gray_from_rgb(255, 255, 255), 255);
    }
}
