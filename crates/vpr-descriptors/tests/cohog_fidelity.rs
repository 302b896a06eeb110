//! CoHOG against VPR-Bench's Python/Cython pipeline (fixtures made by
//! `tests/fixtures/cohog/generate.py`), and the optimised kernels against plain references.
//!
//! The strict comparison feeds the exact gray arrays that `cv2.imread` + `cvtColor` produced
//! (`gray_*.npy`) into [`CoHog::describe_gray`]: JPEG decoders differ from libjpeg-turbo by ±1
//! on some pixels, which alone moves region descriptors by more than 1e-3. The decoded path
//! (the image crate's decoder + [`CoHog::to_gray`]) is checked exactly for the PNGs and loosely
//! for the JPEGs.

use std::path::PathBuf;

use image::GrayImage;
use ndarray::{Array2, Ix2};
use proptest::prelude::*;
use vpr_data::npy::read_array;
use vpr_descriptors::Technique;
use vpr_descriptors::cohog::{
    CoHog, CoHogParams, REGION_DIM, entropy::entropy_map, good_regions, match_pair,
};

const IMAGES: [(&str, &str); 4] = [
    ("corridor_q0", "datasets/corridor/query/0000000.jpg"),
    ("corridor_r1", "datasets/corridor/ref/0000001.jpg"),
    ("sped_q10", "datasets/sped-thumbs/query/0000010.png"),
    ("sped_r10", "datasets/sped-thumbs/ref/0000010.png"),
];
const TOL: f64 = 1e-3;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/cohog")
}

fn f32_2d(name: &str) -> Array2<f32> {
    read_array::<f32, Ix2>(&fixtures().join(name)).unwrap()
}

fn gray_fixture(name: &str) -> GrayImage {
    let a = read_array::<u8, Ix2>(&fixtures().join(format!("gray_{name}.npy"))).unwrap();
    let (h, w) = a.dim();
    GrayImage::from_raw(w as u32, h as u32, a.iter().copied().collect()).unwrap()
}

fn max_diff<A: Into<f64> + Copy, B: Into<f64> + Copy>(a: &[A], b: &[B]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(&x, &y)| (x.into() - y.into()).abs())
        .fold(0.0, f64::max)
}

fn rows(t: &CoHog, feats: &[vpr_descriptors::cohog::CoHogFeatures]) -> Array2<f32> {
    let mut m = Array2::<f32>::zeros((feats.len(), t.dim()));
    for (mut row, f) in m.outer_iter_mut().zip(feats) {
        row.assign(&ndarray::Array1::from(
            [&f.regions[..], &f.goodness[..]].concat(),
        ));
    }
    m
}

#[test]
fn matches_the_python_pipeline() {
    let Some(shared) = vpr_data::testing::shared_dir() else {
        return;
    };
    let t = CoHogParams::default().validate().unwrap();
    let feats: Vec<_> = IMAGES
        .iter()
        .map(|(name, _)| t.describe_gray(&gray_fixture(name)).unwrap())
        .collect();

    let ent = f32_2d("entropy100_corridor_q0.npy");
    let d_ent = max_diff(&feats[0].entropy_small, ent.as_slice().unwrap());
    let local = f32_2d("local_entropy.npy");
    let good = f32_2d("goodness.npy");
    let mut d_local: f64 = 0.0;
    for (i, f) in feats.iter().enumerate() {
        d_local = d_local.max(max_diff(&f.local_entropy, local.row(i).as_slice().unwrap()));
        // A region whose entropy is within float noise of the threshold may flip; any other
        // difference is a bug.
        let flips: Vec<(usize, f64, f32)> = (0..f.goodness.len())
            .filter(|&k| f.goodness[k] != good[[i, k]])
            .map(|k| (k, f.local_entropy[k], local[[i, k]]))
            .collect();
        assert!(
            flips.iter().all(|&(_, e, _)| (e - 0.4).abs() < 1e-6),
            "goodness of {} differs at (region, entropy, python's entropy) {flips:?}",
            IMAGES[i].0
        );
    }
    let mut d_regions: f64 = 0.0;
    for (i, (name, _)) in IMAGES.iter().enumerate() {
        let path = fixtures().join(format!("regions_{name}.npy"));
        if path.exists() {
            let r = read_array::<f32, Ix2>(&path).unwrap();
            assert_eq!(r.dim(), (961, REGION_DIM));
            d_regions = d_regions.max(max_diff(&feats[i].regions, r.as_slice().unwrap()));
        }
    }
    let d = rows(&t, &feats);
    let scores = t.similarity(d.view(), d.view()).unwrap();
    let want = f32_2d("scores.npy");
    let d_scores = max_diff(scores.as_slice().unwrap(), want.as_slice().unwrap());
    println!(
        "cohog fidelity (exact gray input): entropy map {d_ent:.3e}, local entropy {d_local:.3e}, \
         regions {d_regions:.3e}, scores {d_scores:.3e}"
    );
    assert!(d_ent <= TOL && d_local <= TOL && d_regions <= TOL && d_scores <= TOL);

    // The decoded path: PNGs decode exactly; the JPEGs within a few grey levels.
    let mut decoded = Vec::new();
    for (name, rel) in IMAGES {
        let img = vpr_data::dataset::load_image(&shared.join(rel)).unwrap();
        let gray = CoHog::to_gray(&img);
        let want = gray_fixture(name);
        let px = max_diff(gray.as_raw(), want.as_raw());
        if rel.ends_with(".png") {
            assert_eq!(px, 0.0, "{name}: decoded gray differs from cv2's");
        } else {
            println!("cohog fidelity: {name} decodes within {px} grey levels of cv2.imread");
            assert!(px <= 8.0, "{name}: decoded gray differs by {px}");
        }
        decoded.push(t.describe_gray(&gray).unwrap());
    }
    let d = rows(&t, &decoded);
    let scores = t.similarity(d.view(), d.view()).unwrap();
    let d_dec = max_diff(scores.as_slice().unwrap(), want.as_slice().unwrap());
    println!("cohog fidelity (decoded images): scores {d_dec:.3e}");
    assert!(d_dec <= 0.02, "{d_dec}");
    // The best reference for each query is the same as the Python pipeline's.
    for q in 0..IMAGES.len() {
        let argmax = |r: ndarray::ArrayView1<'_, f32>| {
            (0..r.len()).max_by(|&a, &b| r[a].total_cmp(&r[b])).unwrap()
        };
        assert_eq!(argmax(scores.row(q)), argmax(want.row(q)));
    }
}

