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
        let image = vpr_data::dataset::load_image(&shared.join(rel)).unwrap();
        let d = t.describe(&image).unwrap();
        let diff = max_abs_diff(&d, expected.row(i).as_slice().unwrap());
        eprintln!("{rel}: max abs diff vs OpenCV {diff:e}");
        assert!(
            diff <= TOLERANCE,
            "{rel}: max abs diff {diff} > {TOLERANCE}"
        );
    }
}

/// The JPEG: `load_image` decodes with libjpeg-turbo, as `cv2.imread` does, so the pixels are
/// `cv2.imread`'s (`decoded0.npy`) exactly and the descriptor is OpenCV's.
#[test]
fn jpeg_decodes_and_describes_as_opencv() {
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
    assert!(
        diff <= TOLERANCE,
        "{rel}: max abs diff {diff} > {TOLERANCE}"
    );

    let Some(shared) = vpr_data::testing::shared_dir() else {
        return;
    };
    let image = vpr_data::dataset::load_image(&shared.join(rel)).unwrap();
    let ours = image.to_rgb8();
    assert_eq!(ours.dimensions(), (w as u32, h as u32));
    let mismatched = bgr
        .indexed_iter()
        .filter(|&((y, x, c), &v)| v != ours.get_pixel(x as u32, y as u32)[2 - c])
        .count();
    assert_eq!(mismatched, 0, "{rel}: pixels differ from cv2.imread's");
    let from_file = t.describe(&image).unwrap();
    assert_eq!(from_file, d, "{rel}: same pixels, same descriptor");
}

/// Corridor's whole HOG similarity matrix from its JPEGs equals VPR-Bench's (OpenCV's
/// `HOGDescriptor.compute` of `cv2.resize(cv2.imread(p), (512, 512))`, cosine) to 1e-5
/// (`corridor_similarity.npy`, written by `generate.py`).
#[test]
fn corridor_similarity_from_jpegs_matches_opencv() {
    let Some(shared) = vpr_data::testing::shared_dir() else {
        return;
    };
    let expected =
        vpr_data::npy::read_array::<f32, Ix2>(&fixtures().join("corridor_similarity.npy")).unwrap();
    let ds = vpr_data::Dataset::open(&shared.join("datasets/corridor")).unwrap();
    let t = hog();
    let describe = |paths: &[PathBuf]| {
        let mut out = Array2::<f32>::zeros((paths.len(), t.dim()));
        for (row, path) in out.rows_mut().into_iter().zip(paths) {
            let image = vpr_data::dataset::load_image(path).unwrap();
            t.describe_into(&image, row).unwrap();
        }
        out
    };
    let (q, r) = (describe(ds.queries()), describe(ds.refs()));
    let ours = t.similarity(q.view(), r.view()).unwrap();
    assert_eq!(ours.dim(), expected.dim());
    let diff = max_abs_diff(
        ours.as_slice().unwrap(),
        expected.as_standard_layout().as_slice().unwrap(),
    );
    eprintln!("corridor HOG similarity: max abs diff vs OpenCV {diff:e}");
    assert!(diff <= 1e-5, "max abs diff {diff} > 1e-5");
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
    let cv = vpr_data::dataset::load_image(&fixtures().join("resized0.png"))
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
