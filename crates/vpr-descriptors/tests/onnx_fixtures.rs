//! ONNX techniques on the tiny committed models of `tests/fixtures/onnx` (see its
//! `generate.py`): pre-processing, layouts, colour order, normalisation, pooling and the
//! intermediate-output path against hand-computed values, and the errors on bad input.
#![cfg(feature = "onnx")]

mod common {
    pub mod runtime;
}

use std::path::{Path, PathBuf};

use image::{DynamicImage, Rgb, RgbImage};
use std::sync::Arc;

use ndarray::{Array1, Array2};
use vpr_descriptors::learn::InMemory;
use vpr_descriptors::onnx::{
    ColourOrder, Layout, LazyOnnx, Matching, OnnxParams, Pooling, ResizePolicy, runtime, sha256_hex,
};
use vpr_descriptors::vlad::{Vocabulary, l2_normalise};
use vpr_descriptors::{DescriptorError, Technique};

const IDENTITY_NHWC: &str = "55540e0c7a46889b0b6bff9ad3443888902f540316a4f837cd66f541e0dca4ef";
const CONV_NCHW: &str = "e141370ad65f4fa23de1676935543f00143dc1118350398e0eaf688bd0aab96f";
const FIXED_BATCH: &str = "38140c842ca1ccb05ca95952deaf06cdf7ca01b6645c03f3be3618000cf3b301";

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/onnx")
        .join(name)
}

/// Whether ONNX Runtime can be loaded; outside CI a missing library skips the test (saying
/// so), under CI it fails.
fn runtime_present() -> bool {
    let path = common::runtime::name_runtime();
    let ok = path.as_ref().is_some_and(|p| p.is_file());
    if !ok {
        let msg = format!(
            "onnx runtime not found at {path:?}: run `cargo xtask setup` or set ORT_DYLIB_PATH"
        );
        assert!(std::env::var_os("CI").is_none(), "{msg}");
        eprintln!("not run: {msg}");
    }
    ok
}

fn params(model: &str, sha256: &str, layout: Layout, width: u32, height: u32) -> OnnxParams {
    OnnxParams {
        model: fixture(model).display().to_string(),
        sha256: Some(sha256.into()),
        input: "x".into(),
        layout,
        width,
        height,
        resize: ResizePolicy::Stretch,
        resize_shorter: None,
        colour: ColourOrder::Rgb,
        scale: 1.0,
        mean: [0.0; 3],
        std: [1.0; 3],
        output: "y".into(),
        output_layout: Layout::Nchw,
        pooling: Pooling::Flatten,
        gem_p: None,
        vlad_words: None,
        vlad_alpha: None,
        vlad_training_features: None,
        vlad_seed: None,
        l2_normalise: false,
        pca_whiten: None,
        matching: Matching::Cosine,
        batch_size: 4,
        intra_threads: 1,
        intra_spinning: None,
    }
}

fn identity() -> OnnxParams {
    params("identity_nhwc.onnx", IDENTITY_NHWC, Layout::Nhwc, 3, 2)
}

fn conv() -> OnnxParams {
    params("conv_nchw.onnx", CONV_NCHW, Layout::Nchw, 3, 2)
}

fn image(w: u32, pixels: &[[u8; 3]]) -> DynamicImage {
    let h = pixels.len() as u32 / w;
    DynamicImage::ImageRgb8(RgbImage::from_fn(w, h, |x, y| {
        Rgb(pixels[(y * w + x) as usize])
    }))
}

/// A 3×2 image with distinct channels.
fn ramp() -> DynamicImage {
    image(
        3,
        &[
            [10, 20, 30],
            [40, 50, 60],
            [70, 80, 90],
            [100, 110, 120],
            [130, 140, 150],
            [160, 170, 180],
        ],
    )
}

/// A 3×2 image for the convolution: channel 0 of `mid` is r − b + 1, channel 1 is g/2 − 2.
fn mixed() -> DynamicImage {
    image(
        3,
        &[
            [10, 20, 30],
            [90, 40, 10],
            [0, 0, 0],
            [255, 255, 255],
            [50, 4, 100],
            [200, 100, 50],
        ],
    )
}

fn describe(p: OnnxParams, img: &DynamicImage) -> Vec<f32> {
    p.validate().unwrap().describe(img).unwrap()
}

