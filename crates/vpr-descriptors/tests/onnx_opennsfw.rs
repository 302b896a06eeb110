//! The `resnet-s1/s2/s3` techniques of `data-manifests/techniques-onnx.toml` (open_nsfw's
//! residual stages) on the shared `corridor` dataset: output shapes, determinism, Recall@1
//! floors, and the errors of a real model given bad parameters.
//!
//! Needs the shared fixtures (`vpr_data::testing::shared_dir`) and the model
//! (`$VPR_OPENNSFW_MODEL`, else the cache, as `cargo xtask setup` installs it). Outside CI
//! either missing skips the test, saying so; under CI it fails.
#![cfg(feature = "onnx")]

mod common {
    pub mod runtime;
}

use std::path::{Path, PathBuf};

use ndarray::Array2;
use serde::Deserialize;
use vpr_data::Dataset;
use vpr_descriptors::onnx::{OnnxParams, OnnxTechnique, resolve_model_path};
use vpr_descriptors::{DescriptorError, Technique};
use vpr_project::manifest::TechniqueEntry;

type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// Recall@1 floors on corridor (111 queries), a little under the measured values
/// (measured with ONNX Runtime 1.31.1: resnet-s1 0.703, resnet-s2 0.820, resnet-s3 0.748).
const FLOORS: [(&str, usize, f64); 3] = [
    ("resnet-s1", 256, 0.67),
    ("resnet-s2", 512, 0.79),
    ("resnet-s3", 50176, 0.72),
];

#[derive(Deserialize)]
struct TechniquesFile {
    technique: Vec<TechniqueEntry>,
}

fn entries() -> Vec<TechniqueEntry> {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data-manifests/techniques-onnx.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    toml::from_str::<TechniquesFile>(&text).unwrap().technique
}

fn params(name: &str) -> OnnxParams {
    let entry = entries().into_iter().find(|e| e.name == name).unwrap();
    assert_eq!(entry.kind, vpr_project::TechniqueKind::Onnx);
    toml::Value::Table(entry.params).try_into().unwrap()
}

/// The corridor dataset, or `None` (after saying why) when the fixtures or the model are
/// missing outside CI; panics under CI.
fn setup() -> Option<Dataset> {
    let shared = vpr_data::testing::shared_dir()?;
    common::runtime::name_runtime();
    let model: PathBuf = resolve_model_path(&params("resnet-s2").model).unwrap();
    if !model.is_file() {
        let msg = format!(
            "open_nsfw model not found at {} (run `cargo xtask setup`, or set VPR_OPENNSFW_MODEL)",
            model.display()
        );
        assert!(std::env::var_os("CI").is_none(), "{msg}");
        eprintln!("not run: {msg}");
        return None;
    }
    Some(Dataset::open(&shared.join("datasets/corridor")).unwrap())
}

fn describe(t: &OnnxTechnique, ds: &Dataset) -> (Array2<f32>, Array2<f32>) {
    let q = t
        .describe_all(
            ds.n_queries(),
            |i| ds.load_query(i).map_err(BoxError::from),
            &|| {},
        )
        .unwrap();
    let r = t
        .describe_all(
            ds.n_refs(),
            |i| ds.load_ref(i).map_err(BoxError::from),
            &|| {},
        )
        .unwrap();
    (q, r)
}

#[test]
fn resnet_stages_on_corridor() {
    let Some(ds) = setup() else { return };
    for (name, dim, floor) in FLOORS {
        let t = params(name).validate().unwrap();
        assert_eq!(t.dim(), dim, "{name}");
        let (q, r) = describe(&t, &ds);
        assert_eq!(q.dim(), (ds.n_queries(), dim));
        assert_eq!(r.dim(), (ds.n_refs(), dim));
        assert!(q.iter().chain(r.iter()).all(|v| v.is_finite()));
        for row in q.outer_iter() {
            assert!(
                (row.dot(&row) - 1.0).abs() < 1e-4,
                "{name}: rows are unit length"
            );
        }
        if name == "resnet-s2" {
            // Deterministic: a second run, and the per-image path, give the same rows.
            let (q2, _) = describe(&t, &ds);
            assert_eq!(q, q2, "{name}: two runs differ");
            let one = t.describe(&ds.load_query(5).unwrap()).unwrap();
            let diff = one
                .iter()
                .zip(q.row(5))
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(
                diff < 1e-4,
                "{name}: batch 1 differs from batch 8 by {diff}"
            );
        }
        let s = t.similarity(q.view(), r.view()).unwrap();
        let recall = vpr_eval::summary(s.view(), ds.ground_truth()).unwrap();
        println!(
            "{name}: dim {dim}, output {:?}, {recall:?}",
            t.output_shape()
        );
        assert!(
            recall.r1 >= floor,
            "{name}: recall@1 {} < floor {floor}",
            recall.r1
        );
    }
}

/// Recall@1 floor of `resnet-s2-vlad` on corridor, its vocabulary learned from the references
/// (measured 0.928; average pooling of the same stage gives 0.820).
const VLAD_FLOOR: f64 = 0.90;

