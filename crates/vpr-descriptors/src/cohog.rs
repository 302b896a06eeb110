//! CoHOG (Zaffar et al., RA-L 2020) as in VPR-Bench's `VPR_Techniques/CoHOG_Python`:
//! entropy-selected HOG regions matched by convolutional max-pooled dot products.
//!
//! Describe (`compute_query_desc`): gray (OpenCV's BGR→gray), `cv2.resize` to `size`×`size`
//! (default 512, bilinear), HOG of that image ([`gradient`]: 16×16 cells, 8 bins, 2×2-cell blocks
//! at a one-cell stride, so `(size/16 − 1)²` = 961 regions of 32 values, each L2-normalised), and
//! the regions' goodness: the gray image is resized to 100×100, its entropy over `disk(5)` is
//! taken ([`entropy`]), resized back to `size`×`size`, and region `(a, b)` is good when the sum
//! of the entropy map over its 32×32 pixel window, divided by `8·(16·4·16)` = 8192, is at least
//! `entropy_threshold` (0.4).
//!
//! Descriptor row layout (length `R·32 + R` for `R` regions, 961·33 = 31 713 at 512): the `R`
//! regions' 32 values, region-major in row-major block order (region `a·n + b` for block row
//! `a`, column `b`, `n = size/16 − 1`), then `R` goodness flags (1.0 good, 0.0 not).
//!
//! Match (`conv_match_dotproduct`): for query `q` and reference `r`,
//! `score = Σᵢ gᵢ · maxⱼ qᵢ·rⱼ / Σᵢ gᵢ` over the query's good regions `i` and all reference
//! regions `j`: a GEMM of the query's good regions against the reference's regions, row
//! maxima, and their mean. A query with no good region scores 0 against everything (the
//! original divides 0 by 0).
//!
//! Python 2 arithmetic reproduced: `magic_height/cell_size - 1` (region grid) and hog.pyx's
//! `height / cell_size` (cell grid) are integer divisions, as is `angle_unit = 360/bin_size`;
//! hog.pyx's C `float` variables are float32 here too (see [`gradient`]). Degenerate inputs are
//! defined where the original is not: a black image (gamma `0/0`) has zero regions, a flat
//! image zero gradients, so zero regions and, having zero entropy, no good region.

pub mod entropy;
pub mod gradient;
pub mod opencv;
pub mod screen;

use image::{DynamicImage, GrayImage};
use ndarray::{Array2, ArrayView2, ArrayViewMut1, Axis, s};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::matching::dot_products;
use crate::technique::{MAX_SIDE, Technique};
use crate::{DescriptorError, Result};
pub use screen::{PreparedQuery, PreparedRegions, match_prepared};

/// Bumped whenever CoHOG's output changes, so cached descriptors are recomputed.
const VERSION: u32 = 1;

/// HOG cell side in pixels (`cell_size` in CoHOG.py).
pub const CELL: usize = 16;
/// Orientation bins over 0–360° (`bin_size`).
pub const BINS: usize = 8;
/// Values per region: 2×2 cells × [`BINS`].
pub const REGION_DIM: usize = 4 * BINS;
/// Side of the image whose entropy is taken (`cv2.resize(…, (100, 100))`).
pub const ENTROPY_SIDE: usize = 100;
/// Radius of the entropy disk (`disk(5)`).
pub const ENTROPY_RADIUS: usize = 5;
/// Divisor of a region's entropy-window sum: `8·(cell_size·4·cell_size)`.
const ENTROPY_NORM: f64 = (8 * (CELL * 4 * CELL)) as f64;

/// CoHOG parameters as written in a manifest, not yet checked.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CoHogParams {
    /// Side of the square working image (`magic_width`/`magic_height`); at least 32.
    pub size: u32,
    /// Entropy threshold `ET` in [0, 1]: a region is good when its mean entropy / 8 reaches it.
    pub entropy_threshold: f64,
}