fn assert_close(got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{got:?} vs {want:?}");
    for (g, w) in got.iter().zip(want) {
        assert!(
            (g - w).abs() < 1e-4 * w.abs().max(1.0),
            "{got:?} vs {want:?}"
        );
    }
}

#[test]
fn nhwc_rgb_is_the_raw_pixels_in_row_major_channel_last_order() {
    if !runtime_present() {
        return;
    }
    let t = identity().validate().unwrap();
    assert_eq!(t.dim(), 18);
    assert_eq!(t.output_shape(), [2, 3, 3]);
    let want: Vec<f32> = (1..=18).map(|v| v as f32 * 10.0).collect();
    assert_close(&t.describe(&ramp()).unwrap(), &want);
}

#[test]
fn bgr_scale_mean_and_std_apply_per_channel_in_the_input_order() {
    if !runtime_present() {
        return;
    }
    let p = OnnxParams {
        colour: ColourOrder::Bgr,
        scale: 0.5,
        mean: [1.0, 2.0, 3.0],
        std: [2.0, 4.0, 8.0],
        ..identity()
    };
    // Pixel (10, 20, 30): b = (30·0.5 − 1)/2 = 7, g = (20·0.5 − 2)/4 = 2, r = (10·0.5 − 3)/8.
    #[rustfmt::skip]
    let want = [
        7.0, 2.0, 0.25,   14.5, 5.75, 2.125,   22.0, 9.5, 4.0,
        29.5, 13.25, 5.875,   37.0, 17.0, 7.75,   44.5, 20.75, 9.625,
    ];
    assert_close(&describe(p, &ramp()), &want);
}

#[test]
fn nchw_input_feeds_a_convolution_and_an_intermediate_tensor_can_be_fetched() {
    if !runtime_present() {
        return;
    }
    // `y` is the graph output: relu(mid), channel-major.
    #[rustfmt::skip]
    let y = [0.0, 81.0, 1.0, 1.0, 0.0, 151.0,   8.0, 18.0, 0.0, 125.5, 0.0, 48.0];
    assert_close(&describe(conv(), &mixed()), &y);
    // `mid` is not a graph output: the loader adds it; its negative values survive.
    let p = OnnxParams {
        output: "mid".into(),
        ..conv()
    };
    #[rustfmt::skip]
    let mid = [-19.0, 81.0, 1.0, 1.0, -49.0, 151.0,   8.0, 18.0, -2.0, 125.5, 0.0, 48.0];
    assert_close(&describe(p, &mixed()), &mid);
}

#[test]
fn pooling_and_l2_normalisation() {
    if !runtime_present() {
        return;
    }
    let with = |pooling, gem_p, output: &str, l2| OnnxParams {
        pooling,
        gem_p,
        output: output.into(),
        l2_normalise: l2,
        ..conv()
    };
    let img = mixed();
    let avg = [166.0 / 6.0, 197.5 / 6.0];
    assert_close(
        &describe(with(Pooling::Average, None, "mid", false), &img),
        &avg,
    );
    assert_close(
        &describe(with(Pooling::Max, None, "mid", false), &img),
        &[151.0, 125.5],
    );
    // GeM with p = 1 on relu output is the mean (zeros clamp to 1e-6).
    assert_close(
        &describe(with(Pooling::Gem, Some(1.0), "y", false), &img),
        &[39.0, 33.25],
    );
    let n = (avg[0] * avg[0] + avg[1] * avg[1]).sqrt();
    assert_close(
        &describe(with(Pooling::Average, None, "mid", true), &img),
        &[avg[0] / n, avg[1] / n],
    );
    // Channel-last output: per-channel means of the raw ramp.
    let p = OnnxParams {
        pooling: Pooling::Average,
        output_layout: Layout::Nhwc,
        ..identity()
    };
    assert_close(&describe(p, &ramp()), &[85.0, 95.0, 105.0]);
}

/// `mid` of the convolution on `mixed()` as local features (position, channel), each row
/// L2-normalised by hand.
fn mid_features() -> Vec<[f32; 2]> {
    let c0 = [-19.0f32, 81.0, 1.0, 1.0, -49.0, 151.0];
    let c1 = [8.0f32, 18.0, -2.0, 125.5, 0.0, 48.0];
    c0.iter()
        .zip(&c1)
        .map(|(&a, &b)| {
            let n = (a * a + b * b).sqrt();
            [a / n, b / n]
        })
        .collect()
}