#[test]
fn resnet_stage_vlad_on_corridor() {
    let Some(ds) = setup() else { return };
    let mut t = params("resnet-s2-vlad").validate().unwrap();
    assert_eq!(t.dim(), 64 * 512);
    let quota = t.vlad_quota(ds.n_refs());
    let features = t
        .local_features_all(
            ds.n_refs(),
            quota,
            |i| ds.load_ref(i).map_err(BoxError::from),
            &|| {},
        )
        .unwrap();
    // 14×14 positions of 512 channels per image, all of them within the budget.
    assert_eq!(features.dim(), (ds.n_refs() * 196, 512));
    t.set_vocabulary(t.train_vocabulary(features.view()).unwrap())
        .unwrap();
    let (q, r) = describe(&t, &ds);
    for row in q.outer_iter() {
        // Intra-normalised: every non-empty word's block has the same length.
        let norms: Vec<f32> = row
            .exact_chunks(512)
            .into_iter()
            .map(|b| b.dot(&b).sqrt())
            .filter(|&n| n > 0.0)
            .collect();
        let each = 1.0 / (norms.len() as f32).sqrt();
        assert!(norms.iter().all(|n| (n - each).abs() < 1e-4), "{norms:?}");
    }
    let s = t.similarity(q.view(), r.view()).unwrap();
    let recall = vpr_eval::summary(s.view(), ds.ground_truth()).unwrap();
    println!("resnet-s2-vlad: {recall:?}");
    assert!(
        recall.r1 >= VLAD_FLOOR,
        "resnet-s2-vlad: recall@1 {} < floor {VLAD_FLOOR}",
        recall.r1
    );
}

#[test]
fn real_model_bad_parameters() {
    if setup().is_none() {
        return;
    }
    let base = params("resnet-s2");
    assert_eq!(
        OnnxTechnique::output_shape(&base.clone().validate().unwrap()),
        [512, 14, 14]
    );
    let err = OnnxParams {
        width: 200,
        ..base.clone()
    }
    .validate()
    .unwrap_err();
    match err {
        DescriptorError::OnnxInputShape { model, .. } => assert_eq!(model, [-1, 224, 224, 3]),
        other => panic!("{other}"),
    }
    let err = OnnxParams {
        output: "Relu_49:0".into(),
        ..base.clone()
    }
    .validate()
    .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("no tensor named `Relu_49:0`; nearest: Relu_4"),
        "{msg}"
    );
    match err {
        DescriptorError::OnnxTensorNotFound { nearest, .. } => {
            assert!(
                nearest.iter().all(|n| n.starts_with("Relu_4")),
                "{nearest:?}"
            );
        }
        other => panic!("{other}"),
    }
    let err = OnnxParams {
        input: "input".into(),
        ..base
    }
    .validate()
    .unwrap_err();
    assert!(err.to_string().contains("nearest: input:0"), "{err}");
}

/// The four techniques of open_nsfw described in one pass of a shared network give the rows of
/// four separate passes bit for bit, on corridor's queries (batches of 8 and a short last one)
/// and image by image; `resnet-s2-vlad`'s vocabulary is learned from six references.
#[test]
fn shared_pass_equals_separate_passes() {
    use vpr_descriptors::learn::InMemory;
    use vpr_descriptors::onnx::{LazyOnnx, describe_image_together, describe_together};

    let Some(ds) = setup() else { return };
    let names = ["resnet-s1", "resnet-s2", "resnet-s3", "resnet-s2-vlad"];
    let training: Vec<_> = (0..6).map(|i| ds.load_ref(i).unwrap()).collect();
    let fitted = || -> Vec<LazyOnnx> {
        names
            .iter()
            .map(|n| {
                let lazy = LazyOnnx::new(params(n), None).unwrap();
                lazy.fit(&InMemory::new(&training)).unwrap()
            })
            .collect()
    };
    let separate = fitted();
    let mut lazy = fitted();
    vpr_descriptors::onnx::share_networks(&mut lazy.iter_mut().collect::<Vec<_>>());
    assert!(separate.iter().all(|l| l.shared_network().is_none()));
    assert!(lazy.iter().all(|l| l.shared_network().is_some()));
    assert_eq!(
        lazy[0].shared_network().unwrap().outputs(),
        ["Relu_21:0", "Relu_39:0", "Relu_48:0"]
    );
    let separate: Vec<&OnnxTechnique> = separate.iter().map(|l| l.get().unwrap()).collect();
    let shared: Vec<&OnnxTechnique> = lazy.iter().map(|l| l.get().unwrap()).collect();
    assert!(shared[1].shares_network_with(shared[3]));
    assert!(!separate[1].shares_network_with(separate[3]));
    for (s, t) in shared.iter().zip(&separate) {
        assert_eq!(s.fingerprint(), t.fingerprint());
    }

    let n = 13;
    let load_query = |i: usize| ds.load_query(i).map_err(BoxError::from);
    let together = describe_together(&shared, n, load_query, &|| {}).unwrap();
    let dyns: Vec<&dyn Technique> = shared.iter().map(|&t| t as &dyn Technique).collect();
    let generic = vpr_descriptors::describe_all_together(&dyns, n, load_query, &|| {}).unwrap();
    let image = ds.load_query(4).unwrap();
    let one = describe_image_together(&shared, &image).unwrap();
    let one_generic = vpr_descriptors::describe_together(&dyns, &image).unwrap();
    for (k, t) in separate.iter().enumerate() {
        let alone = t.describe_all(n, load_query, &|| {}).unwrap();
        assert_eq!(alone.dim(), (n, t.dim()));
        assert!(alone == together[k], "{}: one pass differs", names[k]);
        assert!(
            alone == generic[k],
            "{}: describe_all_together differs",
            names[k]
        );
        let row = t.describe(&image).unwrap();
        assert!(row == one[k], "{}: one image in one pass differs", names[k]);
        assert!(
            row == one_generic[k],
            "{}: describe_together differs",
            names[k]
        );
    }
}