impl Default for CoHogParams {
    fn default() -> Self {
        CoHogParams {
            size: 512,
            entropy_threshold: 0.4,
        }
    }
}

/// A checked CoHOG technique.
#[derive(Debug, Clone, PartialEq)]
pub struct CoHog {
    params: CoHogParams,
    /// Region grid side: `size/16 − 1` (Python 2 integer division).
    side: usize,
}

impl CoHogParams {
    /// Checks that the working size gives at least one region and the threshold is in [0, 1].
    pub fn validate(self) -> Result<CoHog> {
        let bad = |param: &str, reason: String| DescriptorError::Param {
            technique: "cohog",
            param: param.into(),
            reason,
        };
        if !(2 * CELL as u32..=MAX_SIDE).contains(&self.size) {
            return Err(bad(
                "size",
                format!(
                    "{} is outside {}..={MAX_SIDE} (two 16-pixel cells at least)",
                    self.size,
                    2 * CELL
                ),
            ));
        }
        if !(0.0..=1.0).contains(&self.entropy_threshold) {
            return Err(bad(
                "entropy_threshold",
                format!("{} is outside [0, 1]", self.entropy_threshold),
            ));
        }
        Ok(CoHog {
            params: self,
            side: self.size as usize / CELL - 1,
        })
    }
}

/// Everything CoHOG computes for one image (the descriptor and the intermediates that the
/// fidelity tests compare).
#[derive(Debug, Clone, PartialEq)]
pub struct CoHogFeatures {
    /// `regions × 32` region descriptors, row-major.
    pub regions: Vec<f32>,
    /// One flag per region: 1.0 good, 0.0 not.
    pub goodness: Vec<f32>,
    /// Each region's entropy-window sum / 8192, the value compared with the threshold.
    pub local_entropy: Vec<f64>,
    /// The 100×100 entropy map (bits) before it is resized back.
    pub entropy_small: Vec<f64>,
}

impl CoHog {
    /// Number of regions per image: `(size/16 − 1)²`.
    pub fn regions(&self) -> usize {
        self.side * self.side
    }

    /// The working size.
    pub fn size(&self) -> usize {
        self.params.size as usize
    }

    /// The image as CoHOG.py sees it after `cv2.imread(path)` + `cvtColor(BGR2GRAY)`: OpenCV's
    /// fixed-point gray of 8-bit RGB; gray images are kept; 16-bit samples keep their high
    /// byte (as imread's 8-bit conversion); alpha is dropped.
    pub fn to_gray(image: &DynamicImage) -> GrayImage {
        let (w, h) = (image.width(), image.height());
        match image {
            DynamicImage::ImageLuma8(g) => g.clone(),
            DynamicImage::ImageLumaA8(_) => image.to_luma8(),
            DynamicImage::ImageLuma16(g) => {
                GrayImage::from_raw(w, h, g.as_raw().iter().map(|&v| (v >> 8) as u8).collect())
                    .expect("same size")
            }
            DynamicImage::ImageLumaA16(_) => GrayImage::from_raw(
                w,
                h,
                image
                    .to_luma16()
                    .as_raw()
                    .iter()
                    .map(|&v| (v >> 8) as u8)
                    .collect(),
            )
            .expect("same size"),
            DynamicImage::ImageRgb16(_) | DynamicImage::ImageRgba16(_) => {
                let rgb = image.to_rgb16();
                let px = rgb.as_raw().chunks_exact(3);
                let raw = px
                    .map(|p| {
                        opencv::gray_from_rgb(
                            (p[0] >> 8) as u8,
                            (p[1] >> 8) as u8,
                            (p[2] >> 8) as u8,
                        )
                    })
                    .collect();
                GrayImage::from_raw(w, h, raw).expect("same size")
            }
            _ => {
                let rgb = image.to_rgb8();
                let raw = rgb
                    .as_raw()
                    .chunks_exact(3)
                    .map(|p| opencv::gray_from_rgb(p[0], p[1], p[2]))
                    .collect();
                GrayImage::from_raw(w, h, raw).expect("same size")
            }
        }
    }