#[test]
fn vlad_pooling_aggregates_the_normalised_local_features_against_the_vocabulary() {
    if !runtime_present() {
        return;
    }
    let p = OnnxParams {
        output: "mid".into(),
        pooling: Pooling::Vlad,
        vlad_words: Some(2),
        vlad_training_features: Some(4),
        ..conv()
    };
    assert!(p.learns().any());
    let mut t = p.validate().unwrap();
    assert_eq!((t.dim(), t.pooled_dim()), (4, 4));
    // Without its vocabulary the technique says so instead of describing.
    let err = t.describe(&mixed()).unwrap_err().to_string();
    assert!(err.contains("vocabulary is not learned yet"), "{err}");
    assert!(
        t.set_vocabulary(Vocabulary::new(Array2::ones((3, 2))).unwrap())
            .is_err()
    );

    // The local features, all of them and an evenly spaced quota.
    let features = t
        .local_features_all(1, 100, |_| Ok::<_, DescriptorError>(mixed()), &|| {})
        .unwrap();
    let want = mid_features();
    assert_eq!(features.dim(), (6, 2));
    for (row, w) in features.outer_iter().zip(&want) {
        assert_close(row.as_slice().unwrap(), w);
    }
    let few = t
        .local_features_all(2, 3, |_| Ok::<_, DescriptorError>(mixed()), &|| {})
        .unwrap();
    assert_eq!(few.nrows(), 6);
    assert_close(few.row(1).as_slice().unwrap(), &want[2]);

    // VLAD by hand with the words (1, 0) and (0, 1): a unit feature is nearest the word of
    // its larger component; residuals summed per word, each word's block L2-normalised, then
    // the whole vector.
    let centres = [[1.0f32, 0.0], [0.0, 1.0]];
    let mut acc = [[0.0f32; 2]; 2];
    for f in &want {
        let w = usize::from(f[1] > f[0]);
        for d in 0..2 {
            acc[w][d] += f[d] - centres[w][d];
        }
    }
    let mut expected = Array1::<f32>::zeros(4);
    for (w, a) in acc.iter().enumerate() {
        let mut block = expected.slice_mut(ndarray::s![2 * w..2 * w + 2]);
        block.assign(&Array1::from(a.to_vec()));
        l2_normalise(block);
    }
    l2_normalise(expected.view_mut());
    t.set_vocabulary(Vocabulary::new(ndarray::arr2(&centres)).unwrap())
        .unwrap();
    let before = t.fingerprint();
    assert_close(&t.describe(&mixed()).unwrap(), expected.as_slice().unwrap());
    // Soft assignment with a huge sharpness is the hard one.
    let mut soft = OnnxParams {
        vlad_alpha: Some(1e4),
        ..t.params().clone()
    }
    .validate()
    .unwrap();
    soft.set_vocabulary(Vocabulary::new(ndarray::arr2(&centres)).unwrap())
        .unwrap();
    assert_close(
        &soft.describe(&mixed()).unwrap(),
        expected.as_slice().unwrap(),
    );

    // The vocabulary learned from the features is deterministic, keeps the budget of
    // `vlad_training_features` and its checksum keys the fingerprint.
    let v = t.train_vocabulary(features.view()).unwrap();
    assert_eq!(v, t.train_vocabulary(features.view()).unwrap());
    assert_eq!(
        v,
        t.train_vocabulary(features.slice(ndarray::s![..4, ..]))
            .unwrap()
    );
    t.set_vocabulary(v.clone()).unwrap();
    assert_ne!(t.fingerprint(), before);
    assert_eq!(t.fingerprint()["vocabulary"], v.checksum().as_str());
}

