//! Dense SIFT against VLFeat: every kept frame of `vl_phow`'s four passes (bin sizes 4, 6, 8,
//! 10, step 2, window 1.5, smoothing σ = size/6) on real shared images must match VLFeat
//! 0.9.21's `vl_dsift` through cyvlfeat (fixtures written by `tests/fixtures/dsift/generate.py`
//! from the same grey input, which the test reads back).

use std::path::{Path, PathBuf};

use ndarray::Ix2;
use vpr_descriptors::dsift::{self, Bounds, DsiftGeometry, GreyImage, PhowOptions};

/// Largest difference allowed between a Rust and a VLFeat descriptor value (values are in
/// 0..=255).
const TOLERANCE: f32 = 1e-3;
/// Largest relative difference allowed between frame contrasts.
const NORM_TOLERANCE: f32 = 1e-5;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/dsift")
}

fn read(name: &str) -> ndarray::Array2<f32> {
    vpr_data::npy::read_array::<f32, Ix2>(&fixtures().join(name)).unwrap()
}

#[test]
fn phow_passes_match_vlfeat_on_shared_images() {
    let sizes = [4usize, 6, 8, 10];
    let mut worst = 0f32;
    let mut checked = 0;
    for i in 0..3 {
        let grey = read(&format!("grey{i}.npy"));
        let (h, w) = grey.dim();
        let image = GreyImage::new(w, h, grey.iter().copied().collect()).unwrap();
        let options = PhowOptions {
            sizes: sizes.to_vec(),
            step: 2,
            magnif: 6.0,
            window_size: 1.5,
            // The fixtures hold raw passes.
            contrast_threshold: 0.0,
        };
        let passes = dsift::phow(&image, &options);
        let expected = read(&format!("phow{i}.npy"));
        for row in expected.outer_iter() {
            let (k, y, x, norm, size) = (row[0] as usize, row[1], row[2], row[3], row[4]);
            let pass = &passes[sizes.iter().position(|&s| s as f32 == size).unwrap()];
            let f = pass.frames[k];
            assert_eq!((f.x, f.y), (x, y), "image {i} size {size} frame {k}");
            assert!(
                (f.norm - norm).abs() <= NORM_TOLERANCE * norm.abs().max(1e-6),
                "image {i} size {size} frame {k}: norm {} vs {norm}",
                f.norm
            );
            let ours = &pass.descriptors[k * dsift::DIM..(k + 1) * dsift::DIM];
            for (a, b) in ours.iter().zip(row.iter().skip(5)) {
                worst = worst.max((a - b).abs());
            }
            checked += 1;
        }
    }
    assert!(checked > 600, "{checked} frames");
    assert!(worst <= TOLERANCE, "largest difference {worst}");
    println!("{checked} frames, largest difference {worst:e}");
}

#[test]
fn one_pass_frame_count_matches_vlfeat() {
    // corridor's 160x120 image, bin size 4 at offset 9: x corners 9..=147 step 2, y 9..=107.
    let grey = read("grey0.npy");
    let (h, w) = grey.dim();
    let image = GreyImage::new(w, h, grey.iter().copied().collect()).unwrap();
    let mut b = Bounds::whole(&image);
    b.min_x = 9;
    b.min_y = 9;
    let g = DsiftGeometry {
        bin_size: 4,
        step: 2,
        window_size: 1.5,
    };
    let out = dsift::dsift(&image, &g, b);
    assert_eq!(out.frames.len(), 70 * 50);
    assert_eq!(dsift::phow_offset(10, 4), 9);
}