    /// Describes an 8-bit gray image (the output of [`CoHog::to_gray`], or an exact array
    /// from OpenCV), keeping the intermediates.
    pub fn describe_gray(&self, gray: &GrayImage) -> Result<CoHogFeatures> {
        let (w, h) = (gray.width() as usize, gray.height() as usize);
        if w == 0 || h == 0 {
            return Err(DescriptorError::Image {
                technique: "cohog",
                width: gray.width(),
                height: gray.height(),
                reason: "the image is empty".into(),
            });
        }
        let size = self.size();
        let img = opencv::resize_u8(gray.as_raw(), w, h, size, size);
        let mut regions = vec![0f32; self.regions() * REGION_DIM];
        gradient::hog_blocks(&img, size, &mut regions);

        let small = opencv::resize_u8(&img, size, size, ENTROPY_SIDE, ENTROPY_SIDE);
        let entropy_small =
            entropy::entropy_map(&small, ENTROPY_SIDE, ENTROPY_SIDE, ENTROPY_RADIUS);
        let big = opencv::resize_f64(&entropy_small, ENTROPY_SIDE, ENTROPY_SIDE, size, size);
        // Sums of the entropy map over 16×16 cells; a region's 32×32 window is 2×2 of them.
        let nc = size / CELL;
        let mut cell_sums = vec![0f64; nc * nc];
        for y in 0..nc * CELL {
            let row = &big[y * size..y * size + nc * CELL];
            let sums = &mut cell_sums[(y / CELL) * nc..(y / CELL + 1) * nc];
            for (sum, chunk) in sums.iter_mut().zip(row.chunks_exact(CELL)) {
                *sum += chunk.iter().sum::<f64>();
            }
        }
        let n = self.side;
        let mut local_entropy = vec![0f64; n * n];
        for a in 0..n {
            for b in 0..n {
                let c = |i: usize, j: usize| cell_sums[i * nc + j];
                local_entropy[a * n + b] =
                    (c(a, b) + c(a, b + 1) + c(a + 1, b) + c(a + 1, b + 1)) / ENTROPY_NORM;
            }
        }
        let goodness = local_entropy
            .iter()
            .map(|&e| {
                if e >= self.params.entropy_threshold {
                    1.0
                } else {
                    0.0
                }
            })
            .collect();
        Ok(CoHogFeatures {
            regions,
            goodness,
            local_entropy,
            entropy_small,
        })
    }

    /// The regions (`R × 32`) and goodness flags (`R`) of a descriptor row.
    pub fn split_row<'a>(&self, row: &'a [f32]) -> (ArrayView2<'a, f32>, &'a [f32]) {
        let r = self.regions();
        let (regions, good) = row.split_at(r * REGION_DIM);
        (
            ArrayView2::from_shape((r, REGION_DIM), regions).expect("row has the technique's dim"),
            good,
        )
    }
}

/// Rows of query regions multiplied at once: a 128 × 961 f32 block of products (0.5 MB) stays
/// in L2 and amortises the packing of the reference (32 rows were twice as slow). `dot_products`
/// may split such a block over rayon's threads; in `similarity` that nests inside the
/// per-query parallelism, and on one thread it runs serially.
const TILE: usize = 128;

/// References prepared at once by `similarity`.
const REF_BLOCK: usize = 256;

/// The query's good regions as a `g × 32` matrix.
pub fn good_regions(regions: ArrayView2<'_, f32>, goodness: &[f32]) -> Array2<f32> {
    let good: Vec<usize> = (0..regions.nrows())
        .filter(|&i| goodness[i] > 0.0)
        .collect();
    regions.select(Axis(0), &good)
}