#[test]
fn pca_whitening_is_learned_from_the_pooled_rows_and_applied_after_them() {
    if !runtime_present() {
        return;
    }
    let p = OnnxParams {
        pca_whiten: Some(3),
        l2_normalise: true,
        ..conv()
    };
    let mut t = p.validate().unwrap();
    assert_eq!(t.pooled_dim(), 12);
    let images = six_images();
    let load = |i: usize| Ok::<_, DescriptorError>(images[i].clone());
    let err = t.describe_all(6, load, &|| {}).unwrap_err().to_string();
    assert!(err.contains("pca-whitening is not learned yet"), "{err}");
    let pooled = t.describe_pooled_all(6, load, &|| {}).unwrap();
    let pca = t.fit_pca(pooled.view()).unwrap().unwrap();
    assert_eq!((pca.input_dim(), pca.output_dim()), (12, 3));
    let wrong =
        vpr_descriptors::vlad::PcaWhitening::fit(pooled.slice(ndarray::s![.., ..4]), 2).unwrap();
    assert!(t.set_pca(Arc::new(wrong)).is_err());
    t.set_pca(Arc::new(pca.clone())).unwrap();
    assert_eq!(t.dim(), 3);
    assert_eq!(t.fingerprint()["pca"], pca.checksum().as_str());
    // Each row: the L2-normalised pooled row, whitened, L2-normalised again.
    let rows = t.describe_all(6, load, &|| {}).unwrap();
    for (row, pooled) in rows.outer_iter().zip(pooled.outer_iter()) {
        let mut want = Array1::<f32>::zeros(3);
        pca.apply(pooled, want.view_mut());
        l2_normalise(want.view_mut());
        assert_close(row.as_slice().unwrap(), want.as_slice().unwrap());
    }
    // The per-image path agrees.
    assert_close(
        &t.describe(&images[2]).unwrap(),
        rows.row(2).as_slice().unwrap(),
    );
}

/// Six small distinct images, the training set of the learning tests.
fn six_images() -> Vec<DynamicImage> {
    (0..6u8)
        .map(|k| {
            DynamicImage::ImageRgb8(RgbImage::from_fn(3, 2, |x, y| {
                let v = ((x * 37 + y * 91 + u32::from(k) * 53) % 251) as u8;
                Rgb([v, v.wrapping_mul(3), 255 - v])
            }))
        })
        .collect()
}

/// `LazyOnnx::fit` learns the vocabulary, then the whitening, exactly as the steps composed by
/// hand.
#[test]
fn a_lazy_technique_fits_as_its_steps_compose() {
    if !runtime_present() {
        return;
    }
    let p = OnnxParams {
        output: "mid".into(),
        pooling: Pooling::Vlad,
        vlad_words: Some(2),
        vlad_training_features: Some(12),
        pca_whiten: Some(3),
        ..conv()
    };
    let images = six_images();
    let load = |i: usize| Ok::<_, DescriptorError>(images[i].clone());
    let mut by_hand = p.clone().validate().unwrap();
    let features = by_hand
        .local_features_all(6, by_hand.vlad_quota(6), load, &|| {})
        .unwrap();
    let vocabulary = by_hand.train_vocabulary(features.view()).unwrap();
    by_hand.set_vocabulary(vocabulary).unwrap();
    let pooled = by_hand.describe_pooled_all(6, load, &|| {}).unwrap();
    let pca = by_hand.fit_pca(pooled.view()).unwrap().unwrap();
    by_hand.set_pca(Arc::new(pca)).unwrap();

    let lazy = LazyOnnx::new(p, None).unwrap();
    let fitted = lazy.fit(&InMemory::new(&images)).unwrap();
    assert_eq!(fitted.fingerprint(), by_hand.fingerprint());
    let t = fitted.get().unwrap();
    assert_eq!(t.dim(), 3);
    assert_eq!(
        t.describe_all(6, load, &|| {}).unwrap(),
        by_hand.describe_all(6, load, &|| {}).unwrap()
    );
}

#[test]
fn resize_policies() {
    if !runtime_present() {
        return;
    }
    // Stretch: a flat 7×5 image stays flat at 3×2.
    let flat = DynamicImage::ImageRgb8(RgbImage::from_pixel(7, 5, Rgb([12, 34, 56])));
    let want: Vec<f32> = [12.0, 34.0, 56.0].repeat(6);
    assert_close(&describe(identity(), &flat), &want);
    // Shorter side 3 of a 5×3 image: no resize, centre crop 3×2 at x = 1, y = 0.
    let px = |x: u32, y: u32| [(10 * x + y) as u8, 100, 200];
    let wide = DynamicImage::ImageRgb8(RgbImage::from_fn(5, 3, |x, y| Rgb(px(x, y))));
    let p = OnnxParams {
        resize: ResizePolicy::ShorterSideCrop,
        resize_shorter: Some(3),
        ..identity()
    };
    let want: Vec<f32> = [(1, 0), (2, 0), (3, 0), (1, 1), (2, 1), (3, 1)]
        .iter()
        .flat_map(|&(x, y)| px(x, y).map(f32::from))
        .collect();
    assert_close(&describe(p, &wide), &want);
}

