//! HOG against OpenCV: the descriptors of real shared images must match VPR-Bench's
//! `hog.compute(cv2.resize(cv2.imread(path), (512, 512)))` (fixtures written by
//! `tests/fixtures/hog/generate.py`), and the resized working image must match `cv2.resize`
//! exactly.

use std::path::{Path, PathBuf};

use ndarray::{Array2, Array3, Ix2, Ix3};
use vpr_descriptors::Technique;
use vpr_descriptors::hog::{Hog, HogParams};

/// Largest difference allowed between a Rust and an OpenCV descriptor value.
const TOLERANCE: f32 = 1e-3;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/hog")
}

fn hog() -> Hog {
    HogParams::default().validate().unwrap()
}

fn images() -> Vec<String> {
    std::fs::read_to_string(fixtures().join("images.txt"))
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect()
}

fn opencv_descriptors() -> Array2<f32> {
    vpr_data::npy::read_array::<f32, Ix2>(&fixtures().join("descriptors.npy")).unwrap()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn png_images_match_opencv() {
    let Some(shared) = vpr_data::testing::shared_dir() else {
        return;
    };
    let t = hog();
    let expected = opencv_descriptors();
    assert_eq!(expected.ncols(), t.dim());
    for (i, rel) in images().iter().enumerate() {
        if !rel.ends_with(".png") {
            continue;
        }
        let image = image::open(shared.join(rel)).unwrap();
        let d = t.describe(&image).unwrap();
        let diff = max_abs_diff(&d, expected.row(i).as_slice().unwrap());
        eprintln!("{rel}: max abs diff vs OpenCV {diff:e}");
        assert!(
            diff <= TOLERANCE,
            "{rel}: max abs diff {diff} > {TOLERANCE}"
        );
    }
}

/// The JPEG: decoders may differ (libjpeg-turbo in OpenCV, the `image` crate here), so the
/// strict check feeds the HOG the very pixels `cv2.imread` decoded (`decoded0.npy`); the
/// descriptor of the `image`-crate decoding is held to a looser bound that such ±1 pixel
/// differences stay within.
#[test]
fn jpeg_matches_opencv_from_the_same_pixels() {
    let t = hog();
    let expected = opencv_descriptors();
    let rel = &images()[0];
    assert!(rel.ends_with(".jpg"));
    let bgr = vpr_data::npy::read_array::<u8, Ix3>(&fixtures().join("decoded0.npy")).unwrap();
    let (h, w, _) = bgr.dim();
    let mut d = vec![0.0; t.dim()];
    t.describe_bgr(bgr.as_slice().unwrap(), w as u32, h as u32, &mut d)
        .unwrap();
    let diff = max_abs_diff(&d, expected.row(0).as_slice().unwrap());
    eprintln!("{rel} (cv2-decoded pixels): max abs diff vs OpenCV {diff:e}");
    assert!(
        diff <= TOLERANCE,
        "{rel}: max abs diff {diff} > {TOLERANCE}"
    );

    let Some(shared) = vpr_data::testing::shared_dir() else {
        return;
    };
    let image = image::open(shared.join(rel)).unwrap();
    let ours = image.to_rgb8();
    let decode_diff = bgr
        .indexed_iter()
        .map(|((y, x, c), &v)| (v as i32 - ours.get_pixel(x as u32, y as u32)[2 - c] as i32).abs())
        .max()
        .unwrap();
    let d = t.describe(&image).unwrap();
    let e = expected.row(0);
    let e = e.as_slice().unwrap();
    let diff = max_abs_diff(&d, e);
    let mean = d.iter().zip(e).map(|(a, b)| (a - b).abs()).sum::<f32>() / d.len() as f32;
    let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
    let cosine = dot(&d, e) / (dot(&d, &d) * dot(e, e)).sqrt();
    eprintln!(
        "{rel} (image-crate decoding, pixels differ by up to {decode_diff}): max abs diff vs \
         OpenCV {diff:e}, mean abs diff {mean:e}, cosine {cosine}"
    );
    if decode_diff == 0 {
        assert!(
            diff <= TOLERANCE,
            "{rel}: max abs diff {diff} > {TOLERANCE}"
        );
    } else {
        // Single values of nearly flat blocks can move a lot with a grey level; the
        // descriptor as a whole (what matching sees) stays put.
        assert!(
            decode_diff <= 4,
            "{rel}: decoders differ by {decode_diff} grey levels"
        );
        assert!(
            cosine >= 0.99,
            "{rel}: cosine {cosine} with OpenCV's descriptor"
        );
        assert!(mean <= 0.03, "{rel}: mean abs diff {mean}");
    }
}

#[test]
fn resize_is_bit_exact_with_opencv() {
    let t = hog();
    let bgr = vpr_data::npy::read_array::<u8, Ix3>(&fixtures().join("decoded0.npy")).unwrap();
    let (h, w, _) = bgr.dim();
    // The same pixels as a DynamicImage (RGB order).
    let rgb = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let p = |c| bgr[[y as usize, x as usize, c]];
        image::Rgb([p(2), p(1), p(0)])
    });
    let ours = t.resized_bgr(&image::DynamicImage::ImageRgb8(rgb)).unwrap();
    // resized0.png holds cv2.resize's BGR output (written by cv2.imwrite, so stored as RGB).
    let cv = image::open(fixtures().join("resized0.png"))
        .unwrap()
        .to_rgb8();
    let size = t.params().size as usize;
    let cv = Array3::from_shape_fn((size, size, 3), |(y, x, c)| {
        cv.get_pixel(x as u32, y as u32)[2 - c]
    });
    let ours = Array3::from_shape_vec((size, size, 3), ours).unwrap();
    let differing = ours.iter().zip(&cv).filter(|(a, b)| a != b).count();
    assert_eq!(
        differing, 0,
        "{differing} resized samples differ from cv2.resize"
    );
}

#[test]
fn flat_images_give_opencvs_zero_descriptor() {
    // OpenCV's HOG of a flat image is all zeros (asserted by generate.py).
    let t = hog();
    let flat = image::DynamicImage::ImageRgb8(image::RgbImage::from_pixel(
        300,
        200,
        image::Rgb([117, 117, 117]),
    ));
    let d = t.describe(&flat).unwrap();
    assert!(d.iter().all(|&v| v == 0.0));
}