#[test]
fn describe_is_through_the_technique_too() {
    let Some(shared) = vpr_data::testing::shared_dir() else {
        return;
    };
    let t = CoHogParams::default().validate().unwrap();
    let img = vpr_data::dataset::load_image(&shared.join(IMAGES[2].1)).unwrap();
    let row = t.describe(&img).unwrap();
    let f = t.describe_gray(&CoHog::to_gray(&img)).unwrap();
    assert_eq!(row, [&f.regions[..], &f.goodness[..]].concat());
}

/// skimage's entropy, directly: a fresh histogram of the disk at every pixel and
/// `-Σ p·log₂ p`.
fn entropy_reference(px: &[u8], w: usize, h: usize, r: i64) -> Vec<f64> {
    let mut out = vec![0.0; w * h];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let mut hist = [0u32; 256];
            let mut pop = 0u32;
            for dy in -r..=r {
                for dx in -r..=r {
                    let (yy, xx) = (y + dy, x + dx);
                    if dx * dx + dy * dy <= r * r
                        && (0..h as i64).contains(&yy)
                        && (0..w as i64).contains(&xx)
                    {
                        hist[px[yy as usize * w + xx as usize] as usize] += 1;
                        pop += 1;
                    }
                }
            }
            let mut e = 0.0;
            for &n in &hist {
                if n > 0 {
                    let p = n as f64 / pop as f64;
                    e -= p * p.ln() / std::f64::consts::LN_2;
                }
            }
            out[y as usize * w + x as usize] = e;
        }
    }
    out
}

/// CoHOG's score as a triple loop in f64.
fn score_reference(q: &Array2<f32>, good: &[f32], r: &Array2<f32>) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for i in 0..q.nrows() {
        let mut best = f64::NEG_INFINITY;
        for j in 0..r.nrows() {
            let mut dot = 0.0;
            for k in 0..q.ncols() {
                dot += f64::from(q[[i, k]]) * f64::from(r[[j, k]]);
            }
            best = best.max(dot);
        }
        num += f64::from(good[i]) * best;
        den += f64::from(good[i]);
    }
    if den == 0.0 { 0.0 } else { num / den }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    #[test]
    fn sliding_entropy_equals_direct_histograms(
        (w, h, px, levels) in (1usize..24, 1usize..24, 1u8..=255)
            .prop_flat_map(|(w, h, l)| (Just(w), Just(h), prop::collection::vec(any::<u8>(), w * h), Just(l)))
    ) {
        let px: Vec<u8> = px.into_iter().map(|v| v % levels).collect();
        for radius in [1usize, 5] {
            let fast = entropy_map(&px, w, h, radius);
            let slow = entropy_reference(&px, w, h, radius as i64);
            prop_assert!(max_diff(&fast, &slow) < 1e-9);
        }
    }

    #[test]
    fn matcher_equals_the_triple_loop(
        (nq, nr, q, r, g) in (1usize..80, 1usize..70).prop_flat_map(|(nq, nr)| (
            Just(nq), Just(nr),
            prop::collection::vec(0f32..1.0, nq * REGION_DIM),
            prop::collection::vec(-1f32..1.0, nr * REGION_DIM),
            prop::collection::vec(prop::bool::weighted(0.7), nq),
        ))
    ) {
        let q = Array2::from_shape_vec((nq, REGION_DIM), q).unwrap();
        let r = Array2::from_shape_vec((nr, REGION_DIM), r).unwrap();
        let good: Vec<f32> = g.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
        let fast = match_pair(good_regions(q.view(), &good).view(), r.view());
        let slow = score_reference(&q, &good, &r);
        prop_assert!((f64::from(fast) - slow).abs() < 1e-4 * (1.0 + slow.abs()), "{fast} vs {slow}");
    }
}
