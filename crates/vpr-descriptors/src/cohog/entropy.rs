//! Local Shannon entropy of an 8-bit image over a disk, as
//! `skimage.filters.rank.entropy(image, disk(radius))`, with a sliding-window histogram.
//!
//! skimage counts only the disk pixels inside the image (the neighbourhood shrinks at the
//! borders) and returns `-Σ p·log₂ p` in bits over that population.

/// Half-widths of `skimage.morphology.disk(radius)` per row offset `dy ∈ [-radius, radius]`:
/// the disk holds `(dx, dy)` with `dx² + dy² ≤ radius²`.
pub fn disk_half_widths(radius: usize) -> Vec<usize> {
    let r = radius as i64;
    (-r..=r)
        .map(|dy| {
            (0..=r)
                .rev()
                .find(|dx| dx * dx + dy * dy <= r * r)
                .unwrap_or(0) as usize
        })
        .collect()
}

/// The entropy map (bits, row-major `w`×`h`) of `pixels` over `disk(radius)`.
///
/// Each row keeps a 256-bin histogram and `S = Σ n·ln n` as the disk slides right, so a step
/// costs the disk's two edges instead of its area; the entropy is
/// `(N·ln N − S) / (N·ln 2)` for a population of N pixels.
pub fn entropy_map(pixels: &[u8], w: usize, h: usize, radius: usize) -> Vec<f64> {
    assert_eq!(pixels.len(), w * h);
    let half = disk_half_widths(radius);
    let max_pop = half.iter().map(|&hw| 2 * hw + 1).sum::<usize>();
    // n·ln n for every count a histogram bin can reach.
    let nln: Vec<f64> = (0..=max_pop)
        .map(|n| {
            if n == 0 {
                0.0
            } else {
                n as f64 * (n as f64).ln()
            }
        })
        .collect();
    let mut out = vec![0f64; w * h];
    let mut hist = [0u32; 256];
    let r = radius as i64;
    for y in 0..h as i64 {
        hist.fill(0);
        let (mut pop, mut s) = (0usize, 0f64);
        let mut add = |hist: &mut [u32; 256], v: u8, sign: i32| {
            let n = hist[v as usize] as usize;
            if sign > 0 {
                s += nln[n + 1] - nln[n];
                hist[v as usize] += 1;
                pop += 1;
            } else {
                s += nln[n - 1] - nln[n];
                hist[v as usize] -= 1;
                pop -= 1;
            }
            (pop, s)
        };
        let mut state = (0usize, 0f64);
        // The disk at x = 0.
        for (k, &hw) in half.iter().enumerate() {
            let yy = y + k as i64 - r;
            if yy < 0 || yy >= h as i64 {
                continue;
            }
            let row = &pixels[yy as usize * w..(yy as usize + 1) * w];
            for &v in &row[..(hw + 1).min(w)] {
                state = add(&mut hist, v, 1);
            }
        }
        for x in 0..w as i64 {
            if x > 0 {
                for (k, &hw) in half.iter().enumerate() {
                    let yy = y + k as i64 - r;
                    if yy < 0 || yy >= h as i64 {
                        continue;
                    }
                    let row = &pixels[yy as usize * w..(yy as usize + 1) * w];
                    let (leave, enter) = (x - 1 - hw as i64, x + hw as i64);
                    if leave >= 0 {
                        state = add(&mut hist, row[leave as usize], -1);
                    }
                    if enter < w as i64 {
                        state = add(&mut hist, row[enter as usize], 1);
                    }
                }
            }
            let (n, s) = state;
            out[y as usize * w + x as usize] = if n == 0 {
                0.0
            } else {
                ((nln[n] - s) / (n as f64 * std::f64::consts::LN_2)).max(0.0)
            };
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disk5_has_81_pixels() {
        let hw = disk_half_widths(5);
        assert_eq!(hw, vec![0, 3, 4, 4, 4, 5, 4, 4, 4, 3, 0]);
        assert_eq!(hw.iter().map(|&h| 2 * h + 1).sum::<usize>(), 81);
    }

    #[test]
    fn flat_image_has_zero_entropy_and_two_levels_one_bit() {
        assert!(entropy_map(&[9; 100], 10, 10, 5).iter().all(|&e| e == 0.0));
        // A 1×2 image: each pixel's disk holds both pixels → 1 bit.
        let e = entropy_map(&[0, 255], 2, 1, 5);
        assert!(e.iter().all(|&v| (v - 1.0).abs() < 1e-12), "{e:?}");
    }
}