#[test]
fn batches_pipeline_and_single_images_agree_and_similarity_matches() {
    if !runtime_present() {
        return;
    }
    let p = OnnxParams {
        batch_size: 2,
        l2_normalise: true,
        ..conv()
    };
    let t = p.clone().validate().unwrap();
    let imgs: Vec<DynamicImage> = (0..5u8)
        .map(|i| {
            DynamicImage::ImageRgb8(RgbImage::from_fn(3, 2, |x, y| {
                Rgb([i * 40 + x as u8, 200 - i * 30, (y as u8 + 1) * i])
            }))
        })
        .collect();
    let batch = t.describe_batch(&imgs).unwrap();
    for (i, img) in imgs.iter().enumerate() {
        assert_eq!(batch.row(i).to_vec(), t.describe(img).unwrap());
    }
    let piped = t
        .describe_all(
            imgs.len(),
            |i| Ok::<_, DescriptorError>(imgs[i].clone()),
            &|| {},
        )
        .unwrap();
    assert_eq!(piped, batch);
    let cos = t.similarity(batch.view(), batch.view()).unwrap();
    assert!((cos[[3, 3]] - 1.0).abs() < 1e-5);
    let dot = OnnxParams {
        matching: Matching::Dot,
        l2_normalise: false,
        ..p
    }
    .validate()
    .unwrap();
    let raw = dot.describe_batch(&imgs).unwrap();
    let s = dot.similarity(raw.view(), raw.view()).unwrap();
    assert!((s[[1, 2]] - raw.row(1).dot(&raw.row(2))).abs() < 1e-2);
    assert!(matches!(
        t.similarity(Array2::zeros((1, 3)).view(), batch.view()),
        Err(DescriptorError::Dim { .. })
    ));
}

#[test]
fn a_fixed_batch_model_runs_padded_batches_and_rejects_other_batch_sizes() {
    if !runtime_present() {
        return;
    }
    let p = OnnxParams {
        batch_size: 1,
        ..params("fixed_batch_nchw.onnx", FIXED_BATCH, Layout::Nchw, 3, 2)
    };
    let t = p.clone().validate().unwrap();
    let rows = t.describe_batch(&[ramp(), mixed(), ramp()]).unwrap();
    assert_eq!(rows.row(0), rows.row(2));
    let err = OnnxParams { batch_size: 4, ..p }.validate().unwrap_err();
    assert!(err.to_string().contains("batches of exactly 1"), "{err}");
}

#[test]
fn unknown_tensor_names_list_the_nearest() {
    if !runtime_present() {
        return;
    }
    let err = OnnxParams {
        output: "mdi".into(),
        ..conv()
    }
    .validate()
    .unwrap_err();
    match &err {
        DescriptorError::OnnxTensorNotFound { what, nearest, .. } => {
            assert_eq!(*what, "tensor");
            assert_eq!(nearest[0], "mid", "{err}");
        }
        other => panic!("{other}"),
    }
    assert!(
        err.to_string()
            .contains("no tensor named `mdi`; nearest: mid"),
        "{err}"
    );
    let err = OnnxParams {
        input: "X".into(),
        ..conv()
    }
    .validate()
    .unwrap_err();
    assert!(
        err.to_string().contains("no input named `X`; nearest: x"),
        "{err}"
    );
}

#[test]
fn an_input_shape_the_model_does_not_take_is_rejected() {
    if !runtime_present() {
        return;
    }
    let err = OnnxParams { width: 4, ..conv() }.validate().unwrap_err();
    assert_eq!(
        err,
        DescriptorError::OnnxInputShape {
            path: fixture("conv_nchw.onnx"),
            name: "x".into(),
            model: vec![-1, 3, 2, 3],
            configured: vec![-1, 3, 2, 4],
        }
    );
    // The NHWC model given NCHW parameters.
    let err = OnnxParams {
        layout: Layout::Nchw,
        ..identity()
    }
    .validate()
    .unwrap_err();
    assert!(
        matches!(err, DescriptorError::OnnxInputShape { .. }),
        "{err}"
    );
}