/// CoHOG's score of one query against one reference, single-threaded: the mean over the
/// query's good regions (`good`, `g × 32`) of their best dot product with any reference region
/// (`reference`, `R × 32`); 0 when `g = 0`.
pub fn match_pair(good: ArrayView2<'_, f32>, reference: ArrayView2<'_, f32>) -> f32 {
    let g = good.nrows();
    if g == 0 || reference.nrows() == 0 {
        return 0.0;
    }
    let mut total = 0f64;
    for start in (0..g).step_by(TILE) {
        let tile = good.slice(s![start..(start + TILE).min(g), ..]);
        let dots = dot_products(tile, reference);
        for row in dots.outer_iter() {
            total += f64::from(row_max(row.as_slice().expect("standard layout")));
        }
    }
    (total / g as f64) as f32
}

/// Maximum of a non-empty row, vectorisable (8 running maxima, no NaN handling needed: the
/// products of finite descriptors are finite).
#[inline]
fn row_max(row: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; 8];
    let chunks = row.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for k in 0..8 {
            acc[k] = if c[k] > acc[k] { c[k] } else { acc[k] };
        }
    }
    let mut m = acc.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    for &v in rest {
        m = m.max(v);
    }
    m
}

impl Technique for CoHog {
    fn kind(&self) -> &'static str {
        "cohog"
    }

    fn dim(&self) -> usize {
        self.regions() * (REGION_DIM + 1)
    }

    fn fingerprint(&self) -> Value {
        json!({ "kind": "cohog", "version": VERSION, "params": self.params })
    }

    fn describe_into(&self, image: &DynamicImage, mut out: ArrayViewMut1<'_, f32>) -> Result<()> {
        if image.width() == 0 || image.height() == 0 {
            return Err(DescriptorError::Image {
                technique: "cohog",
                width: image.width(),
                height: image.height(),
                reason: "the image is empty".into(),
            });
        }
        let f = self.describe_gray(&Self::to_gray(image))?;
        let r = self.regions() * REGION_DIM;
        out.slice_mut(s![..r])
            .assign(&ndarray::ArrayView1::from(&f.regions[..]));
        out.slice_mut(s![r..])
            .assign(&ndarray::ArrayView1::from(&f.goodness[..]));
        Ok(())
    }

    fn score_rows(
        &self,
        queries: ArrayView2<'_, f32>,
        refs: ArrayView2<'_, f32>,
    ) -> Result<Array2<f32>> {
        use rayon::prelude::*;
        let refs = refs.as_standard_layout();
        let queries = queries.as_standard_layout();
        let mut out = crate::technique::zeros("cohog", queries.nrows(), refs.nrows())?;
        // Each reference is prepared once for every query (its AMX tiles, where the screen
        // runs), a block of references at a time so that the tiles (190 KB a reference at 961
        // regions) stay a bounded 48 MiB; each query is prepared once per block. The scores
        // are `match_pair`'s to the bit either way.
        let rows: Vec<&[f32]> = refs
            .outer_iter()
            .map(|r| r.to_slice().expect("standard layout"))
            .collect();
        for (block, first) in rows.chunks(REF_BLOCK).zip((0..).step_by(REF_BLOCK)) {
            let prepared: Vec<PreparedRegions<'_>> = block
                .par_iter()
                .map(|r| PreparedRegions::new(self.split_row(r).0))
                .collect();
            let mut scores = out.slice_mut(s![.., first..first + block.len()]);
            ndarray::Zip::from(scores.rows_mut())
                .and(queries.rows())
                .par_for_each(|mut row, q| {
                    let (regions, goodness) =
                        self.split_row(q.as_slice().expect("standard layout"));
                    let good = good_regions(regions, goodness);
                    let query = PreparedQuery::new(good.view());
                    let mut scratch = screen::Scratch::default();
                    for (o, reference) in row.iter_mut().zip(&prepared) {
                        *o = match_prepared(&query, reference, &mut scratch);
                    }
                });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Luma, Rgba, RgbaImage};

    fn cohog() -> CoHog {
        CoHogParams::default().validate().unwrap()
    }

    #[test]
    fn default_dim_is_961_regions_of_33() {
        let t = cohog();
        assert_eq!(t.regions(), 961);
        assert_eq!(t.dim(), 961 * 32 + 961);
        assert_eq!(t.fingerprint()["version"], VERSION);
        // Python 2 integer division: 500/16 - 1 = 30.
        let t = CoHogParams {
            size: 500,
            ..CoHogParams::default()
        };
        assert_eq!(t.validate().unwrap().regions(), 900);
    }

    #[test]
    fn bad_params_are_errors() {
        for size in [0, 31, 5000] {
            let p = CoHogParams {
                size,
                ..CoHogParams::default()
            };
            assert!(p.validate().is_err(), "{size}");
        }
        let p = CoHogParams {
            entropy_threshold: f64::NAN,
            ..CoHogParams::default()
        };
        assert!(p.validate().is_err());
        let p: std::result::Result<CoHogParams, _> = serde_json::from_str(r#"{"sise": 3}"#);
        assert!(p.is_err());
    }

    #[test]
    fn empty_image_is_an_error() {
        let msg = cohog()
            .describe(&DynamicImage::new_luma8(0, 0))
            .unwrap_err()
            .to_string();
        assert_eq!(
            msg,
            "technique `cohog`: cannot describe a 0x0 image: the image is empty"
        );
    }

    #[test]
    fn odd_inputs_give_finite_descriptors() {
        let t = CoHogParams {
            size: 64,
            ..CoHogParams::default()
        }
        .validate()
        .unwrap();
        let images = [
            DynamicImage::new_luma8(1, 1),
            DynamicImage::ImageLuma8(GrayImage::from_fn(30, 20, |x, y| Luma([(x * y) as u8]))),
            DynamicImage::ImageRgba8(RgbaImage::from_fn(17, 9, |x, y| {
                Rgba([(x * 13) as u8, (y * 29) as u8, 7, 100])
            })),
            DynamicImage::ImageLuma16(image::ImageBuffer::from_fn(40, 40, |x, y| {
                Luma([(x * 1000 + y * 37) as u16])
            })),
        ];
        for img in images {
            let d = t.describe(&img).unwrap();
            assert_eq!(d.len(), t.dim());
            assert!(d.iter().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn flat_images_are_defined_and_score_zero() {
        let t = cohog();
        for v in [0u8, 128] {
            let flat = DynamicImage::ImageLuma8(GrayImage::from_pixel(50, 40, Luma([v])));
            let d = t.describe(&flat).unwrap();
            assert!(
                d.iter().all(|&x| x == 0.0),
                "flat {v}: zero regions, none good"
            );
            let m = Array2::from_shape_vec((1, t.dim()), d).unwrap();
            let s = t.similarity(m.view(), m.view()).unwrap();
            assert_eq!(s[[0, 0]], 0.0);
        }
    }

    #[test]
    fn an_image_matches_itself_best() {
        let t = CoHogParams {
            size: 128,
            entropy_threshold: 0.0,
        }
        .validate()
        .unwrap();
        let a = DynamicImage::ImageLuma8(GrayImage::from_fn(90, 70, |x, y| {
            Luma([((x * x + 3 * y * y) % 251) as u8])
        }));
        let b = DynamicImage::ImageLuma8(GrayImage::from_fn(90, 70, |x, y| {
            Luma([((x * 7 + y * 11) % 256) as u8])
        }));
        let d = ndarray::Array2::from_shape_vec(
            (2, t.dim()),
            [t.describe(&a).unwrap(), t.describe(&b).unwrap()].concat(),
        )
        .unwrap();
        let s = t.similarity(d.view(), d.view()).unwrap();
        assert!(
            (s[[0, 0]] - 1.0).abs() < 1e-5 && (s[[1, 1]] - 1.0).abs() < 1e-5,
            "{s:?}"
        );
        assert!(s[[0, 1]] < s[[0, 0]]);
    }
}
