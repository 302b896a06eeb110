//! SAD, as in multi-process fusion (Hausler et al. 2019, after SeqSLAM): grayscale, resize to
//! 64×32, patch normalisation over 8×8 patches, similarity = −mean absolute difference.

use image::DynamicImage;
use image::imageops::FilterType;
use ndarray::{Array2, ArrayView2, ArrayViewMut1};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::technique::{MAX_SIDE, Technique};
use crate::{DescriptorError, Result};

/// Bumped whenever SAD's output changes, so cached descriptors are recomputed.
const VERSION: u32 = 1;

/// SAD parameters as written in a manifest, not yet checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SadParams {
    /// Thumbnail width.
    pub width: u32,
    /// Thumbnail height.
    pub height: u32,
    /// Side of the square normalisation patches; must divide width and height.
    pub patch: u32,
}

impl Default for SadParams {
    fn default() -> Self {
        SadParams {
            width: 64,
            height: 32,
            patch: 8,
        }
    }
}

/// A checked SAD technique.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sad {
    params: SadParams,
}

impl SadParams {
    /// Checks that the patch size is positive and tiles the thumbnail.
    pub fn validate(self) -> Result<Sad> {
        let bad = |param: &str, reason: String| DescriptorError::Param {
            technique: "sad",
            param: param.into(),
            reason,
        };
        for (param, side) in [("width", self.width), ("height", self.height)] {
            if !(1..=MAX_SIDE).contains(&side) {
                return Err(bad(param, format!("{side} is outside 1..={MAX_SIDE}")));
            }
        }
        if self.patch == 0
            || !self.width.is_multiple_of(self.patch)
            || !self.height.is_multiple_of(self.patch)
        {
            return Err(bad(
                "patch",
                format!("{} must divide {}x{}", self.patch, self.width, self.height),
            ));
        }
        Ok(Sad { params: self })
    }
}

/// Normalises each `patch`×`patch` block of a row-major `width`-wide image to zero mean and
/// unit standard deviation (a flat block becomes zeros).
pub fn patch_normalise(pixels: &mut [f32], width: usize, patch: usize) {
    let height = pixels.len() / width;
    let n = (patch * patch) as f32;
    for by in (0..height).step_by(patch) {
        for bx in (0..width).step_by(patch) {
            let cells =
                || (by..by + patch).flat_map(move |y| (bx..bx + patch).map(move |x| y * width + x));
            let mean = cells().map(|i| pixels[i]).sum::<f32>() / n;
            let var = cells().map(|i| (pixels[i] - mean).powi(2)).sum::<f32>() / n;
            let std = var.sqrt();
            for i in cells() {
                pixels[i] = if std > 1e-6 {
                    (pixels[i] - mean) / std
                } else {
                    0.0
                };
            }
        }
    }
}

impl Technique for Sad {
    fn kind(&self) -> &'static str {
        "sad"
    }

    fn dim(&self) -> usize {
        (self.params.width * self.params.height) as usize
    }

    fn fingerprint(&self) -> Value {
        json!({ "kind": "sad", "version": VERSION, "params": self.params })
    }

    fn describe_into(&self, image: &DynamicImage, mut out: ArrayViewMut1<'_, f32>) -> Result<()> {
        if image.width() == 0 || image.height() == 0 {
            return Err(DescriptorError::Image {
                technique: "sad",
                width: image.width(),
                height: image.height(),
                reason: "the image is empty".into(),
            });
        }
        let SadParams {
            width,
            height,
            patch,
        } = self.params;
        let gray = image.to_luma32f();
        let small = image::imageops::resize(&gray, width, height, FilterType::Triangle);
        let mut pixels: Vec<f32> = small.into_raw().into_iter().map(|v| v * 255.0).collect();
        patch_normalise(&mut pixels, width as usize, patch as usize);
        out.assign(&ndarray::ArrayView1::from(&pixels[..]));
        Ok(())
    }

    fn score_rows(
        &self,
        queries: ArrayView2<'_, f32>,
        refs: ArrayView2<'_, f32>,
    ) -> Result<Array2<f32>> {
        let n = self.dim() as f32;
        let mut out = crate::technique::zeros("sad", queries.nrows(), refs.nrows())?;
        ndarray::Zip::from(out.rows_mut())
            .and(queries.rows())
            .par_for_each(|mut row, q| {
                for (o, r) in row.iter_mut().zip(refs.rows()) {
                    let sad: f32 = q.iter().zip(r.iter()).map(|(a, b)| (a - b).abs()).sum();
                    *o = -sad / n;
                }
            });
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, Luma};

    fn sad() -> Sad {
        SadParams::default().validate().unwrap()
    }

    #[test]
    fn thumbnail_sides_are_bounded() {
        let huge = SadParams {
            width: 100_000,
            height: 100_000,
            patch: 8,
        };
        assert_eq!(
            huge.validate().unwrap_err().to_string(),
            "technique `sad`: parameter `width`: 100000 is outside 1..=4096"
        );
        let flat = SadParams {
            height: 0,
            ..SadParams::default()
        };
        assert_eq!(
            flat.validate().unwrap_err().to_string(),
            "technique `sad`: parameter `height`: 0 is outside 1..=4096"
        );
    }

    #[test]
    fn patch_normalisation_gives_zero_mean_unit_std_blocks() {
        let mut px: Vec<f32> = (0..16).map(|i| (i * i) as f32).collect();
        patch_normalise(&mut px, 4, 2);
        for (bx, by) in [(0, 0), (2, 0), (0, 2), (2, 2)] {
            let block: Vec<f32> = (by..by + 2)
                .flat_map(|y| (bx..bx + 2).map(move |x| (x, y)))
                .map(|(x, y)| px[y * 4 + x])
                .collect();
            let mean = block.iter().sum::<f32>() / 4.0;
            let var = block.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 4.0;
            assert!(mean.abs() < 1e-5 && (var - 1.0).abs() < 1e-4, "{block:?}");
        }
    }

    #[test]
    fn identical_images_score_zero_and_flat_images_are_defined() {
        let t = sad();
        let img = DynamicImage::ImageLuma8(GrayImage::from_fn(100, 60, |x, y| {
            Luma([((x * 7 + y * 3) % 256) as u8])
        }));
        let flat = DynamicImage::ImageLuma8(GrayImage::from_pixel(100, 60, Luma([9])));
        let d = ndarray::Array2::from_shape_vec(
            (2, t.dim()),
            [t.describe(&img).unwrap(), t.describe(&flat).unwrap()].concat(),
        )
        .unwrap();
        assert!(d.iter().all(|v| v.is_finite()));
        assert!(
            d.row(1).iter().all(|&v| v == 0.0),
            "a flat image normalises to zeros"
        );
        let s = t.similarity(d.view(), d.view()).unwrap();
        assert_eq!(s[[0, 0]], 0.0);
        assert!(s[[0, 1]] < 0.0);
    }

    #[test]
    fn bad_params_and_empty_images_are_errors() {
        assert!(
            SadParams {
                patch: 5,
                ..SadParams::default()
            }
            .validate()
            .is_err()
        );
        let empty = DynamicImage::new_luma8(0, 0);
        let msg = sad().describe(&empty).unwrap_err().to_string();
        assert_eq!(
            msg,
            "technique `sad`: cannot describe a 0x0 image: the image is empty"
        );
    }
}