#[test]
fn missing_corrupt_and_wrong_checksum_models_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.onnx");
    let err = OnnxParams {
        model: missing.display().to_string(),
        ..conv()
    }
    .validate()
    .unwrap_err();
    assert!(
        matches!(&err, DescriptorError::OnnxModel { path, reason } if *path == missing && reason.starts_with("cannot read")),
        "{err}"
    );

    let err = OnnxParams {
        sha256: Some("0".repeat(64)),
        ..conv()
    }
    .validate()
    .unwrap_err();
    assert_eq!(
        err.to_string(),
        format!(
            "onnx model {}: sha256 is {CONV_NCHW}, expected {}",
            fixture("conv_nchw.onnx").display(),
            "0".repeat(64)
        )
    );

    // Garbage, a truncated model and a well-formed but empty protobuf, each with a matching
    // checksum so that the content is what is judged.
    let whole = std::fs::read(fixture("conv_nchw.onnx")).unwrap();
    let empty_graph = vec![0x08, 7, 0x3a, 0];
    for (name, bytes) in [
        ("garbage.onnx", b"this is not an onnx model at all".to_vec()),
        ("truncated.onnx", whole[..whole.len() / 2].to_vec()),
        ("empty-graph.onnx", empty_graph),
    ] {
        let path = dir.path().join(name);
        std::fs::write(&path, &bytes).unwrap();
        let sha = sha256_hex(&bytes);
        let result = OnnxParams {
            model: path.display().to_string(),
            sha256: Some(sha),
            ..conv()
        }
        .validate();
        match result {
            Err(DescriptorError::OnnxModel { path: p, .. })
            | Err(DescriptorError::OnnxTensorNotFound { path: p, .. }) => assert_eq!(p, path),
            Err(DescriptorError::OnnxRuntime { .. }) if !runtime_present() => {}
            other => panic!("{name}: {other:?}"),
        }
    }
}

#[test]
fn bad_parameters_are_param_errors() {
    let cases = [
        OnnxParams {
            sha256: Some("abc".into()),
            ..conv()
        },
        OnnxParams { width: 0, ..conv() },
        OnnxParams {
            resize: ResizePolicy::ShorterSideCrop,
            ..conv()
        },
        OnnxParams {
            resize: ResizePolicy::ShorterSideCrop,
            resize_shorter: Some(2),
            ..conv()
        },
        OnnxParams {
            std: [1.0, 0.0, 1.0],
            ..conv()
        },
        OnnxParams {
            gem_p: Some(3.0),
            ..conv()
        },
        OnnxParams {
            pooling: Pooling::Gem,
            gem_p: Some(-1.0),
            ..conv()
        },
        OnnxParams {
            batch_size: 0,
            ..conv()
        },
        OnnxParams {
            vlad_words: Some(8),
            ..conv()
        },
        OnnxParams {
            pooling: Pooling::Vlad,
            vlad_words: Some(0),
            ..conv()
        },
        OnnxParams {
            pooling: Pooling::Vlad,
            vlad_words: Some(8),
            vlad_training_features: Some(7),
            ..conv()
        },
        OnnxParams {
            pooling: Pooling::Vlad,
            vlad_alpha: Some(-2.0),
            ..conv()
        },
        OnnxParams {
            pca_whiten: Some(0),
            ..conv()
        },
        OnnxParams {
            model: "${VPR_SURELY_UNSET_VARIABLE}/m.onnx".into(),
            ..conv()
        },
    ];
    for p in cases {
        let err = p.clone().validate().unwrap_err();
        assert!(matches!(err, DescriptorError::Param { .. }), "{p:?}: {err}");
    }
    // Unknown fields are refused when parsing.
    let bad: Result<OnnxParams, _> = toml::from_str(
        "model = \"m\"\nsha256 = \"s\"\ninput = \"x\"\nwidth = 1\nheight = 1\noutput = \"y\"\nlayot = \"nhwc\"\n",
    );
    assert!(bad.unwrap_err().to_string().contains("layot"));
}

#[test]
fn model_paths_expand_variables_defaults_and_the_cache() {
    use vpr_descriptors::onnx::resolve_model_path;
    let cache = runtime::cache_dir().unwrap();
    assert_eq!(
        resolve_model_path("${VPR_SURELY_UNSET_VARIABLE:-models/m.onnx}").unwrap(),
        cache.join("models/m.onnx")
    );
    assert_eq!(
        resolve_model_path("/abs/m.onnx").unwrap(),
        PathBuf::from("/abs/m.onnx")
    );
    let home = std::env::var("HOME").unwrap();
    assert_eq!(
        resolve_model_path("${HOME}/m.onnx").unwrap(),
        PathBuf::from(format!("{home}/m.onnx"))
    );
    assert!(resolve_model_path("${HOME").is_err());
}

#[test]
fn a_runtime_library_that_cannot_be_loaded_says_what_to_run() {
    // Checked without loading anything.
    let err = runtime::check_library(Path::new("/nonexistent/libonnxruntime.so")).unwrap_err();
    assert!(err.to_string().contains("cargo xtask setup"), "{err}");

    // Loading happens once per process, so the real attempt runs in a child process: this
    // test binary, asked to run only the child test below, with a bad ORT_DYLIB_PATH.
    let dir = tempfile::tempdir().unwrap();
    let fake = dir.path().join("libonnxruntime.so");
    std::fs::write(&fake, b"not a shared library").unwrap();
    for lib in [dir.path().join("missing.so"), fake] {
        let out = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "child_loads_a_bad_runtime_library",
                "--exact",
                "--nocapture",
            ])
            .env("ORT_DYLIB_PATH", &lib)
            .env("VPR_ONNX_TEST_CHILD", "1")
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{}\n{}",
            stdout,
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(stdout.contains("child saw: onnx runtime:"), "{stdout}");
        assert!(stdout.contains(&lib.display().to_string()), "{stdout}");
    }
}

#[test]
fn child_loads_a_bad_runtime_library() {
    if std::env::var_os("VPR_ONNX_TEST_CHILD").is_none() {
        return;
    }
    common::runtime::name_runtime();
    let err = conv().validate().unwrap_err();
    assert!(matches!(err, DescriptorError::OnnxRuntime { .. }), "{err}");
    assert!(err.to_string().contains("cargo xtask setup"), "{err}");
    println!("child saw: {err}");
}

#[test]
fn an_unpinned_model_loads_and_its_found_sha256_keys_the_fingerprint() {
    if !runtime_present() {
        return;
    }
    let pinned = conv().validate().unwrap();
    let unpinned = OnnxParams {
        sha256: None,
        ..conv()
    }
    .validate()
    .unwrap();
    assert!(pinned.is_pinned() && !unpinned.is_pinned());
    assert_eq!(unpinned.model_sha256(), CONV_NCHW);
    // The same model gives the same fingerprint pinned or not: the sha256 found stands in.
    assert_eq!(unpinned.fingerprint(), pinned.fingerprint());
    assert_eq!(
        unpinned.fingerprint()["params"]["sha256"].as_str(),
        Some(CONV_NCHW)
    );
    let img = ramp();
    assert_eq!(
        unpinned.describe(&img).unwrap(),
        pinned.describe(&img).unwrap()
    );
}

#[test]
fn sizes_and_counts_are_bounded_before_anything_is_allocated() {
    // `check` reads no model, so this runs without ONNX Runtime.
    let refused = |p: OnnxParams| p.check().unwrap_err().to_string();
    let base = identity;
    assert_eq!(
        refused(OnnxParams {
            width: 100_000,
            ..base()
        }),
        "technique `onnx`: parameter `width`: 100000 is outside 1..=4096"
    );
    assert_eq!(
        refused(OnnxParams {
            height: 0,
            ..base()
        }),
        "technique `onnx`: parameter `height`: 0 is outside 1..=4096"
    );
    assert_eq!(
        refused(OnnxParams {
            width: 1024,
            height: 1024,
            batch_size: 100,
            ..base()
        }),
        "technique `onnx`: parameter `batch_size`: 100 is outside 1..=85 for 1024x1024 inputs \
         (a batch's input tensor stays within 1 GiB)"
    );
    assert_eq!(
        refused(OnnxParams {
            pooling: Pooling::Vlad,
            vlad_words: Some(1 << 40),
            ..base()
        }),
        "technique `onnx`: parameter `vlad_words`: 1099511627776 is outside 1..=4096"
    );
    assert_eq!(
        refused(OnnxParams {
            pca_whiten: Some(1 << 20),
            ..base()
        }),
        "technique `onnx`: parameter `pca_whiten`: 1048576 is outside 1..=4096 (leave it out for no whitening)"
    );
    OnnxParams {
        width: 1024,
        height: 1024,
        batch_size: 85,
        ..base()
    }
    .check()
    .unwrap();
}
